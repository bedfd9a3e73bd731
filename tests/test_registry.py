"""Every registered learner solves a tiny problem with a known optimum.

Parametrized over the registry itself, so a learner added to ``deepnoma.agents.AGENTS`` fails
here until it is given a budget and learns. ``tiny_2uav_low``: two UAVs at 10 m over a 5x5 grid
of 10 m cells, two one-cell clusters with a user every slot. Without hover a UAV must move
every slot, so the optimum is a policy, not a placement: value iteration gives the best test
trajectory, and a learner must match its steady state to 0.01 bit/s/Hz (one UAV a cell further
off costs about one), or at least come within 2% where stated.
"""

from __future__ import annotations

import pytest

from deepnoma.agents import AGENTS
from deepnoma.config import load_config
from deepnoma.oracles.value_iteration import oracle_vi
from deepnoma.training.trainer import Trainer

TABULAR = ["train.total_frames=400000", "agents.{a}.epsilon.decay_frames=200000"]
DEEP = ["train.total_frames=100000", "agents.{a}.epsilon.decay_frames=50000"]
# Per learner: a budget that learns tiny_2uav_low in seconds, and whether the test asks for the
# exact optimum. In this budget the joint-action dqn settles on a near-optimal alternation
# (53.35, 98.5%): the 256-output network resolves the one-bit differences less sharply than
# the per-UAV ones.
TINY_BUDGETS: dict[str, tuple[list[str], bool]] = {
    "central_q": (TABULAR, True),
    "decentral_q": (TABULAR, True),
    "independent_q": (TABULAR, True),
    "linear_sarsa": (TABULAR, True),
    "dqn": (DEEP, False),
    "idqn": (DEEP, True),
    "vdn": (DEEP, True),
    "qmix": (DEEP, True),
}
# Near-optimal: each UAV on or next to (diagonals included) its own user; 66 of the 600 fixed
# placements get there, none with a UAV two cells off.
NEAR = 0.98


def test_every_registered_learner_has_a_tiny_budget():
    assert set(TINY_BUDGETS) == set(AGENTS)


@pytest.fixture(scope="module")
def optimum() -> float:
    cfg = load_config("tiny_2uav_low")
    vi = oracle_vi(cfg.scenario, gamma=0.9, n_draws=16)
    path = vi.trajectory(n_slots=cfg.eval.slots)
    return float(path.expected_reward[-cfg.eval.steady_slots :].mean())


@pytest.mark.parametrize("agent", sorted(AGENTS))
def test_learner_reaches_the_tiny_optimum(tmp_path, agent, optimum):
    cfg = load_config(
        "tiny_2uav_low",
        [
            f"agent={agent}",
            "train.envs=64",
            "train.steps_per_batch=20",
            "train.progress=false",
            "train.eval_every=0",
            "train.checkpoint_every=1000",
            "eval.draws=16",
            *(o.format(a=agent) for o in TINY_BUDGETS[agent][0]),
        ],
    )
    got = Trainer(cfg, tmp_path).run()["test_steady_sum_rate"]
    assert got >= NEAR * optimum, (got, optimum)
    if TINY_BUDGETS[agent][1]:
        assert got >= optimum - 0.01, (got, optimum)
