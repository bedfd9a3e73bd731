import sys
from pathlib import Path

import numpy as np
import torch
from hypothesis import given
from hypothesis import strategies as st

from deepnoma import physics
from deepnoma.config import load_config

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from numpy_reference import NumpyUavNoma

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
