"""The prediction learners (chapters 9 and 11) against their exact answers, through the Trainer.

Every learner trains on ``tiny_2uav`` (25 cells, two UAVs: 625 joint states, deterministic
rewards since every user is always there) with state aggregation into blocks of 5 x 2 cells
(9 groups of joint states), whose fixed points lie apart:

* on-policy (the uniform random policy): the best approximation and the TD fixed point are
  10.2 apart (mu-weighted squared distance of their values), the 4-step fixed point is 6.4
  from TD's and Monte Carlo's (returns to the end of the 20-slot episodes) about 15,600 from
  both;
* off-policy (target: epsilon-greedy 0.3 around value iteration's Q*; behaviour:
  epsilon-greedy 0.6 around it): TD's fixed point under the behaviour's ``mu`` is 36.8 from the
  best approximation, the emphatic and the 4-step fixed points 27.9 and about 15 from TD's.

A learner must end within ``tol`` of its own fixed point and at most half as far from it as
from the neighbouring one (``apart``). The step sizes are constant, so the weights keep
fluctuating around the fixed point by an amount that grows with ``alpha`` and the noise of the
updates and shrinks with the 256 copies an update averages; the tolerances are about 1.5 times
the largest distance measured over seeds 0-4 at these budgets (given beside each). The values
start at ``initial_value`` (near the mu-mean of ``v_pi``: 315 on-policy, 411 off-policy), which
spares the slow mode of the discounted mean value (rate ``1 - gamma``, ``(1 - gamma)^2`` for
the gradient-TD family). Seed 0 runs in the default suite, seeds 1-4 (as one stack) with -m
slow.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import pytest
import torch
from helpers import tb_scalars

from deepnoma.agents import AGENTS, make_agent, trainability_problems
from deepnoma.agents.prediction import PredictionLearner
from deepnoma.approx.targets import PolicySpec, resolve_policy
from deepnoma.config import ConfigError, load_config
from deepnoma.envs import UavNomaEnv
from deepnoma.envs.simulator import NomaSimulator
from deepnoma.training.stacked import StackedTrainer
from deepnoma.training.trainer import RunInterrupted, Trainer, run_seeds

PREDICTION = sorted(name for name, cls in AGENTS.items() if cls.kind == "prediction")
ON = ["features=aggregation", "block_width=5", "block_height=2"]
OFF = [
    "target=epsilon_greedy",
    "target_epsilon=0.3",
    "behaviour=epsilon_greedy",
    "behaviour_epsilon=0.6",
    *ON,
]
# agent: (its settings, env steps, tol, neighbour); the largest distance seen on seeds 0-4.
CASES: dict[str, tuple[list[str], int, float, str]] = {
    "semi_gradient_td": ([*ON, "alpha=0.25", "initial_value=300"], 512_000, 3.0, "best"),  # 2.07
    "lstd": (ON, 256_000, 2.5, "best"),  # 1.59
    "n_step_td": ([*ON, "alpha=0.1", "initial_value=300"], 512_000, 4.5, "td"),  # 2.92
    "gradient_mc": ([*ON, "alpha=0.1", "initial_value=300"], 256_000, 80.0, "td"),  # 50.6
    "off_policy_td": ([*OFF, "alpha=0.5", "initial_value=400"], 256_000, 1.0, "best"),  # 0.45
    "off_policy_n_step_td": ([*OFF, "alpha=0.5", "initial_value=400"], 256_000, 1.0, "td"),
    "emphatic_td": ([*OFF, "alpha=0.5", "initial_value=400"], 256_000, 2.0, "td"),  # 1.26
    "tdc": ([*OFF, "alpha=1.0", "beta=1.0", "initial_value=400"], 512_000, 1.5, "best"),  # 0.93
    "gtd2": ([*OFF, "alpha=1.0", "beta=1.0", "initial_value=400"], 512_000, 1.5, "best"),  # 0.77
}
RUN = ["train.envs=256", "train.steps_per_batch=20", "train.progress=false", "train.eval_every=0"]


def test_every_prediction_learner_has_a_known_answer_case():
    assert sorted(CASES) == PREDICTION


def _case_config(agent: str, seed: int, seeds: int = 1) -> Any:
    settings, frames, _, _ = CASES[agent]
    return load_config(
        "tiny_2uav",
        [
            f"agent={agent}",
            f"seed={seed}",
            f"train.seeds={seeds}",
            f"train.total_frames={frames}",
            *RUN,
            *(f"agents.{agent}.{s}" for s in settings),
        ],
    )


def _check_fixed_point(agent: str, objectives: dict[str, float]) -> None:
    _, _, tol, neighbour = CASES[agent]
    own = objectives["distance_to_fixed_point"]
    other = objectives[{"best": "distance_to_best", "td": "distance_to_td_fixed_point"}[neighbour]]
    assert own <= tol, (agent, objectives)
    assert own <= other / 2, (agent, objectives)


@pytest.mark.parametrize("agent", sorted(CASES))
def test_a_prediction_learner_reaches_its_exact_fixed_point(tmp_path, agent):
    metrics = Trainer(_case_config(agent, 0), tmp_path / "run").run()
    _check_fixed_point(agent, metrics["objectives"])


@pytest.mark.slow
@pytest.mark.parametrize("agent", sorted(CASES))
def test_a_prediction_learner_reaches_its_fixed_point_on_four_more_seeds(tmp_path, agent):
    cfg = _case_config(agent, 1, seeds=4)
    for metrics in StackedTrainer(cfg, [tmp_path / f"s{k}" for k in range(4)]).run():
        _check_fixed_point(agent, metrics["objectives"])


def test_the_fixed_points_of_the_cases_lie_apart():
    """The distances the module docstring gives, and the order the cases rely on."""

    def gaps(agent: str) -> dict[str, float]:
        cfg = _case_config(agent, 0)
        learner = make_agent(cfg, NomaSimulator(cfg.scenario, batch_size=1), 0)
        x, mu = learner.feature_matrix(), learner.exact().problem.mu
        fps = learner.fixed_point_weights()
        assert x is not None and fps is not None

        def dist(a: str, b: str) -> float:
            return float((mu * (x @ (fps[a] - fps[b])).square()).sum())

        return {"best-td": dist("best", "td"), "own-td": dist("own", "td")}

    assert gaps("semi_gradient_td")["best-td"] == pytest.approx(10.15, abs=0.01)
    assert gaps("n_step_td")["own-td"] == pytest.approx(6.41, abs=0.01)
    assert gaps("gradient_mc")["own-td"] > 15_000
    off = gaps("emphatic_td")
    assert off["best-td"] == pytest.approx(36.84, abs=0.01)
    assert off["own-td"] == pytest.approx(27.85, abs=0.01)
    assert gaps("off_policy_n_step_td")["own-td"] > 10


# ---------------------------------------------------------------------- what a run writes
def test_a_prediction_run_logs_and_saves_its_exact_objectives(tmp_path):
    cfg = load_config(
        "tiny_2uav",
        [
            "agent=n_step_td",
            "train.envs=16",
            "train.steps_per_batch=10",
            "train.total_frames=4800",
            "train.eval_every=10",
            "train.log_every=5",
            "train.progress=false",
        ],
    )
    run = tmp_path / "run"
    metrics = Trainer(cfg, run).run()
    assert metrics["kind"] == "prediction"
    assert not any(key.startswith("test_") for key in metrics)  # no sum-rate test was run
    objectives = metrics["objectives"]
    names = {
        "value_error",
        "bellman_error",
        "projected_bellman_error",
        "mean_squared_td_error",
        "distance_to_best",
        "distance_to_td_fixed_point",
        "distance_to_fixed_point",
    }
    assert set(objectives) == names
    ref = metrics["reference"]
    assert ref["target"] == "uniform random" and ref["behaviour"] is None
    assert ref["features"] == "tiles 4x4, 4 tilings" and ref["n_states"] == 625
    assert ref["fixed_point"] == "4-step TD fixed point"
    # The best approximation has the least VE of all weights; the values learned have more.
    assert ref["best_value_error"] <= ref["td_fixed_point_value_error"]
    assert ref["best_value_error"] <= objectives["value_error"]
    # TensorBoard: each objective every 10 batches (30 batches), the final ones at the end.
    scalars = tb_scalars(run)
    for name in names:
        assert [s for s, _ in scalars[f"eval/{name}"]] == [1600, 3200, 4800], name
        assert scalars[f"final/{name}"][0][1] == pytest.approx(objectives[name], rel=1e-6)
    assert "eval/test_steady_sum_rate" not in scalars
    with np.load(run / "curves.npz") as curves:
        assert list(curves["objective_frames"]) == [1600, 3200, 4800]
        assert curves["objective_value_error"][-1] == objectives["value_error"]
        assert curves["eval_frames"].size == 0
    # The objectives are those of the final weights, recomputed from the checkpoint.
    from deepnoma.evaluation.report import load_run

    loaded = load_run(run)
    assert loaded.agent.objectives() == objectives
    assert json.loads((run / "metrics.json").read_text())["objectives"] == objectives


def test_a_prediction_learner_resumes_its_carried_updates_bit_for_bit(tmp_path):
    """Batches of 7 slots cut the 20-slot episodes anywhere: windows, returns and follow-on
    traces are carried from batch to batch, and through a checkpoint."""
    for agent in ("gradient_mc", "n_step_td", "emphatic_td", "off_policy_n_step_td"):
        cfg = load_config(
            "tiny_2uav",
            [
                f"agent={agent}",
                "train.envs=8",
                "train.steps_per_batch=7",
                "train.total_frames=1400",  # 25 batches
                "train.checkpoint_every=13",
                "train.eval_every=0",
                "train.progress=false",
            ],
        )
        full, cut = tmp_path / agent / "full", tmp_path / agent / "cut"
        done = Trainer(cfg, full).run()
        with pytest.raises(RunInterrupted):
            Trainer(cfg, cut).run(stop_after=13)
        # Batch 13 ends at slot 91, inside the fifth episode: something is carried.
        state = torch.load(cut / "checkpoints" / f"step_{13 * 56:015d}.pt", weights_only=False)
        carried = state["agent"].get("history") or state["agent"].get("follow_on")
        assert carried is not None, agent
        resumed = Trainer(cfg, cut).run(resume=True)
        assert resumed["objectives"] == done["objectives"], agent
        a, b = torch.load(full / "tables.pt"), torch.load(cut / "tables.pt")
        assert all(torch.equal(a[k], b[k]) for k in a), agent


# ---------------------------------------------------------------------- the policies
def test_the_acting_policy_draws_its_exact_probabilities():
    """The behaviour policy's actions at one joint state follow ``JointPolicy.probabilities``,
    and the importance ratios are target over behaviour."""
    cfg = load_config(
        "tiny_2uav", ["agent=off_policy_td", *(f"agents.off_policy_td.{s}" for s in OFF)]
    )
    env = UavNomaEnv(cfg.scenario, batch_size=4096, seed=0)
    learner = make_agent(cfg, env.sim, seed=3)
    cells = torch.tensor([[12, 6]]).expand(4096, 2)  # the grid's centre and a neighbour
    td = env.observe(cells)
    counts = torch.zeros(16)
    for _ in range(5):
        moves = learner.policy(td.clone())["agents", "action"]
        joint = moves[:, 0] * 4 + moves[:, 1]
        counts += torch.bincount(joint, minlength=16).double()
    s = int(td["joint_index"][0])
    want = learner.behaviour.probabilities[s]
    assert (counts / counts.sum() - want).abs().max() < 0.015  # 20480 draws: 4 standard errors
    # The per-step ratios are the tables' pi / b at the actions taken, bit for bit.
    acted = learner.policy(td.clone())
    rho = learner._ratios(acted.unsqueeze(1))[:, 0]
    taken = acted["agents", "action"][:, 0] * 4 + acted["agents", "action"][:, 1]
    assert torch.equal(rho, learner.target.probabilities[s, taken] / want[taken])
    # The greedy joint action is value iteration's, the same for target and behaviour.
    assert int(learner.behaviour.greedy[s]) == int(learner.target.greedy[s])
    assert want.argmax() == learner.target.greedy[s]


def test_a_target_around_a_finished_run_is_that_runs_greedy_policy(tmp_path):
    from deepnoma.agents.finished_run import policy_joint_actions, run_greedy_actions

    control = tmp_path / "central"
    cfg = load_config(
        "tiny_2uav",
        ["agent=central_q", "train.envs=16", "train.total_frames=3200", "train.progress=false"],
    )
    trainer = Trainer(cfg, control)
    trainer.run()
    greedy = policy_joint_actions(trainer.agent.greedy_policy(), cfg.scenario)
    pcfg = load_config(
        "tiny_2uav",
        [
            "agent=semi_gradient_td",
            "agents.semi_gradient_td.target=epsilon_greedy",
            "agents.semi_gradient_td.target_epsilon=0.2",
            f"agents.semi_gradient_td.target_run={control}",
        ],
    )
    assert trainability_problems(pcfg) == []
    learner = make_agent(pcfg, NomaSimulator(pcfg.scenario, batch_size=1), 0)
    assert torch.equal(learner.target.greedy, greedy)
    assert learner.policy.epsilon == 0.2
    assert learner.prediction_reference()["target"] == f"epsilon-greedy (0.2) around run {control}"
    # The same policy named by a spec resolves to the same contents (the caches' key).
    spec = PolicySpec("epsilon_greedy", 0.2, str(control))
    again = resolve_policy(pcfg.scenario, spec, 1024, run_greedy=greedy)
    assert again.digest == learner.target.digest
    # A prediction run has no policy of its own to be a target.
    other = tmp_path / "pred"
    small = ["train.envs=16", "train.total_frames=640", "train.progress=false"]
    Trainer(load_config("tiny_2uav", ["agent=lstd", *small]), other).run()
    with pytest.raises(ConfigError, match="a prediction learner that has no policy"):
        run_greedy_actions(str(other), pcfg.scenario)


# ---------------------------------------------------------------------- what is refused
def _problems(preset: str, agent: str, *settings: str) -> list[str]:
    cfg = load_config(preset, [f"agent={agent}", *(f"agents.{agent}.{s}" for s in settings)])
    return trainability_problems(cfg)


def test_what_the_prediction_learners_cannot_do_is_refused_with_its_fix():
    # Beyond the exact joint MDP (Monte Carlo targets, tests/test_monte_carlo.py): no Q*.
    (problem,) = _problems("n4_uav", "off_policy_td")
    assert problem.startswith("agents.off_policy_td.target=optimal needs value iteration's Q*")
    assert "800^4 x 4^4 = 1.05e+14 state-actions, above 5e+07" in problem
    (problem,) = _problems("tiny_2uav", "tdc", "features=network")
    assert problem.startswith("agent=tdc is linear (it needs the next state's features)")
    (problem,) = _problems("tiny_2uav", "lstd", "features=network")
    assert "agents.lstd.features=network is not possible" in problem
    (problem,) = _problems("tiny_2uav", "semi_gradient_td", "target=greedy", "target_run=nowhere")
    assert "agents.semi_gradient_td.target_run=nowhere is not a run folder" in problem
    dense, matrix = _problems("paper_2uav", "lstd", "features=aggregation")  # 40,000 groups
    assert "train.envs=1024 x 40000 features is above 1.68e+07 values" in dense
    assert matrix == (
        "agent=lstd keeps a 40000 x 40000 matrix (12,207 MiB) per seed, above "
        "train.max_table_mib=2048: use fewer features"
    )
    (problem,) = _problems("tiny_2uav", "gradient_mc", "features=polynomial", "order=20")
    assert problem.startswith("agents.gradient_mc.features=polynomial: ")
    moving = load_config("paper_2uav", ["agent=lstd", "scenario.users.model=moving"])
    assert any("static users" in p for p in trainability_problems(moving))


def test_inconsistent_prediction_settings_are_refused_by_the_config():
    with pytest.raises(ConfigError, match="target_run='r' is read only by target=greedy"):
        load_config("tiny_2uav", ["agents.lstd.target_run=r"])
    with pytest.raises(ConfigError, match="target=uniform has none: set behaviour=uniform"):
        load_config("tiny_2uav", ["agents.tdc.target=uniform"])
    with pytest.raises(ConfigError, match="behaviour_epsilon"):
        load_config("tiny_2uav", ["agents.tdc.behaviour_epsilon=0"])
    with pytest.raises(ConfigError, match="n_tilings=3 > tile_width=2"):
        load_config("tiny_2uav", ["agents.gtd2.tile_width=2", "agents.gtd2.n_tilings=3"])


# ---------------------------------------------------------------------- every feature map
MAPS = {
    "tiles": ["alpha=0.3"],
    # The dense maps' steps are in units of max_s ||x(s)||^2, which most states are far below.
    "polynomial": ["alpha=1.0"],
    "fourier": ["alpha=1.0"],
    "rbf": ["alpha=1.0"],
    "network": ["alpha=0.01", "hidden=[16]", "initial_value=300"],
}


@pytest.mark.parametrize("features", sorted(MAPS))
def test_semi_gradient_td_learns_with_every_feature_map(tmp_path, features):
    """Each linear map ends within a tenth of its start's VE and distance to its TD fixed
    point (measured: 0.02-0.07); the network, started at the values' mean level, still cuts
    its VE (by 13% here) and its PBE."""
    cfg = load_config(
        "tiny_2uav",
        [
            "agent=semi_gradient_td",
            "train.envs=64",
            "train.steps_per_batch=20",
            "train.total_frames=64000",
            "train.eval_every=0",
            "train.progress=false",
            f"agents.semi_gradient_td.features={features}",
            *(f"agents.semi_gradient_td.{s}" for s in MAPS[features]),
        ],
    )
    trainer = Trainer(cfg, tmp_path / "run")
    start = make_agent(cfg, trainer.env.sim, run_seeds(0)[1]).objectives()
    end = trainer.run()["objectives"]
    assert isinstance(trainer.agent, PredictionLearner)
    if features == "network":
        assert "distance_to_best" not in end  # no linear fixed point to be near
        assert end["value_error"] < 0.95 * start["value_error"], (start, end)
        assert end["projected_bellman_error"] < start["projected_bellman_error"], (start, end)
        return
    assert end["value_error"] < 0.1 * start["value_error"], (start, end)
    fixed = "distance_to_td_fixed_point"
    assert end[fixed] < 0.1 * start[fixed], (start, end)


def test_learners_of_one_problem_share_its_cached_exact_targets():
    """Two learners of one problem share the cached exact problem (keyed by content)."""
    cfg = load_config("tiny_2uav", ["agent=semi_gradient_td"])
    sim = NomaSimulator(cfg.scenario, batch_size=1)
    a, b = make_agent(cfg, sim, 0), make_agent(cfg, sim, 1)
    assert a.exact() is b.exact()
    other = load_config(
        "tiny_2uav", ["agent=semi_gradient_td", "agents.semi_gradient_td.gamma=0.8"]
    )
    assert make_agent(other, sim, 0).exact().key != a.exact().key


def test_the_registry_declares_the_prediction_learners():
    assert len(PREDICTION) == 9
    for name in PREDICTION:
        cls = AGENTS[name]
        assert issubclass(cls, PredictionLearner) and not cls.has_joint_q, name
        assert cls.discount(cls.config_class()) == 0.9, name
