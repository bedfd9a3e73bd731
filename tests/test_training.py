import errno
import json
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from deepnoma.config import ConfigError, load_config
from deepnoma.envs import UavNomaEnv
from deepnoma.policies import MaskedRandomPolicy
from deepnoma.training.checkpoint import CheckpointError, atomic_save, load_checkpoint
from deepnoma.training.trainer import RunInterrupted, Trainer, accumulate_episodes, new_progress

ROOT = Path(__file__).resolve().parents[1]
TINY = [
    "train.envs=16",
    "train.total_frames=12800",
    "train.eval_every=4",
    "train.checkpoint_every=3",
    "train.log_every=2",
    "train.progress=false",
]


@pytest.fixture
def cli(run_script):
    return run_script


@pytest.fixture
def in_process(monkeypatch, tmp_path):
    """A program's ``main`` under ``main_guard`` in this process: (exit status, stderr).

    What the bad-input checks need (the message and the exit status) without a new Python
    process per case; ``test_train_py_exits_2_in_its_own_process`` keeps the real process.
    """
    import contextlib
    import io

    from deepnoma import random_rollout
    from deepnoma.cli import main_guard
    from deepnoma.commands import train

    monkeypatch.chdir(tmp_path)

    def run(program: str, *args: str) -> tuple[int, str]:
        module = {"train.py": train, "random_rollout": random_rollout}[program]
        monkeypatch.setattr(sys, "argv", [program, *args])
        err = io.StringIO()
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(err):
            with pytest.raises(SystemExit) as exit_info:
                main_guard(module.main, module.__doc__ or "")
        return exit_info.value.code, err.getvalue()

    return run


@pytest.mark.parametrize("agent", ["central_q", "decentral_q", "independent_q"])
def test_resume_after_a_crash_equals_the_uninterrupted_run(tmp_path, agent):
    cfg = load_config("paper_2uav", [f"agent={agent}", *TINY])
    full = Trainer(cfg, tmp_path / "full").run()
    with pytest.raises(RunInterrupted):
        Trainer(cfg, tmp_path / "cut").run(stop_after=7)
    resumed = Trainer(cfg, tmp_path / "cut").run(resume=True)
    a = torch.load(tmp_path / "full" / "tables.pt")
    b = torch.load(tmp_path / "cut" / "tables.pt")
    assert a.keys() == b.keys()
    for key in a:
        assert torch.equal(a[key], b[key]), key
    full_curves, cut_curves = tmp_path / "full" / "curves.npz", tmp_path / "cut" / "curves.npz"
    with np.load(full_curves) as x, np.load(cut_curves) as y:
        for key in x.files:
            if key != "eval_wall_time":  # wall-clock, not part of the result
                assert np.array_equal(x[key], y[key]), key
    for key in ("env_steps", "test_steady_sum_rate", "test_final_cells", "episodes"):
        assert full[key] == resumed[key]


def test_same_seed_same_result_different_seed_differs(tmp_path):
    runs = {}
    for name, seed in (("a", 3), ("b", 3), ("c", 4)):
        cfg = load_config("paper_2uav", ["agent=decentral_q", f"seed={seed}", *TINY])
        Trainer(cfg, tmp_path / name).run()
        runs[name] = torch.load(tmp_path / name / "tables.pt")["q"]
    assert torch.equal(runs["a"], runs["b"])
    assert not torch.equal(runs["a"], runs["c"])


def test_resume_refuses_a_different_config(tmp_path):
    cfg = load_config("paper_2uav", TINY)
    with pytest.raises(RunInterrupted):
        Trainer(cfg, tmp_path).run(stop_after=3)
    other = load_config("paper_2uav", [*TINY, "agents.central_q.gamma=0.5"])
    with pytest.raises(ConfigError, match=r"differs in agents.central_q.gamma"):
        Trainer(other, tmp_path).run(resume=True)


def test_atomic_save_keeps_the_previous_checkpoint_when_a_write_fails(tmp_path, monkeypatch):
    path = tmp_path / "ckpt.pt"
    atomic_save({"step": 1}, path)

    def broken_save(obj, f):
        f.write(b"partial garbage")
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(torch, "save", broken_save)
    with pytest.raises(CheckpointError, match=r"the disk is full .its previous version is kept"):
        atomic_save({"step": 2}, path)
    monkeypatch.undo()
    assert load_checkpoint(path) == {"step": 1}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ckpt.pt"]


def test_a_truncated_checkpoint_fails_with_its_name(tmp_path):
    path = tmp_path / "ckpt.pt"
    atomic_save({"weights": torch.arange(1000)}, path)
    path.write_bytes(path.read_bytes()[:100])
    with pytest.raises(CheckpointError, match=r"ckpt\.pt"):
        load_checkpoint(path)
    with pytest.raises(CheckpointError, match="no checkpoint"):
        load_checkpoint(tmp_path / "missing.pt")


def test_train_and_evaluate_end_to_end(tmp_path, cli):
    runs = []
    args = ["train.envs=32", "train.total_frames=64000", "train.eval_every=10"]
    for agent in ("central_q", "decentral_q"):
        if agent == "central_q":
            out = cli(
                "train.py",
                "config=small_2uav_det",
                f"agent={agent}",
                *args,
                "train.progress=false",
                f"run_dir={tmp_path / agent}",
            )
            assert out.returncode == 0, out.stderr
        else:  # through the Trainer that train.py calls, sparing a process
            cfg = load_config("small_2uav_det", [f"agent={agent}", *args, "train.progress=false"])
            Trainer(cfg, tmp_path / agent).run()
        runs.append(tmp_path / agent)
        files = sorted(p.name for p in (tmp_path / agent).iterdir())
        assert files == [
            ".lock",
            "checkpoints",
            "config.yaml",
            "curves.npz",
            "metrics.json",
            "progress.json",
            "provenance.json",
            "tables.pt",
            "tb",
        ]
        metrics = json.loads((tmp_path / agent / "metrics.json").read_text())
        assert metrics["env_steps"] == 64000 and metrics["complete"]
        # Finite, at most two UAVs' full rate, at least the collision penalty.
        assert -50.0 <= metrics["test_steady_sum_rate"] < 2 * 21.0
        assert list((tmp_path / agent / "tb").rglob("events.out.tfevents.*"))
    report = tmp_path / "report"
    out = cli("evaluate.py", *map(str, runs), f"out={report}", "eval.draws=16")
    assert out.returncode == 0, out.stderr
    for name in (
        "table.md",
        "table.csv",
        "results.json",
        "fig1_trajectory_central_q.png",
        "fig2_returns_central_q.png",
        "fig3_sum_rate_central_vs_optimization.png",
        "fig4_trajectory_decentral_q.png",
        "fig5_returns_decentral_q.png",
        "fig6_sum_rate_all_methods.png",
        "learning_curves.png",
    ):
        assert (report / name).stat().st_size > 0, name
    rows = {r["method"]: r for r in json.loads((report / "results.json").read_text())["rows"]}
    assert set(rows) == {"optimization", "oracle_static", "oracle_vi", "central_q", "decentral_q"}
    # Nothing beats the optimal policy from the test start, and no fixed placement beats the
    # best one in steady state (up to Monte Carlo noise on common draws: p = 1 here, so none).
    for name in ("central_q", "decentral_q", "optimization"):
        assert rows[name]["steady_sum_rate"] <= rows["oracle_static"]["steady_sum_rate"] + 1e-9
    assert rows["central_q"]["value_loss_vs_vstar"] >= -1e-9
    assert "| central_q |" in (report / "table.md").read_text()


@pytest.mark.parametrize(
    ("args", "fragment"),
    [
        (["agent=centrl_q"], "did you mean 'central_q'"),
        (["scenario.grid.nxx=3"], "scenario.grid.nxx: unknown key; did you mean 'nx'"),
        (["train.envs=zero"], "train.envs = 'zero'"),
        (["config=paper_2uv"], "did you mean 'paper_2uav'"),
        (["config=n4_uav", "agent=central_q"], "use agent=decentral_q"),
        (["--fast"], "unknown option '--fast'"),
        (["foo"], "unexpected argument 'foo'"),
        (["runtime.device=tpu9"], "runtime.device='tpu9' is not a torch device"),
        (["-m", "reuse=yes", "seed=0,1"], "reuse='yes': give reuse=true or reuse=false"),
    ],
)
def test_train_py_rejects_bad_input_before_running(tmp_path, args, fragment, in_process):
    code, stderr = in_process("train.py", *args)
    assert code == 2
    assert fragment in stderr, stderr
    assert "Traceback" not in stderr
    assert not (tmp_path / "runs").exists()


_DEEP = "[" * 5000 + "0" + "]" * 5000


@pytest.mark.parametrize(
    ("args", "fragment"),
    [
        # One rule for repeated keys: a config key is refused as a repeated config= is.
        (["seed=0", "seed=1"], "seed= given twice ('0' and '1'): give each key once"),
        (["logger=csv", "logger.backend=csv"], "logger.backend= given twice"),
        (["reuse=maybe"], "reuse='maybe': give reuse=true or reuse=false"),
        (["run_dir="], "run_dir= is empty"),
        (
            ["agent=dqn", "agents.central_q.alpha=0.5"],
            "agents.central_q.alpha=0.5 sets a key of the learner central_q, but agent=dqn is "
            "trained: it would change nothing",
        ),
        (["seed=1180591620717411303424"], "seed = 1180591620717411303424: Input should be less"),
        (["eval.seed=1180591620717411303424"], "eval.seed = 1180591620717411303424"),
        (["agents.central_q.init_q=1e300"], "init_q=1e+300 does not fit the float32 table"),
        (["train.total_frames=9007199254740993.0"], "is too large to be exact as a float"),
        (["seed=9223372036854775807", "train.seeds=2"], "above the largest seed"),
        (["seed=${train.envs}"], "seed refers to train.envs, which neither the config file"),
        ([f"seed={_DEEP}"], "override seed= nests lists or mappings more than 100 deep"),
    ],
)
def test_train_py_refuses_before_printing_the_config(tmp_path, args, fragment, in_process):
    # Under --cfg job, which prints the config: each refusal comes before it, and before any run.
    code, stderr = in_process("train.py", "--cfg", "job", "config=tiny_2uav", *args)
    assert code == 2, stderr
    assert fragment in stderr, stderr[-2000:]
    assert "Traceback" not in stderr
    assert not (tmp_path / "runs").exists()


def test_an_argument_longer_than_a_file_name_is_an_override(in_process, capsys):
    # 25 probabilities written long: a 1,000-character value, once probed as a path (ENAMETOOLONG).
    rows = ", ".join(
        "[" + ", ".join(["0.500000000000000000000000000000"] * 5) + "]" for _ in range(5)
    )
    users = f"scenario.users={{model: static, clusters: [], prob_map: [{rows}]}}"
    assert len(users.encode()) > 255
    code, stderr = in_process("train.py", "--cfg", "job", "config=tiny_2uav", users)
    assert code == 0 and "Traceback" not in stderr, stderr[-2000:]


def test_memory_that_cannot_fit_is_refused_before_anything_runs(tmp_path, in_process, monkeypatch):
    from deepnoma.agents import trainability_problems
    from deepnoma.config import memory

    cfg = load_config("tiny_2uav", ["train.envs=1000000000", "eval.draws=100000000"])
    problems = trainability_problems(cfg)  # the machine's memory: far below these
    assert len(problems) == 2, problems
    assert problems[0].startswith("train.envs=1,000,000,000: a batch of train.envs x ")
    assert problems[1].startswith("eval.draws=100,000,000: the test of eval.draws x eval.slots")
    assert cfg.memory_problems(available=1 << 50) == []  # a petabyte holds them
    small = load_config("tiny_2uav", ["train.envs=64", "train.total_frames=2560", "eval.draws=4"])
    need = small.batch_bytes()
    assert small.test_bytes() < need  # the batch is the larger
    assert small.memory_problems(available=need) == []  # the bound is the limit
    (problem,) = small.memory_problems(available=need - 1)
    assert problem.startswith("train.envs=64: a batch of train.envs x steps_per_batch = 2,560")
    monkeypatch.setattr(memory, "device_memory", lambda device: need - 1)
    code, stderr = in_process(
        "train.py",
        "config=tiny_2uav",
        "train.envs=64",
        "train.total_frames=2560",
        "train.progress=false",
        "eval.draws=4",
    )
    assert code == 2 and "train.envs=64: a batch of train.envs x steps_per_batch" in stderr, stderr
    assert f"more than the {(need - 1) / 1024:.1f} KiB of memory of cpu" in stderr
    assert not (tmp_path / "runs").exists()


@pytest.mark.parametrize("agent", ["central_q", "decentral_q", "linear_sarsa", "dqn", "vdn"])
def test_the_memory_estimate_is_a_lower_bound_of_the_real_tensors(tmp_path, agent):
    from deepnoma.test_scenario import common_draws
    from deepnoma.training.trainer import probed_collector

    cfg = load_config(
        "tiny_2uav",
        [
            f"agent={agent}",
            "train.envs=4",
            "train.steps_per_batch=5",
            "eval.draws=3",
            "eval.slots=7",
            "eval.steady_slots=3",
        ],
    )
    trainer = Trainer(cfg, tmp_path / "run")
    collector = probed_collector(
        trainer.env, trainer.agent.policy, trainer.frames_per_batch, trainer.agent.generators()
    )
    batch = next(iter(collector))
    collector.shutdown()
    assert cfg.batch_bytes() <= sum(t.numel() * t.element_size() for t in batch.values(True, True))
    test = cfg.scenario.model_copy(update={"episode_length": cfg.eval.slots})
    env = UavNomaEnv(test, batch_size=cfg.eval.draws, start_cells=cfg.scenario.test_start)
    td = env.rollout(cfg.eval.slots, trainer.agent.greedy_policy(), break_when_any_done=False)
    held = sum(t.numel() * t.element_size() for t in td.values(True, True))
    assert cfg.test_bytes() <= held + common_draws(cfg.scenario, cfg.eval).numel()


def test_train_py_exits_2_in_its_own_process(tmp_path, cli):
    out = cli(str(ROOT / "train.py"), "agent=centrl_q", cwd=tmp_path)
    assert out.returncode == 2
    assert "did you mean 'central_q'" in out.stderr and "Traceback" not in out.stderr
    assert not (tmp_path / "runs").exists()


@pytest.mark.parametrize(
    ("args", "fragment"),
    [
        (["steps=0"], "steps='0': must be a positive integer"),
        (["batch=x"], "batch='x': must be a positive integer"),
        (["foo"], "unexpected argument 'foo'"),
        (["config=tiny_1uv"], "did you mean 'tiny_1uav'"),
        (["runtime.device=tpu9"], "is not a torch device"),
    ],
)
def test_random_rollout_rejects_bad_input(args, fragment, in_process):
    code, stderr = in_process("random_rollout", *args)
    assert code == 2
    assert fragment in stderr, stderr
    assert "Traceback" not in stderr


def test_random_rollout_reports_the_env_mean_sum_rate(cli):
    out = cli(
        "-m", "deepnoma.random_rollout", "config=small_2uav", "steps=30", "batch=16", "seed=4"
    )
    assert out.returncode == 0, out.stderr
    # The same env, seed and policy stepped here: the printed mean must be this rollout's.
    env = UavNomaEnv("small_2uav", batch_size=16, seed=4)
    policy, td, total = MaskedRandomPolicy(4), env.reset(), 0.0
    for _ in range(30):
        step, td = env.step_and_maybe_reset(policy(td))
        total += step["next", "sum_rate"].double().sum().item()
    assert f"mean sum-rate per slot: {total / (30 * 16):.3f} bit/s/Hz" in out.stdout


def test_help_explains_itself(cli, monkeypatch):
    out = cli("train.py", "--help")  # one real process: the script's own entry point
    assert out.returncode == 0 and "Usage" in out.stdout
    # The other programs' help and first refusals through their cli(), in this process.
    import contextlib
    import io

    from deepnoma.commands import evaluate, reproduce

    def run(module, *args):
        monkeypatch.setattr(sys, "argv", ["prog", *args])
        out, err = io.StringIO(), io.StringIO()
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            with pytest.raises(SystemExit) as exit_info:
                module.cli()
        return exit_info.value.code, out.getvalue(), err.getvalue()

    for module in (evaluate, reproduce):
        code, stdout, _ = run(module, "--help")
        assert code == 0 and "Usage" in stdout, module.__name__
    code, _, stderr = run(evaluate)
    assert code == 2 and "give run folders" in stderr
    code, _, stderr = run(reproduce, "formats=png,tif")  # refused before anything trains
    assert code == 2 and "unknown format 'tif'" in stderr
    assert "Traceback" not in stderr


def _episodes_slot_by_slot(p, reward, done, collision):
    """The per-slot loop the trainer's bookkeeping must equal."""
    for t in range(reward.shape[1]):
        p.running_return += reward[:, t].double()
        p.running_collisions += collision[:, t].long()
        ended = done[:, t]
        if ended.any():
            r = p.running_return[ended]
            c = p.running_collisions[ended].double()
            p.waves.append([r.mean().item(), r.min().item(), r.max().item(), c.mean().item()])
            p.running_return[ended] = 0.0
            p.running_collisions[ended] = 0


@settings(max_examples=40, deadline=None)
@given(st.integers(1, 6), st.integers(1, 12), st.integers(0, 2**31), st.floats(0.0, 1.0))
def test_episode_bookkeeping_equals_the_slot_loop_bit_for_bit(b, t, seed, p_end):
    g = torch.Generator().manual_seed(seed)
    fast, slow = new_progress(b), new_progress(b)
    for _ in range(3):  # several batches: the running sums carry over
        reward = (torch.randn(b, t, generator=g) * 1e3).float()
        done = torch.rand(b, t, generator=g) < p_end
        collision = torch.rand(b, t, generator=g) < 0.3
        accumulate_episodes(fast, reward, done, collision)
        _episodes_slot_by_slot(slow, reward, done, collision)
        assert torch.equal(fast.running_return, slow.running_return)
        assert torch.equal(fast.running_collisions, slow.running_collisions)
        assert fast.waves == slow.waves
