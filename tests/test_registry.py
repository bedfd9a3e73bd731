"""Every registered learner solves a tiny problem with a known optimum.

Parametrized over the registry itself, so a learner added to ``deepnoma.agents.AGENTS`` fails
here until it is given a budget and learns. ``tiny_2uav_low``: two UAVs at 10 m over a 5x5 grid
of 10 m cells, two one-cell clusters with a user every slot. Without hover a UAV must move
every slot, so the optimum is a policy, not a placement: value iteration gives the best test
trajectory, and a learner must match its steady state to 0.01 bit/s/Hz (one UAV a cell further
off costs about one) on several seeds, or at least come within 2% where stated.
"""

from __future__ import annotations

import json

import pytest

from deepnoma.agents import AGENTS
from deepnoma.config import load_config
from deepnoma.oracles.value_iteration import oracle_vi
from deepnoma.training.trainer import Trainer

SEEDS = (0, 1, 2)


def budget(frames: int) -> list[str]:
    """Overrides for ``frames`` env steps, epsilon decaying over the first half."""
    return [f"train.total_frames={frames}", f"agents.{{a}}.epsilon.decay_frames={frames // 2}"]


# Per learner: a budget that learns tiny_2uav_low in seconds on every seed of SEEDS, and the
# seeds on which the test asks for the exact optimum (on the others: within 2%).
#
# decentral_q settles on the optimum on seeds 0 and 2 only; on seed 1 it keeps a near-optimal
# alternation (53.35, 98.5%). No budget tried (100k to 800k steps, shorter or longer decays,
# a lower final epsilon, visit-count step sizes) gets it to the optimum on all three, and longer
# runs drift further off (52.56 on four of five seeds at 800k): its eq. (21) reward is the
# team reward scaled by how often the other UAV has been where it is now, given one's own
# cell, a weight that the exploration history sets and that is not the team objective.
# independent_q, the same learner without eq. (21), reaches the optimum on every seed at the
# same budget.
TINY_BUDGETS: dict[str, tuple[list[str], tuple[int, ...]]] = {
    "central_q": (budget(400_000), SEEDS),
    "decentral_q": (budget(200_000), (0, 2)),
    "independent_q": (budget(200_000), SEEDS),
    "linear_sarsa": (budget(400_000), SEEDS),
    "dqn": (budget(200_000), SEEDS),
    "idqn": (budget(60_000), SEEDS),
    "vdn": (budget(100_000), SEEDS),
    "qmix": (budget(150_000), SEEDS),
}
# Near-optimal: each UAV on or next to (diagonals included) its own user; 66 of the 600 fixed
# placements get there, none with a UAV two cells off.
NEAR = 0.98


def test_every_registered_learner_has_a_tiny_budget():
    missing = sorted(set(AGENTS) - set(TINY_BUDGETS))
    assert not missing, (
        f"registered learners {missing} have no entry in TINY_BUDGETS (tests/test_registry.py): "
        "give each a budget that learns tiny_2uav_low on the seeds of SEEDS"
    )
    stale = sorted(set(TINY_BUDGETS) - set(AGENTS))
    assert not stale, f"TINY_BUDGETS names {stale}, which are not registered learners"
    for agent, (_, exact) in TINY_BUDGETS.items():
        # The exact optimum on at least 2 of the 3 seeds, each exception explained above.
        assert set(exact) <= set(SEEDS) and len(exact) >= 2, agent


@pytest.fixture(scope="module")
def optimum() -> float:
    cfg = load_config("tiny_2uav_low")
    vi = oracle_vi(cfg.scenario, gamma=0.9, n_draws=16)
    path = vi.trajectory(n_slots=cfg.eval.slots)
    return float(path.expected_reward[-cfg.eval.steady_slots :].mean())


# Seed 0 in the default suite; the other seeds of SEEDS run with -m slow.
@pytest.mark.parametrize(
    "seed", [s if s == 0 else pytest.param(s, marks=pytest.mark.slow) for s in SEEDS]
)
@pytest.mark.parametrize("agent", sorted(AGENTS))
def test_learner_reaches_the_tiny_optimum(tmp_path, agent, seed, optimum):
    if agent not in TINY_BUDGETS:
        pytest.fail(f"agent={agent} has no entry in TINY_BUDGETS: give it a tiny budget")
    overrides, exact = TINY_BUDGETS[agent]
    cfg = load_config(
        "tiny_2uav_low",
        [
            f"agent={agent}",
            f"seed={seed}",
            "train.envs=64",
            "train.steps_per_batch=20",
            "train.progress=false",
            "train.eval_every=0",
            "train.checkpoint_every=1000",
            "eval.draws=16",
            *(o.format(a=agent) for o in overrides),
        ],
    )
    got = Trainer(cfg, tmp_path).run()["test_steady_sum_rate"]
    assert got >= NEAR * optimum, (got, optimum)
    if seed in exact:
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
