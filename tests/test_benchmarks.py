import sys
from pathlib import Path

import numpy as np
import torch
from hypothesis import given
from hypothesis import strategies as st

from deepnoma import physics
from deepnoma.config import load_config

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from numpy_reference import NumpyBatchedQ, NumpyUavNoma

SCENARIO = load_config("paper_2uav").scenario
REF = NumpyUavNoma(SCENARIO, seed=0)


@given(
    st.lists(st.tuples(st.integers(1, 20), st.integers(1, 10)), min_size=2, max_size=2),
    st.lists(st.booleans(), min_size=30, max_size=30),
)
def test_the_numpy_baseline_computes_the_same_reward_as_physics(cells, present):
    """The benchmark's baseline re-implements the reward; it must be the same reward."""
    users = torch.zeros(20, 10, dtype=torch.bool)
    xy = torch.as_tensor(REF.user_xy)
    users[xy[:, 0] - 1, xy[:, 1] - 1] = torch.tensor(present)
    expected = physics.rewards(torch.tensor(cells), users, SCENARIO.channel, torch.float64)
    got = REF.reward(np.array(cells), np.array(present))
    assert got == expected.central.item() or abs(got - expected.central.item()) < 1e-9


@given(
    st.lists(
        st.lists(st.tuples(st.integers(1, 20), st.integers(1, 10)), min_size=2, max_size=2),
        min_size=3,
        max_size=3,
    ),
    st.lists(st.lists(st.booleans(), min_size=30, max_size=30), min_size=3, max_size=3),
)
def test_the_numpy_learner_rewards_its_copies_as_physics_does(cells, present):
    """The numpy learner baseline vectorizes the same reward over its copies."""
    learner = NumpyBatchedQ(SCENARIO, batch_size=3)
    learner.pos = np.array(cells)
    got = learner.rewards(np.array(present))
    for b in range(3):
        assert abs(got[b] - REF.reward(np.array(cells[b]), np.array(present[b]))) < 1e-9


def test_the_numpy_learner_learns_to_avoid_collisions():
    learner = NumpyBatchedQ(SCENARIO, batch_size=64, epsilon=0.1, seed=1)
    early = learner.train(64 * 40)
    learner.train(64 * 40 * 30)
    assert learner.train(64 * 40 * 5) > early  # mean reward grows as it learns
