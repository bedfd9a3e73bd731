"""Every registered learner solves a tiny problem with a known optimum.

Parametrized over the registry itself, so a learner added to ``deepnoma.agents.AGENTS`` is
tested here with no edit of this file: on its budget in ``tiny_2uav_low``'s
``train_per_agent``, or on the preset's ``train.total_frames`` when it has none. The preset:
two UAVs at 10 m over a 5x5 grid of 10 m cells, two one-cell clusters with a user every slot.
Without hover a UAV must move every slot, so the optimum is a policy, not a placement: value
iteration gives the best test trajectory, and a learner must match its steady state to 0.01
bit/s/Hz (one UAV a cell further off costs about one) on every seed, or at least come within 2%
on the seeds ``NOT_EXACT_ON`` names. A learner that declares ``learns = False`` (a baseline) is
asked nothing of its result here, and a ``kind = "prediction"`` learner (it estimates a given
policy's values instead of acting) is tested against its exact values elsewhere.
"""

from __future__ import annotations

import json

import pytest

from deepnoma.agents import AGENTS
from deepnoma.config import load_config
from deepnoma.config.schema import EpsilonSchedule
from deepnoma.oracles.value_iteration import oracle_vi
from deepnoma.training.trainer import Trainer

SEEDS = (0, 1, 2)
PRESET = "tiny_2uav_low"

# The seeds on which a learner is known to stop short of the exact optimum, each explained.
#
# decentral_q settles on the optimum on seeds 0 and 2 only; on seed 1 it keeps a near-optimal
# alternation (53.35, 98.5%). No budget tried (100k to 800k steps, shorter or longer decays,
# a lower final epsilon, visit-count step sizes) gets it to the optimum on all three, and longer
# runs drift further off (52.56 on four of five seeds at 800k): its eq. (21) reward is the
# team reward scaled by how often the other UAV has been where it is now, given one's own
# cell, a weight that the exploration history sets and that is not the team objective.
# independent_q, the same learner without eq. (21), reaches the optimum on every seed at the
# same budget.
NOT_EXACT_ON: dict[str, tuple[int, ...]] = {"decentral_q": (1,)}
# Near-optimal: each UAV on or next to (diagonals included) its own user; 66 of the 600 fixed
# placements get there, none with a UAV two cells off.
NEAR = 0.98


def test_the_exceptions_are_few_and_name_registered_learners():
    for agent, seeds in NOT_EXACT_ON.items():
        assert agent in AGENTS, f"NOT_EXACT_ON names {agent}, which is not a registered learner"
        # The exact optimum on at least 2 of the 3 seeds, each exception explained above.
        assert set(seeds) <= set(SEEDS) and len(seeds) <= 1, agent


def budget(agent: str) -> list[str]:
    """Overrides for ``agent``'s budget: epsilon, when it has one, decays over the first half.

    The budget itself (``train.total_frames``) is the preset's, per learner.
    """
    cfg = load_config(PRESET, [f"agent={agent}"])
    if not isinstance(getattr(cfg.agent_config, "epsilon", None), EpsilonSchedule):
        return []  # no epsilon, or a constant one: the budget alone
    return [f"agents.{agent}.epsilon.decay_frames={cfg.train.total_frames // 2}"]


# How every run here trains and is tested, besides its learner, seed and budget.
RUN = (
    "train.envs=64",
    "train.steps_per_batch=20",
    "train.progress=false",
    "train.eval_every=0",
    "train.checkpoint_every=1000",
    "eval.draws=16",
)


def tiny_optimum() -> float:
    """Value iteration's steady test reward on ``PRESET``: the optimum a learner must reach."""
    cfg = load_config(PRESET)
    vi = oracle_vi(cfg.scenario, gamma=0.9, n_draws=16)
    path = vi.trajectory(n_slots=cfg.eval.slots)
    return float(path.expected_reward[-cfg.eval.steady_slots :].mean())


@pytest.fixture(scope="module")
def optimum() -> float:
    return tiny_optimum()


# Seed 0 in the default suite, the other seeds of SEEDS with -m slow; so are all seeds of the
# three slowest learners here, whose learning the default suite sees elsewhere: dqn's in
# tests/test_deep_agents.py (tiny_1uav), the per-UAV networks of vdn and qmix in idqn's seed 0
# (their mixing is checked exactly in tests/test_deep_agents.py).
SLOW_EVEN_AT_SEED_0 = ("dqn", "qmix", "vdn")


def _cases() -> list:
    return [
        pytest.param(
            agent,
            seed,
            marks=[pytest.mark.slow] if seed != 0 or agent in SLOW_EVEN_AT_SEED_0 else [],
        )
        for seed in SEEDS
        for agent in sorted(AGENTS)
    ]


@pytest.mark.parametrize(("agent", "seed"), _cases())
def test_learner_reaches_the_tiny_optimum(tmp_path, agent, seed, optimum):
    learner = AGENTS[agent]
    if not learner.learns or learner.kind != "control":
        pytest.skip(f"agent={agent} declares learns={learner.learns}, kind={learner.kind!r}")
    cfg = load_config(PRESET, [f"agent={agent}", f"seed={seed}", *RUN, *budget(agent)])
    got = Trainer(cfg, tmp_path).run()["test_steady_sum_rate"]
    fix = (
        f"agent={agent} on {cfg.train.total_frames} env steps: give it a budget on which it "
        f"learns, train_per_agent.{agent}.total_frames in configs/{PRESET}.yaml"
    )
    assert got >= NEAR * optimum, (got, optimum, fix)
    if seed not in NOT_EXACT_ON.get(agent, ()):
        assert got >= optimum - 0.01, (got, optimum, fix)


# One learner of each family for the default suite (every learner: the slow case).
FAMILIES = ("central_q", "decentral_q", "linear_q", "vdn", "semi_gradient_td", "tdc")


@pytest.mark.parametrize("which", ["families", pytest.param("every", marks=pytest.mark.slow)])
def test_train_py_and_evaluate_py_run_every_learner(tmp_path, run_script, which):
    """Each learner trained on a tiny budget, then all of them through evaluate.py.

    Two learners (a table and a network) go through train.py itself; the others through the
    ``Trainer`` it calls, in this process, which spares a torch import per learner. The
    default suite takes one learner of each family, the slow one every registered learner.
    """
    chosen = {a: AGENTS[a] for a in (sorted(AGENTS) if which == "every" else FAMILIES)}
    runs = tmp_path / "runs"
    args = [
        "config=tiny_2uav",
        "train.total_frames=2560",
        "train.envs=64",
        "train.steps_per_batch=20",
        "train.progress=false",
        "eval.draws=8",
    ]
    for agent in chosen:
        if agent in ("central_q", "vdn"):
            out = run_script(
                "train.py", *args, f"agent={agent}", f"run_dir={runs / agent}", timeout=120
            )
            assert out.returncode == 0, (agent, out.stderr[-3000:])
        else:
            cfg = load_config("tiny_2uav", [*args[1:], f"agent={agent}"])
            Trainer(cfg, runs / agent).run()
    report = tmp_path / "report"
    out = run_script("evaluate.py", str(runs), f"out={report}", timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    results = json.loads((report / "results.json").read_text())
    rows = {r["method"]: r for r in results["rows"]}
    # Prediction learners (they estimate a given policy's values) have a table of their own.
    predicted = {r["agent"]: r for r in results["prediction"]["rows"]}
    kinds = {agent: learner.kind for agent, learner in chosen.items()}
    assert {a for a, k in kinds.items() if k == "control"} <= set(rows)
    assert {a for a, k in kinds.items() if k == "prediction"} == set(predicted)
    assert not set(rows) & set(predicted)
    for agent, learner in chosen.items():
        if learner.kind == "prediction":
            row = predicted[agent]
            # The best approximation has the least VE the (linear) features allow.
            assert row["seeds"] == 1 and row["value_error"] >= row["best_value_error"], agent
            assert f"| {agent} |" in (report / "prediction.md").read_text()
            continue
        row = rows[agent]
        # Users are always present (p = 1): no placement beats the best one, no policy V*.
        assert row["steady_sum_rate"] <= rows["oracle_static"]["steady_sum_rate"] + 1e-9, agent
        # A learner with a discount is compared with V* at it; one without is not.
        trained = load_config("tiny_2uav", [*args[1:], f"agent={agent}"]).agent_config
        assert ("value_loss_vs_vstar" in row) == (learner.discount(trained) is not None), agent
        if "value_loss_vs_vstar" in row:
            assert row["value_loss_vs_vstar"] >= -1e-6, agent
            assert 0.0 <= row["optimal_action_share"] <= 1.0, agent
        assert f"| {agent} |" in (report / "table.md").read_text()
