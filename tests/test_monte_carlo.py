"""Monte Carlo targets beyond the exact joint MDP (``deepnoma.approx.monte_carlo``).

The estimator's known answer: on tiny_2uav and small_2uav, whose joint MDP is exact,
the Monte Carlo estimate of VE and its 95% interval are checked against the exact VE of given
values, on-policy and off-policy. The per-step importance ratios a prediction learner weights
its updates with beyond the exact bound are the exact tables' entries, bit for bit, and the
step-size scale of a dense map comes from its structure. A prediction learner on a scenario
above the exact bound (``N3``: 3 UAVs on 10 x 10, 10^6 joint states x 64 joint actions)
trains, is bit-identical per seed, resumes exactly, and ``evaluate.py`` shows its labelled
estimate; what it cannot do is refused. Through the Trainer and evaluate's ``main`` in process
by default; through ``train.py`` and ``evaluate.py`` themselves, and their exit-2 refusals,
under ``-m slow``.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from deepnoma.actions import joint_index
from deepnoma.agents import make_agent, trainability_problems
from deepnoma.agents.prediction import PredictionLearner, exact_targets
from deepnoma.approx import monte_carlo as mc
from deepnoma.approx.features import (
    FourierBasis,
    PolynomialBasis,
    RadialBasis,
    feature_matrix,
)
from deepnoma.approx.targets import (
    PolicySpec,
    clear_cache,
    exact_problem,
    resolve_policy,
    step_policy,
    step_ratio,
    uniform_step_policy,
)
from deepnoma.config import ConfigError, load_config
from deepnoma.envs.simulator import NomaSimulator
from deepnoma.oracles.policy_evaluation import epsilon_greedy_probability
from deepnoma.training.trainer import RunInterrupted, Trainer

ROOT = Path(__file__).resolve().parents[1]
N3 = """\
scenario:
  name: n3_mc
  grid: {nx: 10, ny: 10}
  n_uavs: 3
  users:
    clusters:
      - {x: [2, 3], y: [2, 3], p: 0.8}
      - {x: [8, 9], y: [8, 9], p: 0.8}
  episode_length: 20
  test_start: [[10, 1], [10, 2], [10, 3]]
"""
SMALL_MC = ["mc_states=32", "mc_rollouts=4", "gamma=0.5"]


def _wiggled(v: torch.Tensor, amplitude: float) -> torch.Tensor:
    """Values off ``v`` by a deterministic pattern: ``v + amplitude sin(s)``."""
    return v + amplitude * torch.sin(torch.arange(v.shape[0], dtype=torch.float64))


def _estimates(preset: str, target_spec: PolicySpec, behaviour_spec, amplitude, seeds, m, r):
    """The exact VE of wiggled values and the Monte Carlo estimates of it, one per seed."""
    scenario = load_config(preset).scenario
    g, a = scenario.grid.n_cells, scenario.n_actions
    target = resolve_policy(scenario, target_spec, 1024)
    behaviour = None if behaviour_spec is None else resolve_policy(scenario, behaviour_spec, 1024)
    problem = exact_problem(scenario, target, behaviour, 0.9, 1024).problem
    values = _wiggled(problem.v_pi, amplitude)
    exact = float((problem.mu * (problem.v_pi - values).square()).sum())
    found = []
    for seed in seeds:
        labels = mc.monte_carlo_labels(
            scenario,
            step_policy(target, g, a),
            None if behaviour is None else step_policy(behaviour, g, a),
            0.9,
            m,
            r,
            0.01,
            seed,
        )
        found.append(mc.monte_carlo_value_error(labels, values[joint_index(labels.cells, g)]))
    return exact, found


# ---------------------------------------------------------------------- the estimator
@pytest.mark.parametrize(
    ("target", "behaviour", "amplitude"),
    [
        (PolicySpec("uniform"), None, 40.0),  # on-policy, noisy rollouts (random collisions)
        (PolicySpec("epsilon_greedy", 0.2), PolicySpec("uniform"), 10.0),  # off-policy
    ],
)
def test_the_monte_carlo_interval_covers_the_exact_value_error(target, behaviour, amplitude):
    exact, found = _estimates("tiny_2uav", target, behaviour, amplitude, range(6), 256, 8)
    for est in found:
        assert est.low <= exact <= est.high, (exact, est)
        assert est.half_width < 0.7 * exact  # an interval that says something
    # Unbiased: the mean of six independent estimates is within three of its standard errors
    # (each seed's from its interval's half-width, t(255) = 1.97).
    mean = sum(e.estimate for e in found) / 6
    standard_error = sum(e.half_width for e in found) / 6 / 1.97 / 6**0.5
    assert abs(mean - exact) < 3 * standard_error, (mean, exact)


def test_the_monte_carlo_interval_covers_the_exact_value_error_on_small_2uav():
    spec = PolicySpec("epsilon_greedy", 0.2)
    exact, found = _estimates("small_2uav", spec, PolicySpec("uniform"), 10.0, range(5), 512, 8)
    assert sum(e.low <= exact <= e.high for e in found) >= 4, (exact, found)
    assert all(abs(e.estimate - exact) < 0.3 * exact for e in found), (exact, found)


def test_the_labels_are_reproducible_and_draw_from_their_own_streams():
    scenario = load_config("tiny_2uav").scenario
    before = torch.get_rng_state()
    clear_cache()
    args = (scenario, uniform_step_policy(), None, 0.9, 16, 3, 0.01)
    a = mc.monte_carlo_labels(*args, seed=5)
    clear_cache()
    b = mc.monte_carlo_labels(*args, seed=5)
    assert a is not b
    for key in ("cells", "steps", "mean", "variance"):
        assert torch.equal(getattr(a, key), getattr(b, key)), key
    assert torch.equal(torch.get_rng_state(), before)  # the global stream never moved
    c = mc.monte_carlo_labels(*args, seed=6)
    assert not torch.equal(a.mean, c.mean)
    # Distinct cells per UAV at step 0 (the random start), steps within the episode.
    assert int(a.steps.min()) >= 0 and int(a.steps.max()) < scenario.episode_length
    assert mc.monte_carlo_labels(*args, seed=5) is mc.monte_carlo_labels(*args, seed=5)


def test_the_horizon_bounds_the_truncation_and_the_reward_bound_holds():
    for gamma, r_max, tol in ((0.9, 100.0, 0.01), (0.5, 72.0, 1e-3), (0.99, 1.0, 0.1)):
        h = mc.horizon(gamma, r_max, tol)
        tail = r_max / (1 - gamma)
        assert gamma**h * tail <= tol < gamma ** (h - 1) * tail
    assert mc.horizon(0.0, 5.0, 1e-9) == 1
    # Every slot's reward is within the bound: the exact expected rewards of tiny_2uav (users
    # always there) and the sum-rates drawn in slots of n4_uav.
    tiny = load_config("tiny_2uav").scenario
    from deepnoma.approx.targets import problem_mdp

    assert float(problem_mdp(tiny, 64).reward.abs().max()) <= mc.reward_bound(tiny)
    n4 = load_config("n4_uav").scenario
    sim = NomaSimulator(n4, batch_size=256, seed=1)
    for _ in range(3):
        out = sim.step(sim.action_mask().to(torch.int64).argmax(-1))
        assert float(out.rewards.central.abs().max()) <= mc.reward_bound(n4)


def test_the_estimate_is_unbiased_for_labels_of_known_variance():
    """With the labels' noise subtracted, noisy labels of exact values give VE's mean."""
    cells = torch.zeros(4000, 2, dtype=torch.int64)
    generator = torch.Generator().manual_seed(0)
    truth = torch.randn(4000, generator=generator, dtype=torch.float64) * 3
    # R = 4 rollouts of variance 25 each: the mean's noise has variance 25 / 4.
    noise = torch.randn(4000, 4, generator=generator, dtype=torch.float64) * 5
    returns = truth.unsqueeze(-1) + noise
    labels = mc.MonteCarloLabels(
        cells, cells[:, 0], returns.mean(-1), returns.var(-1), 4, 1, 0.0, 1.0, 0, "k"
    )
    est = mc.monte_carlo_value_error(labels, torch.zeros(4000, dtype=torch.float64))
    assert est.low <= 9.0 <= est.high  # E (truth - 0)^2 = 9, the noise's 25 / 4 removed
    naive = float((returns.mean(-1)).square().mean())
    assert naive > est.high  # without the correction the noise would be counted
    # Paired: the difference of two value vectors on the same labels, exactly VE's difference.
    other = torch.full((4000,), 1.0, dtype=torch.float64)
    diff = mc.value_error_difference(labels, torch.zeros(4000, dtype=torch.float64), other)
    torch.testing.assert_close(
        torch.tensor(diff.estimate),
        torch.tensor(est.estimate - mc.monte_carlo_value_error(labels, other).estimate),
    )
    exact = 2 * float(truth.mean()) - 1  # mean t^2 - mean (t - 1)^2 over these states
    assert diff.low <= exact <= diff.high
    assert diff.half_width < 0.5 * est.half_width  # tighter than either VE interval


# ---------------------------------------------------------------------- ratios and step sizes
def test_per_step_ratios_equal_the_table_ratios_bit_for_bit():
    scenario = load_config("tiny_2uav").scenario
    g, a, n = scenario.grid.n_cells, scenario.n_actions, scenario.n_uavs
    sim = NomaSimulator(scenario, batch_size=1)
    states = torch.arange(g**n)
    cells = torch.stack([states // g, states % g], -1)
    mask = sim.allowed[cells]  # [S, N, A] each UAV's allowed moves
    n_allowed = mask.sum(-1).prod(-1)
    opt = resolve_policy(scenario, PolicySpec("epsilon_greedy", 0.3), 1024)
    pairs = [
        (opt, resolve_policy(scenario, PolicySpec("epsilon_greedy", 0.6), 1024, around=opt)),
        (opt, resolve_policy(scenario, PolicySpec("uniform"), 1024)),
        (resolve_policy(scenario, PolicySpec("optimal"), 1024), opt),
    ]
    for target, behaviour in pairs:
        table = torch.where(
            behaviour.probabilities > 0,
            target.probabilities / behaviour.probabilities.clamp_min(1e-300),
            0.0,
        )
        t_step, b_step = step_policy(target, g, a), step_policy(behaviour, g, a)
        for joint in range(a**n):
            taken = torch.full_like(states, joint)
            allowed = behaviour.probabilities[:, joint] > 0
            greedy_t = joint_index(t_step.greedy(cells, mask), a)
            greedy_b = joint_index(b_step.greedy(cells, mask), a)
            pi = epsilon_greedy_probability(greedy_t, taken, n_allowed, t_step.epsilon)
            b = epsilon_greedy_probability(greedy_b, taken, n_allowed, b_step.epsilon)
            assert torch.equal(pi[allowed], target.probabilities[allowed, joint])
            assert torch.equal(b[allowed], behaviour.probabilities[allowed, joint])
            assert torch.equal(step_ratio(pi, b)[allowed], table[allowed, joint])


@pytest.mark.parametrize(
    "fmap",
    [
        PolynomialBasis(5, 5, 2, 2),
        FourierBasis(5, 5, 2, 2, max_degree=3),
        RadialBasis(5, 5, 2, 3),
        RadialBasis(5, 4, 2, 2, sigma=0.3),
    ],
    ids=["polynomial", "fourier", "rbf", "rbf-narrow"],
)
def test_a_dense_maps_largest_square_norm_comes_from_its_structure(fmap):
    enumerated = float(feature_matrix(fmap).square().sum(-1).max())
    if isinstance(fmap, RadialBasis):
        assert fmap.max_square_norm() == pytest.approx(enumerated, rel=1e-12)
    else:
        assert fmap.max_square_norm() == enumerated


# ---------------------------------------------------------------------- a learner beyond
def _n3(tmp_path: Path, agent: str, *settings: str, extra: tuple[str, ...] = ()):
    path = tmp_path / "n3_mc.yaml"
    path.write_text(N3)
    overrides = [
        f"agent={agent}",
        *(f"agents.{agent}.{s}" for s in (*SMALL_MC, *settings)),
        "train.envs=8",
        "train.steps_per_batch=7",
        "train.total_frames=1400",
        "train.checkpoint_every=13",
        "train.eval_every=5",
        "train.progress=false",
        *extra,
    ]
    return path, load_config(str(path), overrides)


def test_a_prediction_learner_beyond_the_exact_bound_trains_and_resumes_exactly(tmp_path):
    _, cfg = _n3(tmp_path, "n_step_td", "features=polynomial", "order=1", "initial_value=50")
    assert not exact_targets(cfg.scenario) and trainability_problems(cfg) == []
    learner = make_agent(cfg, NomaSimulator(cfg.scenario, batch_size=8), seed=0)
    assert isinstance(learner, PredictionLearner) and learner.target is None
    assert learner.scale == 1.0 / learner.features.n_features  # polynomial: max ||x||^2 = F
    labels = learner.monte_carlo()
    # The constant start is exact on the constant feature.
    assert torch.allclose(
        learner.values_at(labels.cells), torch.full((32,), 50.0, dtype=torch.float64)
    )
    done = Trainer(cfg, tmp_path / "full").run()
    again = Trainer(cfg, tmp_path / "again").run()
    cut = tmp_path / "cut"
    with pytest.raises(RunInterrupted):
        Trainer(cfg, cut).run(stop_after=13)
    resumed = Trainer(cfg, cut).run(resume=True)
    objectives = done["objectives"]
    assert set(objectives) == {
        "value_error_mc",
        "value_error_mc_ci95_low",
        "value_error_mc_ci95_high",
    }
    assert objectives["value_error_mc_ci95_low"] < objectives["value_error_mc"]
    assert objectives["value_error_mc"] < objectives["value_error_mc_ci95_high"]
    assert again["objectives"] == objectives and resumed["objectives"] == objectives
    tables = [torch.load(p / "tables.pt") for p in (tmp_path / "full", tmp_path / "again", cut)]
    assert set(tables[0]) == {"w"}  # no table over the 10^6 joint states
    assert all(torch.equal(t["w"], tables[0]["w"]) for t in tables)
    ref = done["reference"]
    assert ref["objective"] == "monte_carlo"
    assert ref["monte_carlo"]["label"] == mc.LABEL
    assert ref["monte_carlo"]["states"] == 32 and ref["monte_carlo"]["rollouts"] == 4
    assert ref["monte_carlo"]["truncation_bias_bound"] <= 0.01


def test_off_policy_beyond_the_exact_bound_weights_by_per_step_ratios(tmp_path):
    """TDC around a finished decentralized run: target its greedy policy, behaviour epsilon-
    greedy around it; the ratios are 0 off the greedy action and 1 / (1 - e + e / n) on it."""
    path, _ = _n3(tmp_path, "tdc")
    control = load_config(
        str(path), ["agent=decentral_q", "train.envs=8", "train.total_frames=800"]
    )
    Trainer(control, tmp_path / "q").run()
    _, cfg = _n3(tmp_path, "tdc", "target=greedy", f"target_run={tmp_path / 'q'}")
    learner = make_agent(cfg, NomaSimulator(cfg.scenario, batch_size=8), seed=0)
    from deepnoma.envs import UavNomaEnv

    env = UavNomaEnv(cfg.scenario, batch_size=8, seed=2)
    td = env.reset()
    td = learner.policy(td)
    batch = td.unsqueeze(1)
    rho = learner._ratios(batch)[:, 0]
    greedy = learner._step_greedy(learner.target_step, td)
    on = (td["agents", "action"] == greedy).all(-1)
    n = td["agents", "action_mask"].sum(-1).prod(-1).double()
    want = torch.where(on, 1.0 / (0.5 + 0.5 / n), 0.0)
    torch.testing.assert_close(rho, want, rtol=1e-15, atol=0)
    metrics = Trainer(cfg, tmp_path / "tdc").run()
    assert metrics["reference"]["behaviour"].startswith("epsilon-greedy (0.5) around run")


def _check_report(run: Path, report: Path) -> None:
    """The report of one Monte Carlo prediction run: its estimate under its own label."""
    metrics = json.loads((run / "metrics.json").read_text())
    estimate = metrics["objectives"]["value_error_mc"]
    table = (report / "prediction.md").read_text()
    header = table.splitlines()[0].split(" | ")
    assert mc.LABEL in header and "VE (95% CI)" in header
    row = next(line for line in table.splitlines() if line.startswith("| semi_gradient_td"))
    cells = row.split(" | ")
    assert cells[header.index(mc.LABEL)].startswith(f"{estimate:.4g} [")
    assert cells[header.index("VE (95% CI)")] == "-"  # never in the exact column
    assert "never an exact value" in table
    (result,) = json.loads((report / "results.json").read_text())["prediction"]["rows"]
    assert result["objective"] == "monte_carlo" and result["value_error"] is None
    assert result["value_error_mc"] == estimate
    assert (report / "value_error_mc_curves.png").is_file()
    assert not (report / "value_error_curves.png").exists()  # the exact VE's figure


def test_the_report_shows_the_labelled_estimate(tmp_path):
    from deepnoma.commands.evaluate import main

    extra = ("train.steps_per_batch=40", "train.total_frames=1600", "train.eval_every=2")
    _, cfg = _n3(tmp_path, "semi_gradient_td", extra=extra)
    run = tmp_path / "runs" / "sgtd"
    Trainer(cfg, run).run()  # 5 batches of 8 x 40 slots, evaluated after 2, 4 and 5
    report = tmp_path / "report"
    assert main([str(run), f"out={report}"]) == 0
    _check_report(run, report)


@pytest.mark.slow
def test_train_py_and_evaluate_py_show_the_labelled_estimate(tmp_path, run_script):
    path, _ = _n3(tmp_path, "semi_gradient_td")
    run = tmp_path / "runs" / "sgtd"
    args = [f"agents.semi_gradient_td.{s}" for s in SMALL_MC]
    out = run_script(
        "train.py",
        f"config={path}",
        "agent=semi_gradient_td",
        *args,
        "train.envs=8",
        "train.total_frames=3200",  # 10 batches of 8 x 40 slots
        "train.eval_every=5",
        "train.progress=false",
        f"run_dir={run}",
        timeout=300,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    report = tmp_path / "report"
    out = run_script("evaluate.py", str(run), f"out={report}", timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    _check_report(run, report)


def test_what_monte_carlo_targets_cannot_do_is_refused_with_its_fix():
    (problem,) = trainability_problems(load_config("n4_uav", ["agent=off_policy_td"]))
    assert problem.startswith("agents.off_policy_td.target=optimal needs value iteration's Q*")
    assert "target_run=<a finished run" in problem
    cfg = load_config("n4_uav", ["agent=gradient_mc", "agents.gradient_mc.target=epsilon_greedy"])
    assert "target=epsilon_greedy without target_run" in trainability_problems(cfg)[0]
    cfg = load_config(
        "n4_uav",
        [
            "agent=semi_gradient_td",
            *(f"agents.semi_gradient_td.{s}" for s in ("mc_states=4096", "mc_rollouts=128")),
        ],
    )
    (problem,) = trainability_problems(cfg)
    assert "mc_states=4096 x mc_rollouts=128 = 524,288 rollouts" in problem
    cfg = load_config(
        "n4_uav",
        [
            "agent=semi_gradient_td",
            "agents.semi_gradient_td.features=rbf",
            "agents.semi_gradient_td.rbf_per_axis=2",
            "agents.semi_gradient_td.initial_value=3",
        ],
    )
    assert "initial_value=3 with features=rbf" in trainability_problems(cfg)[0]
    assert trainability_problems(load_config("n4_uav", ["agent=semi_gradient_td"])) == []
    for key, value in (("mc_states", "1"), ("mc_rollouts", "1"), ("mc_tolerance", "0")):
        with pytest.raises(ConfigError, match=f"agents.n_step_td.{key}"):
            load_config("n4_uav", ["agent=n_step_td", f"agents.n_step_td.{key}={value}"])


def _refused(run_script, tmp_path: Path, args: list[str], message: str) -> None:
    out = run_script(
        str(ROOT / "train.py"),
        "config=n4_uav",
        *args,
        "train.total_frames=640",
        "train.progress=false",
        cwd=tmp_path,
        timeout=120,
    )
    assert out.returncode == 2, out.stderr[-3000:]
    assert "Traceback" not in out.stderr and message in out.stderr, out.stderr
    assert not (tmp_path / "runs").exists()


@pytest.mark.slow
def test_train_py_refuses_what_monte_carlo_targets_cannot_do(tmp_path, run_script):
    _refused(run_script, tmp_path, ["agent=off_policy_td"], "agents.off_policy_td.target=optimal")
    for key, value in (("mc_states", "1"), ("mc_tolerance", "0"), ("mc_rollouts", "1e9")):
        args = ["agent=semi_gradient_td", f"agents.semi_gradient_td.{key}={value}"]
        _refused(run_script, tmp_path, args, f"agents.semi_gradient_td.{key}")
