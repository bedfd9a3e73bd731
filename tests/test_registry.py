"""Every registered learner solves a tiny problem with a known optimum.

Parametrized over the registry itself, so a learner added to ``deepnoma.agents.AGENTS`` fails
here until it is given a budget and learns. ``tiny_2uav_low``: two UAVs at 10 m over a 5x5 grid
of 10 m cells, two one-cell clusters with a user every slot. Without hover a UAV must move
every slot, so the optimum is a policy, not a placement: value iteration gives the best test
trajectory, and a learner must match its steady state to 0.01 bit/s/Hz (one UAV a cell further
off costs about one), or at least come within 2% where stated.
"""

from __future__ import annotations

import json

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


def test_train_py_and_evaluate_py_run_every_learner(tmp_path, run_script):
    """Each learner through train.py on a tiny budget, then all of them through evaluate.py."""
    runs = tmp_path / "runs"
    for agent in sorted(AGENTS):
        out = run_script(
            "train.py",
            "config=tiny_2uav",
            f"agent={agent}",
            "train.total_frames=2560",
            "train.envs=64",
            "train.steps_per_batch=20",
            "train.progress=false",
            "eval.draws=8",
            f"run_dir={runs / agent}",
            timeout=120,
        )
        assert out.returncode == 0, (agent, out.stderr[-3000:])
    report = tmp_path / "report"
    out = run_script("evaluate.py", str(runs), f"out={report}", timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    rows = {r["method"]: r for r in json.loads((report / "results.json").read_text())["rows"]}
    assert set(AGENTS) <= set(rows)
    for agent in AGENTS:
        row = rows[agent]
        # Users are always present (p = 1): no placement beats the best one, no policy V*.
        assert row["steady_sum_rate"] <= rows["oracle_static"]["steady_sum_rate"] + 1e-9, agent
        assert row["value_loss_vs_vstar"] >= -1e-6, agent
        assert 0.0 <= row["optimal_action_share"] <= 1.0, agent
        assert f"| {agent} |" in (report / "table.md").read_text()
