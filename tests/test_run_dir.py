"""The run folder's guarantees: exclusive claims, safe resumes, checkpoints, TensorBoard, errors."""

import errno
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
import yaml
from helpers import snapshot as _snapshot
from helpers import tb_scalars

from deepnoma.config import ConfigError, load_config
from deepnoma.errors import CheckpointError, RunDirError, TrainingDiverged
from deepnoma.training.run_dir import RunDir, config_hash, run_config_yaml
from deepnoma.training.trainer import RunInterrupted, Trainer

ROOT = Path(__file__).resolve().parents[1]
# 40 env steps a batch, 200 batches: a second or two on one core.
SMALL = [
    "config=small_2uav",
    "agent=central_q",
    "train.envs=8",
    "train.steps_per_batch=5",
    "train.total_frames=8000",
    "train.checkpoint_every=1",
    "train.eval_every=0",
    "train.progress=false",
]


def _small(*changes: str) -> list[str]:
    """SMALL with some keys set to other values (a key may be given once on a command line)."""
    keys = {c.partition("=")[0] for c in changes}
    return [a for a in SMALL if a.partition("=")[0] not in keys] + list(changes)


TINY = [
    "train.envs=16",
    "train.total_frames=12800",
    "train.eval_every=4",
    "train.checkpoint_every=3",
    "train.log_every=1",
    "train.progress=false",
]


def _cfg(*extra: str):
    return load_config("paper_2uav", [*TINY, *extra])


@pytest.fixture
def cli(monkeypatch, tmp_path):
    """Run ``train.py`` or ``evaluate.py`` in this process: (exit status, stdout, stderr)."""
    import contextlib
    import io

    from deepnoma.cli import main_guard
    from deepnoma.commands import evaluate, train

    monkeypatch.chdir(tmp_path)

    def run(script: str, *args: str):
        module = {"train.py": train, "evaluate.py": evaluate}[script]
        monkeypatch.setattr(sys, "argv", [script, *args])
        out, err = io.StringIO(), io.StringIO()
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            with pytest.raises(SystemExit) as exit_info:
                main_guard(module.main, module.__doc__)
        return subprocess.CompletedProcess(
            args, exit_info.value.code, out.getvalue(), err.getvalue()
        )

    return run


@pytest.fixture(scope="module")
def _finished_once(tmp_path_factory):
    run = tmp_path_factory.mktemp("finished") / "run"
    out = subprocess.run(
        [sys.executable, "train.py", *SMALL, f"run_dir={run}"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr
    return run


@pytest.fixture
def finished(_finished_once, tmp_path):
    """A copy of a finished small_2uav run made by train.py (trained once per module)."""
    run = tmp_path / "finished"
    shutil.copytree(_finished_once, run, ignore=shutil.ignore_patterns(".lock"))
    return run


# ---------------------------------------------------------------------- claiming a folder
def test_run_dir_pointing_at_an_existing_run_is_refused_and_nothing_changes(finished, run_script):
    before = _snapshot(finished)
    out = run_script("train.py", *SMALL, "seed=3", f"run_dir={finished}")
    assert out.returncode == 2, out.stderr
    assert f"already holds a run: continue it with resume={finished}" in out.stderr
    assert "Traceback" not in out.stderr
    assert _snapshot(finished) == before


def test_a_non_empty_folder_or_a_file_is_refused(tmp_path, cli):
    (tmp_path / "notes.txt").write_text("mine")
    out = cli("train.py", *SMALL, f"run_dir={tmp_path}")
    assert out.returncode == 2 and "is not empty (notes.txt)" in out.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.txt"]
    out = cli("train.py", *SMALL, f"run_dir={tmp_path / 'notes.txt'}")
    assert out.returncode == 2 and "is a file, not a folder" in out.stderr


def test_two_claims_of_one_folder_exclude_each_other(tmp_path):
    cfg = _cfg()
    first = RunDir.claim(cfg, tmp_path / "run")
    with pytest.raises(RunDirError, match="already holds a run"):
        RunDir.claim(cfg, tmp_path / "run")
    with pytest.raises(RunDirError, match=r"in use by another process \(pid \d+\)"):
        # A second process opening the same run: flock excludes another open file.
        RunDir.open(tmp_path / "run")
    first.release()
    RunDir.open(tmp_path / "run").release()


def test_a_resume_while_another_process_trains_is_refused(finished, cli):
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import sys, time; from deepnoma.training.run_dir import RunDir; "
            f"r = RunDir.open({str(finished)!r}); print('held', flush=True); time.sleep(60)",
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert holder.stdout.readline().strip() == "held"
        out = cli("train.py", f"resume={finished}", "train.total_frames=16000")
        assert out.returncode == 2, out.stderr
        assert f"in use by another process (pid {holder.pid})" in out.stderr
    finally:
        holder.kill()
        holder.wait()


def test_a_failed_claim_on_a_read_only_disk_says_so(tmp_path, monkeypatch):
    def read_only(*args, **kwargs):
        raise OSError(errno.EROFS, "Read-only file system")

    monkeypatch.setattr(Path, "mkdir", read_only)
    with pytest.raises(RunDirError, match=r"cannot create the run folder .*Read-only"):
        RunDir.claim(_cfg(), tmp_path / "run")


# ---------------------------------------------------------------------- resuming
def test_a_refused_resume_leaves_config_yaml_as_it_was(finished, cli):
    before = (finished / "config.yaml").read_bytes()
    for args, fragment in (
        (["train.total_frames=4000"], "below the 8,000 env steps this run has already trained"),
        (["train.total_frames=lots"], "train.total_frames = 'lots'"),
        (["agents.central_q.gamma=0.5"], "cannot change agents.central_q.gamma when resuming"),
    ):
        out = cli("train.py", f"resume={finished}", *args)
        assert out.returncode == 2, out.stderr
        assert fragment in out.stderr, out.stderr
        assert (finished / "config.yaml").read_bytes() == before


def test_a_resume_refusal_names_the_differing_keys(tmp_path):
    with pytest.raises(RunInterrupted):
        Trainer(_cfg(), tmp_path).run(stop_after=3)
    other = _cfg("agents.central_q.gamma=0.5", "scenario.episode_length=20")
    with pytest.raises(
        ConfigError, match=r"differs in agents.central_q.gamma, scenario.episode_length"
    ):
        Trainer(other, tmp_path).run(resume=True)


def test_the_checkpoint_records_the_config_hash_and_versions(tmp_path):
    cfg = _cfg()
    Trainer(cfg, tmp_path).run()
    ckpt = torch.load(RunDir(tmp_path).checkpoints()[0], weights_only=False)
    assert ckpt["config_hash"] == config_hash(cfg) != config_hash(_cfg("seed=1"))
    assert ckpt["versions"]["torch"] == torch.__version__
    # Budgets and logging do not change what a run learns, so not its hash either.
    assert config_hash(_cfg("train.total_frames=25600", "train.log_every=5")) == config_hash(cfg)
    provenance = json.loads((tmp_path / "provenance.json").read_text())
    assert provenance[-1]["versions"]["torch"] == torch.__version__
    assert "argv" in provenance[-1] and "git_commit" in provenance[-1]


def test_a_run_killed_before_its_first_checkpoint_restarts_from_scratch(tmp_path, finished, cli):
    cfg = load_config(SMALL[0].split("=")[1], SMALL[1:])
    RunDir.claim(cfg, tmp_path / "early").release()  # what a kill before batch 1 leaves
    out = cli("train.py", f"resume={tmp_path / 'early'}")
    assert out.returncode == 0, out.stderr
    assert "has no checkpoint (stopped before its first one): restarting it" in out.stderr
    a = torch.load(finished / "tables.pt")["q"]
    b = torch.load(tmp_path / "early" / "tables.pt")["q"]
    assert torch.equal(a, b)


def test_resuming_a_finished_run_changes_nothing(finished, cli):
    before = _snapshot(finished)
    out = cli("train.py", f"resume={finished}")
    assert out.returncode == 0 and "has already finished (8,000 env steps)" in out.stdout
    assert _snapshot(finished) == before


# ---------------------------------------------------------------------- checkpoints
def test_only_the_newest_checkpoints_are_kept(tmp_path):
    Trainer(_cfg("train.keep_checkpoints=3"), tmp_path).run()
    names = [p.name for p in RunDir(tmp_path).checkpoints()]
    assert names == [f"step_{f:015d}.pt" for f in (12800, 11520, 9600)]


def test_a_damaged_newest_checkpoint_falls_back_to_the_previous_one(tmp_path, capfd):
    full = Trainer(_cfg(), tmp_path / "full").run()
    with pytest.raises(RunInterrupted):
        Trainer(_cfg(), tmp_path / "cut").run(stop_after=7)
    run = RunDir(tmp_path / "cut")
    newest, previous = run.checkpoints()
    newest.write_bytes(newest.read_bytes()[:200])  # truncated
    (run.checkpoint_dir / ".step_000000000004480.pt.x1.tmp").write_bytes(b"half a write")
    resumed = Trainer(_cfg(), tmp_path / "cut").run(resume=True)
    err = capfd.readouterr().err
    assert f"{newest.name} is unreadable" in err and f"falling back to {previous.name}" in err
    assert not list(run.checkpoint_dir.glob(".*.tmp"))  # the killed write's leftover is gone
    assert resumed["test_steady_sum_rate"] == full["test_steady_sum_rate"]
    a = torch.load(tmp_path / "full" / "tables.pt")["q"]
    b = torch.load(tmp_path / "cut" / "tables.pt")["q"]
    assert torch.equal(a, b)


@pytest.mark.parametrize(
    ("damage", "fragment"),
    [
        (lambda p: p.write_bytes(p.read_bytes()[:300]), "is unreadable"),
        (lambda p: p.write_bytes(os.urandom(4096)), "is unreadable"),
        (lambda p: torch.save({"weights": torch.zeros(3)}, p), "is not a deepnoma checkpoint"),
        (lambda p: p.unlink(), "has no checkpoint in checkpoints/ although it finished"),
    ],
    ids=["truncated", "random-bytes", "not-ours", "missing"],
)
def test_damaged_checkpoints_are_clear_errors_in_train_and_evaluate(
    tmp_path, finished, cli, damage, fragment
):
    for ckpt in RunDir(finished).checkpoints():
        damage(ckpt)
    out = cli("train.py", f"resume={finished}", "train.total_frames=16000")
    assert out.returncode == 2 and "Traceback" not in out.stderr, out.stderr
    assert fragment in out.stderr, out.stderr
    out = cli("evaluate.py", str(finished), f"out={tmp_path / 'rep'}", "eval.draws=4")
    assert out.returncode == 2 and "Traceback" not in out.stderr, out.stderr
    assert not (tmp_path / "rep").exists()


def test_a_checkpoint_write_on_a_full_disk_keeps_the_previous_one(tmp_path, monkeypatch):
    cfg = _cfg()
    with pytest.raises(RunInterrupted):
        Trainer(cfg, tmp_path).run(stop_after=3)
    real_save = torch.save

    def full_disk(obj, f, *args, **kwargs):
        real_save(obj, f, *args, **kwargs)
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(torch, "save", full_disk)
    with pytest.raises(CheckpointError, match="the disk is full"):
        Trainer(cfg, tmp_path).run(resume=True)
    monkeypatch.undo()
    names = [p.name for p in RunDir(tmp_path).checkpoints()]
    assert names == ["step_000000000001920.pt"]
    assert not list((tmp_path / "checkpoints").glob(".*"))


# ---------------------------------------------------------------------- TensorBoard
def test_tensorboard_after_a_crash_and_resume_equals_the_uninterrupted_run(tmp_path):
    Trainer(_cfg(), tmp_path / "full").run()
    with pytest.raises(RunInterrupted):
        # Batch 7 is logged after the checkpoint of batch 6: the crash loses it.
        Trainer(_cfg(), tmp_path / "cut").run(stop_after=7)
    cut = tb_scalars(tmp_path / "cut")
    assert max(s for s, _ in cut["train/epsilon"]) == 7 * 640
    Trainer(_cfg(), tmp_path / "cut").run(resume=True)
    full, resumed = tb_scalars(tmp_path / "full"), tb_scalars(tmp_path / "cut")
    assert full == resumed
    assert "eval/test_steady_sum_rate" in full and "final/test_steady_sum_rate" in full
    # One TensorBoard run per run folder (no tb/<timestamp> folder for the hparams).
    assert [p.name for p in (tmp_path / "full" / "tb").iterdir() if p.is_dir()] == []


def test_per_copy_env_streams_resume_bit_identically(tmp_path):
    cfg = _cfg("train.env_seeding=per_copy")
    full = Trainer(cfg, tmp_path / "full").run()
    with pytest.raises(RunInterrupted):
        Trainer(cfg, tmp_path / "cut").run(stop_after=7)
    assert (
        Trainer(cfg, tmp_path / "cut").run(resume=True)["test_steady_sum_rate"]
        == (full["test_steady_sum_rate"])
    )
    a = torch.load(tmp_path / "full" / "tables.pt")["q"]
    assert torch.equal(a, torch.load(tmp_path / "cut" / "tables.pt")["q"])
    Trainer(_cfg(), tmp_path / "shared").run()  # the default streams: another result
    assert not torch.equal(a, torch.load(tmp_path / "shared" / "tables.pt")["q"])


def test_killed_train_py_resumes_to_the_uninterrupted_run_tensorboard_included(tmp_path, cli):
    args = [*SMALL, "train.log_every=1"]
    ref = cli("train.py", *args, f"run_dir={tmp_path / 'ref'}")
    assert ref.returncode == 0, ref.stderr
    run = tmp_path / "killed"
    proc = subprocess.Popen(
        [sys.executable, "train.py", *args, f"run_dir={run}"],
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    deadline = time.monotonic() + 120
    while len(RunDir(run).checkpoints()) < 2 and proc.poll() is None:
        assert time.monotonic() < deadline, "no checkpoint appeared"
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    resumed = cli("train.py", f"resume={run}")
    assert resumed.returncode == 0, resumed.stderr
    assert tb_scalars(run) == tb_scalars(tmp_path / "ref")
    a = torch.load(tmp_path / "ref" / "tables.pt")["q"]
    assert torch.equal(a, torch.load(run / "tables.pt")["q"])


# ---------------------------------------------------------------------- preemption
def test_sigterm_writes_a_checkpoint_and_a_requeued_run_resumes_bit_identically(
    tmp_path, finished, cli
):
    run = tmp_path / "preempted"
    proc = subprocess.Popen(
        [sys.executable, "train.py", *_small("train.checkpoint_every=1000"), f"run_dir={run}"],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.monotonic() + 120
    while not (run / "tb").is_dir() and proc.poll() is None:
        assert time.monotonic() < deadline
        time.sleep(0.02)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 128 + signal.SIGTERM, err
    assert "SIGTERM received: checkpoint written at env step" in err
    (_ckpt,) = RunDir(run).checkpoints()  # checkpoint_every=1000: only the signal wrote one
    assert not (run / "metrics.json").exists()
    out = cli("train.py", f"resume={run}")
    assert out.returncode == 0, out.stderr
    a = torch.load(finished / "tables.pt")["q"]
    assert torch.equal(a, torch.load(run / "tables.pt")["q"])


# ---------------------------------------------------------------------- results
def test_evaluate_refuses_a_run_resumed_past_its_metrics(tmp_path, cli):
    Trainer(_cfg(), tmp_path / "run").run()
    assert RunDir(tmp_path / "run").is_finished()
    with pytest.raises(RunInterrupted):
        Trainer(_cfg("train.total_frames=25600"), tmp_path / "run").run(resume=True, stop_after=22)
    assert not RunDir(tmp_path / "run").is_finished()  # metrics of the old budget are gone
    out = cli("evaluate.py", str(tmp_path / "run"), "eval.draws=4")
    assert out.returncode == 2 and "has not finished" in out.stderr, out.stderr


def test_metrics_and_scored_weights_come_from_one_checkpoint(tmp_path):
    Trainer(_cfg(), tmp_path).run()
    run = RunDir(tmp_path)
    metrics = run.read_metrics()
    assert run.final_checkpoint().name == metrics["checkpoint"] == "step_000000000012800.pt"
    # A newer checkpoint than the metrics' (a resume killed before it removed them):
    newer = run.checkpoint_dir / "step_000000000019200.pt"
    payload = torch.load(run.final_checkpoint(), weights_only=False)
    torch.save({**payload, "frames": 19200}, newer)
    with pytest.raises(RunDirError, match=r"trained past its metrics.json"):
        run.final_checkpoint()
    # A copy of the final checkpoint under a newer name is no newer checkpoint: said so.
    shutil.copy(run.checkpoint_dir / metrics["checkpoint"], newer)
    with pytest.raises(
        RunDirError, match=r"holds the checkpoint of 12,800 env steps, not the 19,200"
    ):
        run.final_checkpoint()


def test_damaged_metrics_and_config_are_clear_errors(finished, tmp_path, cli):
    metrics = finished / "metrics.json"
    metrics.write_text(metrics.read_text()[:40])
    out = cli("evaluate.py", str(finished), "eval.draws=4")
    assert out.returncode == 2 and "metrics.json is damaged" in out.stderr, out.stderr
    config = finished / "config.yaml"
    lines = config.read_text().splitlines()
    cut = next(i for i, line in enumerate(lines) if line.startswith("  hover:"))
    config.write_text("\n".join(lines[:cut]))  # a valid prefix that lacks every later key
    out = cli("train.py", f"resume={finished}")
    assert out.returncode == 2 and "is damaged or incomplete" in out.stderr, out.stderr


def test_evaluate_checks_out_and_eval_keys_before_any_work(finished, tmp_path, cli):
    (tmp_path / "afile").write_text("x")
    out = cli("evaluate.py", str(finished), f"out={tmp_path / 'afile'}")
    assert out.returncode == 2 and "is a file: give a folder" in out.stderr
    out = cli("evaluate.py", str(finished), "eval.draw=5")
    assert out.returncode == 2 and "eval.draw: unknown key; did you mean 'draws'" in out.stderr


def test_metrics_never_hold_non_finite_numbers(tmp_path):
    run = RunDir(tmp_path)
    with pytest.raises(ValueError, match="Out of range float values are not JSON compliant"):
        run.write_json("metrics.json", {"x": float("nan")})
    assert not (tmp_path / "metrics.json").exists()


# ---------------------------------------------------------------------- non-finite training
def test_a_diverging_learner_stops_at_its_last_good_checkpoint(tmp_path, run_script):
    run = tmp_path / "run"
    out = run_script(
        "train.py",
        "config=tiny_1uav",
        "agent=dqn",
        "agents.dqn.lr=1e30",
        "agents.dqn.learning_starts=0",
        "agents.dqn.max_grad_norm=null",
        "train.envs=8",
        "train.total_frames=4000",
        "train.progress=false",
        "eval.draws=4",
        f"run_dir={run}",
    )
    assert out.returncode == 2, out.stderr
    assert "Traceback" not in out.stderr
    assert "non-finite" in out.stderr and "at env step" in out.stderr, out.stderr
    assert not (run / "metrics.json").exists()
    for ckpt in RunDir(run).checkpoints():
        state = torch.load(ckpt, weights_only=False)["agent"]["loss"]
        assert all(torch.isfinite(v).all() for v in state.values() if v.is_floating_point())


def test_a_nan_in_the_table_is_caught_before_the_checkpoint(tmp_path):
    cfg = _cfg()
    trainer = Trainer(cfg, tmp_path)
    update = trainer.agent.update

    def poisoned(batch):
        metrics = update(batch)
        trainer.agent.q[0, 0] = float("nan")
        return {k: v for k, v in metrics.items() if k != "td_error_abs"}

    trainer.agent.update = poisoned
    with pytest.raises(TrainingDiverged, match=r"non-finite q at env step 1,920 .batch 3."):
        trainer.run()
    assert RunDir(tmp_path).checkpoints() == []
    assert not (tmp_path / "metrics.json").exists()


def test_total_frames_that_is_not_a_whole_batch_is_rounded_with_a_notice(tmp_path, cli):
    out = cli("train.py", *_small("train.total_frames=1"), f"run_dir={tmp_path / 'r'}")
    assert out.returncode == 0, out.stderr
    assert "train.total_frames=1 is not a whole number of batches of 40" in out.stderr
    assert json.loads((tmp_path / "r" / "metrics.json").read_text())["env_steps"] == 40


def test_a_deep_learner_config_saved_before_the_demand_encoder_still_reads(tmp_path):
    cfg = load_config("tiny_2uav", ["agent=vdn"])
    data = yaml.safe_load(run_config_yaml(cfg))
    data["agents"]["vdn"].pop("encoder")
    data["agents"]["vdn"].pop("encoder_features")
    (tmp_path / RunDir.CONFIG).write_text(yaml.safe_dump(data))
    assert RunDir(tmp_path).read_config() == cfg


def test_configs_saved_before_later_keys_existed_still_read(finished):
    path = finished / "config.yaml"
    data = yaml.safe_load(path.read_text())
    data.pop("logger", None)
    data["train"].pop("env_seeding")
    data["train"].pop("seeds")
    for key in ("model", "fading", "rician_k", "association"):
        data["scenario"]["channel"].pop(key)
    data["scenario"]["users"].pop("model")
    data["scenario"].pop("observation")
    path.write_text(yaml.safe_dump(data))
    cfg = RunDir(finished).read_config()  # the defaults are what those runs did
    assert cfg.logger.backend == "tensorboard" and cfg.train.env_seeding == "shared"
    assert cfg.train.seeds == 1
    assert cfg.scenario.channel.model == "free_space" and cfg.scenario.channel.fading == "none"
    assert cfg.scenario.users.model == "static" and cfg.scenario.observation.demand == "none"
    data["train"].pop("envs")
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(RunDirError, match=r"damaged or incomplete: 1 keys missing \(train.envs\)"):
        RunDir(finished).read_config()


def test_a_run_reports_its_progress_between_checkpoints(tmp_path, monkeypatch):
    # progress.json is refreshed about once a second and at the end; a sweep's bar reads it.
    import deepnoma.training.trainer as trainer_module

    monkeypatch.setattr(trainer_module, "PROGRESS_EVERY_S", 0.0)  # every batch
    seen = []
    real = RunDir.record_progress

    def spy(self, frames):
        real(self, frames)
        seen.append(self.read_progress())

    monkeypatch.setattr(RunDir, "record_progress", spy)
    Trainer(_cfg("train.checkpoint_every=1000"), tmp_path).run()  # no checkpoint until the end
    assert seen == sorted(seen) and seen[0] > 0 and seen[-1] == 12800
    assert len(seen) == len(set(seen))  # one per batch
    run = RunDir(tmp_path)
    (run.path / run.PROGRESS).write_text("{damaged")
    assert run.read_progress() == 0
    run.discard_progress()
    assert not (run.path / run.PROGRESS).exists()
