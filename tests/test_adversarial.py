"""Damaged, misnamed and unwritable run folders, reports and sweeps (issue 28's second pass).

Each case is what an adversarial pass found ending in a traceback, a silent acceptance or a
misleading message: a run folder whose files disagree, a file where a folder belongs, a full
disk or a read-only folder, a truncated config.yaml or metrics.json, a sweep that cannot run.
Every one must end in a clear message (exit 2), or be repaired, and leave nothing half-written.
The programs run in this process (``main_guard`` around ``main``), the signal case in its own.
"""

from __future__ import annotations

import contextlib
import errno
import io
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
from helpers import snapshot

from deepnoma.config import load_config
from deepnoma.errors import CheckpointError, RunDirError
from deepnoma.training import checkpoint as checkpoint_module
from deepnoma.training.run_dir import RunDir
from deepnoma.training.trainer import Trainer

ROOT = Path(__file__).resolve().parents[1]
# Five batches of 80 env steps, a checkpoint every two and at the end: 320 and 400 kept.
ARGS = [
    "config=tiny_2uav",
    "train.envs=4",
    "train.steps_per_batch=20",
    "train.total_frames=400",
    "train.checkpoint_every=2",
    "train.log_every=1",
    "train.eval_every=0",
    "train.progress=false",
    "eval.draws=4",
]
FINAL = "step_000000000000400.pt"


def _cfg(*extra: str):
    return load_config("tiny_2uav", [*ARGS[1:], *extra])


@pytest.fixture
def cli(monkeypatch, tmp_path):
    """Run ``train.py`` or ``evaluate.py`` in this process: (exit status, stdout, stderr)."""
    from deepnoma.cli import main_guard
    from deepnoma.commands import evaluate, train

    monkeypatch.chdir(tmp_path)

    def run(script: str, *args: str) -> subprocess.CompletedProcess:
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
def _finished_once(tmp_path_factory) -> Path:
    run = tmp_path_factory.mktemp("finished") / "run"
    Trainer(_cfg(), run).run()
    return run


@pytest.fixture
def finished(_finished_once, tmp_path) -> Path:
    """A copy of a finished tiny run (trained once per module)."""
    run = tmp_path / "finished"
    shutil.copytree(_finished_once, run, ignore=shutil.ignore_patterns(".lock"))
    return run


def _q(run: Path) -> torch.Tensor:
    return torch.load(run / "tables.pt")["q"]


def _result(run: Path) -> dict:
    """A run's metrics.json without the wall-clock entries (a retrained run differs there)."""
    metrics = json.loads((run / "metrics.json").read_text())
    return {k: v for k, v in metrics.items() if k not in ("wall_time_s", "env_steps_per_s")}


# ---------------------------------------------------------------------- data that can disagree
def test_a_checkpoint_whose_name_is_not_its_content_is_refused_and_set_aside(finished, cli):
    ckpt = finished / "checkpoints"
    shutil.copy(ckpt / FINAL, ckpt / "step_000000000099999.pt")
    # Read-only programs refuse it, naming it.
    out = cli("evaluate.py", str(finished), "eval.draws=4", "animation=false")
    assert out.returncode == 2 and "Traceback" not in out.stderr, out.stderr
    assert "step_000000000099999.pt holds the checkpoint of 400 env steps, not the 99,999" in (
        out.stderr
    )
    # A resume falls back to the real one and moves the misnamed file aside.
    out = cli("train.py", f"resume={finished}", "train.total_frames=800")
    assert out.returncode == 0, out.stderr
    assert f"falling back to {FINAL}" in out.stderr and "moved it to" in out.stderr
    metrics = json.loads((finished / "metrics.json").read_text())
    assert metrics["checkpoint"] == "step_000000000000800.pt" and metrics["env_steps"] == 800
    assert RunDir(finished).checkpoints()[0].name == "step_000000000000800.pt"
    (aside,) = (finished / "damaged").iterdir()
    assert aside.name.startswith("step_000000000099999.pt.")
    assert torch.load(aside, weights_only=False)["frames"] == 400  # kept, not deleted
    full = Trainer(_cfg("train.total_frames=800"), finished.parent / "full").run()
    assert torch.equal(_q(finished), _q(finished.parent / "full"))
    assert metrics["test_steady_sum_rate"] == full["test_steady_sum_rate"]


def test_a_damaged_provenance_is_kept_aside_not_replaced(finished, cli):
    (finished / "provenance.json").write_text('[{"started": "earlier sessi')
    out = cli("train.py", f"resume={finished}", "train.total_frames=480")
    assert out.returncode == 0, out.stderr
    assert "provenance.json is damaged (JSONDecodeError" in out.stderr, out.stderr
    (aside,) = (finished / "damaged").iterdir()
    assert aside.read_text() == '[{"started": "earlier sessi'
    sessions = json.loads((finished / "provenance.json").read_text())
    assert len(sessions) == 1 and sessions[0]["argv"][1:] == [
        f"resume={finished}",
        "train.total_frames=480",
    ]


@pytest.mark.parametrize(
    ("name", "make", "said"),
    [
        ("tb", lambda p: p.write_text("x"), "tb is a file, not a folder"),
        ("checkpoints", lambda p: p.write_text("x"), "checkpoints is a file, not a folder"),
        ("metrics.json", lambda p: p.mkdir(), "metrics.json is a folder, not a file"),
        ("tables.pt", lambda p: p.mkdir(), "tables.pt is a folder, not a file"),
    ],
)
def test_a_resume_checks_what_can_fail_before_it_removes_anything(finished, cli, name, make, said):
    path = finished / name
    if path.is_dir():
        shutil.rmtree(path)
    else:
        path.unlink()
    make(path)
    before = snapshot(finished)
    out = cli("train.py", f"resume={finished}", "train.total_frames=800")
    assert out.returncode == 2 and "Traceback" not in out.stderr, out.stderr
    assert f"cannot continue the run {finished}: {finished / said}" in out.stderr, out.stderr
    assert "nothing was changed" in out.stderr
    assert snapshot(finished) == before  # metrics.json (where it was a file) is still there
    if name == "metrics.json":  # and the readers say what is in the way
        out = cli("evaluate.py", str(finished), "eval.draws=4", "animation=false")
        assert out.returncode == 2 and "metrics.json is a folder, not a file" in out.stderr


def test_an_unfinished_run_whose_checkpoints_are_a_file_is_refused_before_training(finished, cli):
    (finished / "metrics.json").unlink()  # unfinished: once it trained, then failed to save
    shutil.rmtree(finished / "checkpoints")
    (finished / "checkpoints").write_text("x")
    before = snapshot(finished)
    out = cli("train.py", f"resume={finished}")
    assert out.returncode == 2, out.stderr
    assert f"{finished / 'checkpoints'} is a file, not a folder" in out.stderr
    assert "free space" not in out.stderr and "resuming" not in out.stdout
    assert snapshot(finished) == before


def test_a_resume_into_an_unwritable_folder_is_refused_first(finished, cli, monkeypatch):
    # Tests run as root, whom chmod does not stop: os.access says what a user would meet.
    real = os.access
    monkeypatch.setattr(os, "access", lambda p, mode, **kw: Path(p) != finished and real(p, mode))
    before = snapshot(finished)
    out = cli("train.py", f"resume={finished}", "train.total_frames=800")
    assert out.returncode == 2 and f"{finished} is not writable" in out.stderr, out.stderr
    assert snapshot(finished) == before


# ---------------------------------------------------------------------- full disks, lock files
def _full_after(limit: int, real=os.fdopen):
    """``os.fdopen`` whose files raise ENOSPC once ``limit`` bytes were written (a full disk)."""

    class Full(io.RawIOBase):
        def __init__(self, f):
            self.f, self.written = f, 0

        def writable(self):
            return True

        def write(self, data):
            self.written += len(data)
            if self.written > limit:
                raise OSError(errno.ENOSPC, "No space left on device")
            return self.f.write(data)

        def flush(self):
            self.f.flush()

        def fileno(self):
            return self.f.fileno()

        def close(self):
            super().close()
            self.f.close()

    return lambda fd, mode="r", *args, **kwargs: Full(real(fd, mode, *args, **kwargs))


def test_torch_saves_full_disk_error_is_the_projects_message(finished, monkeypatch):
    # torch.save reports a failed write as RuntimeError("... unexpected pos ..."), not OSError.
    run = RunDir(finished)
    before = snapshot(finished)
    monkeypatch.setattr(checkpoint_module.os, "fdopen", _full_after(1000))
    with pytest.raises(CheckpointError) as err:
        run.save_checkpoint({"agent": {"q": torch.zeros(10_000)}}, 480, keep=5)
    msg = str(err.value)
    assert msg.startswith(f"cannot write {finished / 'checkpoints' / 'step_000000000000480.pt'}")
    assert "the disk is full" in msg and "free space or make the folder writable" in msg
    monkeypatch.undo()
    assert snapshot(finished) == before  # no temporary file, the others kept


def test_a_full_disk_while_a_resume_checkpoints_keeps_the_last_good_one(finished, cli, monkeypatch):
    monkeypatch.setattr(checkpoint_module.os, "fdopen", _full_after(4096))
    out = cli("train.py", f"resume={finished}", "train.total_frames=800")
    assert out.returncode == 2 and "Traceback" not in out.stderr, out.stderr
    assert "the disk is full" in out.stderr
    monkeypatch.undo()
    assert not list(finished.rglob(".*.tmp"))
    assert RunDir(finished).load_checkpoint()[1].name == FINAL


def test_a_claim_that_cannot_write_its_lock_or_config_leaves_no_folder(tmp_path, monkeypatch):
    def full(*args):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, "ftruncate", full)  # the lock file's pid is written after it
    with pytest.raises(RunDirError, match=r"writing \.lock failed \(the disk is full\)"):
        RunDir.claim(_cfg(), tmp_path / "run")
    assert not (tmp_path / "run").exists()
    (tmp_path / "empty").mkdir()  # an empty folder given as run_dir= stays, without a lock
    with pytest.raises(RunDirError, match="the disk is full"):
        RunDir.claim(_cfg(), tmp_path / "empty")
    assert list((tmp_path / "empty").iterdir()) == []
    monkeypatch.undo()
    monkeypatch.setattr(checkpoint_module.os, "fdopen", _full_after(0))
    with pytest.raises(CheckpointError, match=r"config.yaml: the disk is full"):
        RunDir.claim(_cfg(), tmp_path / "run")
    assert not (tmp_path / "run").exists()
    with pytest.raises(CheckpointError):
        RunDir.claim(_cfg(), None, root=tmp_path / "runs")
    assert list((tmp_path / "runs").rglob("*_s0")) == []


def test_a_run_folder_below_a_file_names_the_file(tmp_path, cli):
    (tmp_path / "runs" / "tiny_2uav").mkdir(parents=True)
    (tmp_path / "runs" / "tiny_2uav" / "central_q").write_text("x")
    out = cli("train.py", *ARGS)
    assert out.returncode == 2 and "Traceback" not in out.stderr, out.stderr
    assert f"{Path('runs/tiny_2uav/central_q')} is a file, not a folder" in out.stderr
    assert "cannot find a free run folder name" not in out.stderr
    out = cli("train.py", *ARGS, f"run_dir={tmp_path / 'runs/tiny_2uav/central_q/r'}")
    assert out.returncode == 2 and "central_q is a file, not a folder" in out.stderr


# ---------------------------------------------------------------------- evaluate.py's out=
def test_a_report_that_cannot_be_written_leaves_nothing(finished, tmp_path, cli, monkeypatch):
    import deepnoma.evaluation.figures as figures

    out = tmp_path / "report"
    real = figures.save_figure
    calls = []

    def full_disk(fig, path, *args, **kwargs):
        calls.append(path)
        if len(calls) == 2:  # the second figure: the tables and the first figure are written
            raise OSError(errno.ENOSPC, "No space left on device", str(path))
        return real(fig, path, *args, **kwargs)

    monkeypatch.setattr(figures, "save_figure", full_disk)
    run = cli("evaluate.py", str(finished), f"out={out}", "eval.draws=4", "animation=false")
    assert run.returncode == 2 and "Traceback" not in run.stderr, run.stderr
    assert f"cannot write {out}: the disk is full" in run.stderr
    assert not out.exists() and list(tmp_path.glob(".report.*")) == []
    # An existing report is left as it was; a later report replaces its files whole.
    out.mkdir()
    (out / "table.md").write_text("the old table")
    calls.clear()
    run = cli("evaluate.py", str(finished), f"out={out}", "eval.draws=4", "animation=false")
    assert run.returncode == 2 and (out / "table.md").read_text() == "the old table"
    monkeypatch.undo()
    run = cli("evaluate.py", str(finished), f"out={out}", "eval.draws=4", "animation=false")
    assert run.returncode == 0, run.stderr
    assert "| central_q |" in (out / "table.md").read_text()
    umask = os.umask(0o022)
    os.umask(umask)
    assert (out / "tb").is_dir() and out.stat().st_mode & 0o777 == 0o777 & ~umask


def test_a_report_folder_that_is_not_writable_is_refused_before_any_work(
    finished, tmp_path, cli, monkeypatch
):
    real = os.access
    monkeypatch.setattr(os, "access", lambda p, mode, **kw: Path(p) != tmp_path and real(p, mode))
    run = cli("evaluate.py", str(finished), f"out={tmp_path / 'report'}", "eval.draws=4")
    assert run.returncode == 2 and f"{tmp_path} is not writable" in run.stderr, run.stderr
    run = cli("evaluate.py", str(finished), "out=", "eval.draws=4")
    assert run.returncode == 2 and "out= is empty" in run.stderr
    assert not (tmp_path / "runs").exists()  # no report under the default folder either


def test_a_test_too_large_for_memory_is_refused_before_it_is_allocated(finished, tmp_path, cli):
    out = cli("evaluate.py", str(finished), "eval.draws=100000000", f"out={tmp_path / 'r'}")
    assert out.returncode == 2 and "Traceback" not in out.stderr, out.stderr
    assert "eval.draws=100,000,000: the test of eval.draws x eval.slots = 4,000,000,000" in (
        out.stderr
    )
    assert not (tmp_path / "r").exists()


# ---------------------------------------------------------------------- truncated files
def test_a_config_yaml_cut_anywhere_is_reported_as_damaged(finished):
    path = finished / "config.yaml"
    text = path.read_text()
    lines = text.splitlines(keepends=True)
    cuts = ["".join(lines[:i]) for i in range(len(lines))]  # at every line
    cuts += [text[:n] for n in (300, 700, len(text) - 1, len(text) - 3)]  # mid-line
    for cut in cuts:
        path.write_text(cut)
        with pytest.raises(RunDirError) as err:
            RunDir(finished).read_config()
        msg = str(err.value)
        assert msg.startswith(f"{path} is damaged"), (len(cut), msg)
        assert "off the" not in msg and "None" not in msg, (len(cut), msg)
    path.write_text(text)
    assert RunDir(finished).read_config() == _cfg()


def test_a_truncated_metrics_json_is_rebuilt_from_the_final_checkpoint(
    finished, _finished_once, cli
):
    good = json.loads((finished / "metrics.json").read_text())
    for damage in ('{"scenario": "tiny_2uav", "agent": "cen', '{"env_steps": "abc"}', "[]"):
        (finished / "metrics.json").write_text(damage)
        (finished / "tables.pt").unlink()
        out = cli("train.py", f"resume={finished}")
        assert out.returncode == 0, out.stderr
        assert "metrics.json is damaged; rebuilding the run's results" in out.stderr
        assert json.loads((finished / "metrics.json").read_text()) == good
        assert torch.equal(_q(finished), _q(_finished_once))


def test_reuse_repairs_a_finished_run_it_cannot_take_as_it_is(tmp_path, cli):
    out = cli("train.py", *ARGS)
    assert out.returncode == 0, out.stderr
    (run,) = (tmp_path / "runs" / "tiny_2uav" / "central_q").iterdir()
    good, table = _result(run), _q(run)
    # A final checkpoint of random bytes: reuse=true once reported the run (exit 0).
    (run / "checkpoints" / FINAL).write_bytes(os.urandom(4096))
    out = cli("train.py", *ARGS, "reuse=true")
    assert out.returncode == 0, out.stderr
    assert f"the finished run {Path('runs/tiny_2uav/central_q') / run.name} cannot be reused" in (
        out.stdout
    )
    assert "reusing the finished run" not in out.stdout
    assert _result(run) == good and torch.equal(_q(run), table)
    assert RunDir(run).read_final()[2].name == FINAL  # retrained from 320: the same bits
    # A truncated metrics.json: rebuilt, not "finish the run again" (which failed the same way).
    (run / "metrics.json").write_text((run / "metrics.json").read_text()[:50])
    out = cli("train.py", *ARGS, "reuse=true")
    assert out.returncode == 0 and "rebuilding the run's results" in out.stderr, out.stderr
    assert _result(run) == good
    out = cli("train.py", *ARGS, "reuse=true")
    assert out.returncode == 0 and "reusing the finished run" in out.stdout


def test_metrics_of_the_wrong_types_are_damaged_for_every_reader(finished, tmp_path, cli):
    from deepnoma.sweep import Job, write_summary

    metrics = json.loads((finished / "metrics.json").read_text())
    (finished / "metrics.json").write_text(json.dumps({**metrics, "env_steps": "abc"}))
    out = cli("evaluate.py", str(finished), "eval.draws=4", "animation=false")
    assert out.returncode == 2 and "Traceback" not in out.stderr, out.stderr
    assert "metrics.json is damaged (env_steps = 'abc' is not an integer)" in out.stderr
    sweep = tmp_path / "sweep"
    shutil.copytree(finished, sweep / "0")
    (row,) = write_summary(sweep, [Job(["seed=0"], _cfg())])
    assert row["status"] == "damaged" and "env_steps = 'abc'" in row["error"]
    assert "| 0 | seed=0 | damaged |" in (sweep / "summary.md").read_text()


# ---------------------------------------------------------------------- sweeps
@pytest.mark.parametrize(
    ("args", "said"),
    [
        (["seed=range(0)"], "seed=range(0): the sweep gives seed no value"),
        (["seed=0,1", "seed=2"], "seed= given twice ('0,1' and '2')"),
        (
            ["agent=dqn,vdn", "agents.central_q.alpha=0.5"],
            "agents.central_q.alpha=0.5 sets a key of the learner central_q, but agent=dqn and "
            "agent=vdn are trained",
        ),
    ],
)
def test_a_sweep_that_cannot_run_is_refused_before_anything_runs(tmp_path, monkeypatch, args, said):
    from deepnoma.errors import UserError
    from deepnoma.sweep import run_sweep

    monkeypatch.chdir(tmp_path)
    with pytest.raises(UserError) as err:
        run_sweep(["-m", *ARGS, *args])
    assert said in str(err.value), str(err.value)
    assert not (tmp_path / "runs").exists()


def test_a_sweep_folder_that_is_a_file_is_refused(tmp_path):
    from deepnoma.errors import CliError
    from deepnoma.sweep import run_sweep

    (tmp_path / "afile").write_text("x")
    for folder in (tmp_path / "afile", tmp_path / "afile" / "below"):
        with pytest.raises(CliError, match=f"{tmp_path / 'afile'} is a file, not a folder"):
            run_sweep(["-m", *ARGS, "seed=0,1", f"hydra.sweep.dir={folder}"])
    assert (tmp_path / "afile").read_text() == "x"


@pytest.mark.slow
def test_sigterm_stops_a_sweep_as_preempted_and_the_same_command_continues_it(tmp_path):
    # One job at a time, in the sweep's own process: job 0 is training when the signal comes.
    sweep = tmp_path / "sweep"
    args = [
        sys.executable,
        str(ROOT / "train.py"),
        "-m",
        *ARGS[:3],
        "train.total_frames=8000",
        *ARGS[4:],
        "seed=0,1",
        "runtime.jobs=1",
        f"hydra.sweep.dir={sweep}",
    ]
    proc = subprocess.Popen(args, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 120
    while not (sweep / "0" / "progress.json").exists() and proc.poll() is None:
        assert time.monotonic() < deadline, "job 0 did not start"
        time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=240)
    err = err.decode()
    assert proc.returncode == 128 + signal.SIGTERM, err[-3000:]
    rows = json.loads((sweep / "summary.json").read_text())
    assert [r["status"] for r in rows] == ["preempted", "preempted"], rows
    assert not (sweep / "1" / "config.yaml").exists()  # job 1 never started
    assert "SIGTERM received: the sweep stopped" in err and f"hydra.sweep.dir={sweep}" in err
    (ckpt,) = RunDir(sweep / "0").checkpoints()[:1]
    assert int(ckpt.stem.removeprefix("step_")) < 8000
    # The same command continues: job 0 from its checkpoint, job 1 from the start.
    again = subprocess.run(args, cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr[-3000:]
    rows = json.loads((sweep / "summary.json").read_text())
    assert [r["status"] for r in rows] == ["finished", "finished"]
    Trainer(_cfg("train.total_frames=8000"), tmp_path / "alone").run()
    assert torch.equal(_q(sweep / "0"), _q(tmp_path / "alone"))
