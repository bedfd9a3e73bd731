"""The ``logger=`` backends: TensorBoard, CSV (exact resume), wandb and MLflow (offline)."""

import contextlib
import csv
import importlib.util
import io
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from deepnoma.config import ConfigError, load_config
from deepnoma.training.logger import FINAL_METRICS, CsvRunLogger, RunLogger, make_logger
from deepnoma.training.trainer import RunInterrupted, Trainer

ROOT = Path(__file__).resolve().parents[1]

# 640 env steps a batch, 20 batches, a checkpoint every 3 (as tests/test_run_dir.py).
TINY = [
    "train.envs=16",
    "train.total_frames=12800",
    "train.eval_every=4",
    "train.checkpoint_every=3",
    "train.log_every=1",
    "train.progress=false",
]
# 40 env steps a batch, 50 batches: through train.py in about a second.
SMALL = [
    "config=small_2uav",
    "agent=central_q",
    "train.envs=8",
    "train.steps_per_batch=5",
    "train.total_frames=2000",
    "train.eval_every=0",
    "train.progress=false",
]


def _cfg(*extra: str):
    return load_config("paper_2uav", [*TINY, *extra])


def _csv_table(run: Path) -> tuple[list[str], list[list[str]]]:
    """The run's CSV table: its header and rows, every cell as written."""
    with (run / "csv" / "scalars.csv").open(newline="") as f:
        header, *rows = list(csv.reader(f))
    return header, rows


def _csv_scalars(run: Path) -> dict[str, list[tuple[int, float]]]:
    """Every scalar of a run's CSV table as (step, value), perf/* (wall-clock) left out."""
    header, rows = _csv_table(run)
    assert header[0] == "step" and all(len(r) == len(header) for r in rows)
    out: dict[str, list[tuple[int, float]]] = {}
    for k, tag in enumerate(header[1:], start=1):
        if not tag.startswith("perf/"):
            out[tag] = [(int(r[0]), float(r[k])) for r in rows if r[k] != ""]
    return out


@pytest.fixture
def train_py(monkeypatch, tmp_path):
    """Run ``train.py`` in this process: (exit status, stdout, stderr)."""
    from deepnoma.cli import main_guard
    from deepnoma.commands import train

    monkeypatch.chdir(tmp_path)

    def run(*args: str):
        monkeypatch.setattr(sys, "argv", ["train.py", *args])
        out, err = io.StringIO(), io.StringIO()
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            with pytest.raises(SystemExit) as exit_info:
                main_guard(train.main, train.__doc__)
        return subprocess.CompletedProcess(
            args, exit_info.value.code, out.getvalue(), err.getvalue()
        )

    return run


# ---------------------------------------------------------------------- the config key
def test_logger_shorthand_is_logger_backend():
    assert load_config("tiny_2uav").logger.backend == "tensorboard"
    assert load_config("tiny_2uav", ["logger=csv"]).logger.backend == "csv"
    assert load_config("tiny_2uav", ["logger=csv"]) == load_config(
        "tiny_2uav", ["logger.backend=csv"]
    )
    # The shorthand names the backend only; the section's other keys keep their defaults.
    cfg = load_config("tiny_2uav", ["logger.project=lab", "logger=mlflow"])
    assert (cfg.logger.backend, cfg.logger.project) == ("mlflow", "lab")


def test_a_misspelt_backend_is_refused_with_a_suggestion():
    with pytest.raises(ConfigError) as err:
        load_config("tiny_2uav", ["logger=tensorbord"])
    assert "logger.backend = 'tensorbord': did you mean 'tensorboard'?" in str(err.value)


@pytest.mark.parametrize(
    ("backend", "kind", "folder"), [("tensorboard", RunLogger, "tb"), ("csv", CsvRunLogger, "csv")]
)
def test_make_logger_builds_the_chosen_backend(tmp_path, backend, kind, folder):
    logger = make_logger(_cfg(f"logger={backend}"), tmp_path)
    logger.close()
    assert type(logger) is kind
    assert [p.name for p in tmp_path.iterdir()] == [folder]


# ---------------------------------------------------------------------- TensorBoard
def _raw_scalars(run: Path) -> dict[str, list[int]]:
    """Every scalar record of a run's event files, as raw readers see them (no purging)."""
    from tensorboard.backend.event_processing.event_file_loader import EventFileLoader

    steps: dict[str, list[int]] = {}
    for path in sorted((run / "tb").glob("events.out.tfevents.*")):
        for event in EventFileLoader(str(path)).Load():
            for value in event.summary.value:
                if value.metadata.plugin_data.plugin_name == "scalars":
                    steps.setdefault(value.tag, []).append(event.step)
    return steps


def test_the_event_files_of_a_resumed_run_hold_each_point_once(tmp_path):
    from helpers import tb_scalars

    Trainer(_cfg(), tmp_path / "full").run()
    with pytest.raises(RunInterrupted):
        # Batch 7 is logged after the checkpoint of batch 6: the crash loses it.
        Trainer(_cfg(), tmp_path / "cut").run(stop_after=7)
    assert max(_raw_scalars(tmp_path / "cut")["train/epsilon"]) == 7 * 640
    Trainer(_cfg(), tmp_path / "cut").run(resume=True)
    full, cut = _raw_scalars(tmp_path / "full"), _raw_scalars(tmp_path / "cut")
    assert cut == full  # not only as TensorBoard shows them: in the files
    assert full["train/epsilon"] == [640 * k for k in range(1, 21)]
    shown = tb_scalars(tmp_path / "cut")
    assert {k: [s for s, _ in v] for k, v in shown.items()} == {
        k: v for k, v in cut.items() if not k.startswith("perf/")
    }
    assert len(list((tmp_path / "cut" / "tb").glob("events.out.tfevents.*"))) == 2


def test_a_tensorboard_resume_drops_later_records_and_a_torn_last_one(tmp_path):
    from deepnoma.training.logger import drop_events_after

    logger = RunLogger(str(tmp_path))
    for step in (640, 1280, 1920):
        logger.log_scalars({"train/loss": step / 640}, step)
    logger.close()
    (path,) = (tmp_path / "tb").iterdir()
    path.write_bytes(path.read_bytes() + b"\x10\x00\x00\x00")  # a record cut short
    drop_events_after(tmp_path / "tb", 1280)
    assert _raw_scalars(tmp_path) == {"train/loss": [640, 1280]}
    drop_events_after(tmp_path / "tb", 1280)  # nothing more to drop: the file is unchanged
    assert _raw_scalars(tmp_path) == {"train/loss": [640, 1280]}


# ---------------------------------------------------------------------- CSV
def test_csv_after_a_crash_and_resume_equals_the_uninterrupted_run(tmp_path):
    Trainer(_cfg("logger=csv"), tmp_path / "full").run()
    with pytest.raises(RunInterrupted):
        # Batch 7 is logged after the checkpoint of batch 6: the crash loses it.
        Trainer(_cfg("logger=csv"), tmp_path / "cut").run(stop_after=7)
    cut = _csv_scalars(tmp_path / "cut")
    assert max(s for s, _ in cut["train/epsilon"]) == 7 * 640
    Trainer(_cfg("logger=csv"), tmp_path / "cut").run(resume=True)
    full, resumed = _csv_scalars(tmp_path / "full"), _csv_scalars(tmp_path / "cut")
    assert full == resumed
    # One tidy table: a row per logged step, the steps once each, the columns in one order.
    header, rows = _csv_table(tmp_path / "full")
    assert header == _csv_table(tmp_path / "cut")[0]
    assert header[:2] == ["step", "train/epsilon"] and header[-2:] == list(FINAL_METRICS)
    assert [int(r[0]) for r in rows] == [640 * k for k in range(1, 21)]
    assert [s for s, _ in full["train/epsilon"]] == [640 * k for k in range(1, 21)]
    assert [s for s, _ in full["eval/test_steady_sum_rate"]] == [
        640 * k for k in (4, 8, 12, 16, 20)
    ]
    assert [s for s, _ in full["final/test_steady_sum_rate"]] == [12800]
    config = (tmp_path / "full" / "csv" / "config.txt").read_text()
    assert config == (tmp_path / "cut" / "csv" / "config.txt").read_text()
    assert "agents.central_q.gamma: 0.9\n" in config and "logger.backend: csv\n" in config
    assert not (tmp_path / "full" / "tb").exists()


def test_a_csv_resume_drops_later_rows_and_a_torn_last_row(tmp_path):
    table = tmp_path / "csv" / "scalars.csv"
    table.parent.mkdir()
    # A row torn inside its step ("1" of "1920") would read as a step before the checkpoint.
    table.write_text("step,train/loss,eval/x\n640,0.5,\n1280,0.25,3.0\n1920,0.125,\n1")
    logger = CsvRunLogger(str(tmp_path), resume_from=1280)
    logger.log_scalars({"train/loss": 0.0625}, 1920)
    logger.close()
    assert table.read_text() == "step,train/loss,eval/x\n640,0.5,\n1280,0.25,3.0\n1920,0.0625,\n"


def test_a_csv_row_takes_every_value_of_its_step_and_new_columns(tmp_path):
    logger = CsvRunLogger(str(tmp_path))
    logger.log_scalars({"a": 1, "b": 1}, 10)
    logger.flush()  # the row is on disk; more values of step 10 rewrite it in place
    logger.log_scalars({"b": 5}, 10)
    logger.log_scalars({"a": 2}, 20)
    logger.flush()
    logger.log_scalars({"c": 7}, 20)  # a new column: the table is written again
    logger.log_scalars({"a": 3}, 30)
    logger.close()
    text = (tmp_path / "csv" / "scalars.csv").read_text()
    assert text == "step,a,b,c\n10,1.0,5.0,\n20,2.0,,7.0\n30,3.0,,\n"


def test_a_csv_run_restarted_from_step_0_drops_every_row(tmp_path):
    (tmp_path / "csv").mkdir()
    (tmp_path / "csv" / "scalars.csv").write_text("step,a\n640,1.0\n")
    CsvRunLogger(str(tmp_path)).close()
    assert list((tmp_path / "csv").iterdir()) == []


@pytest.mark.slow
def test_a_csv_run_killed_and_resumed_has_the_uninterrupted_table(tmp_path):
    """A real SIGKILL at an arbitrary point: the resumed table is the uninterrupted one."""
    args = [*SMALL[1:], "train.total_frames=20000", "train.checkpoint_every=20", "logger=csv"]
    cfg = load_config("small_2uav", args)
    Trainer(cfg, tmp_path / "full").run()
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    command = [sys.executable, str(ROOT / "train.py"), "config=small_2uav", *args]
    proc = subprocess.Popen([*command, f"run_dir={tmp_path / 'cut'}"], env=env, cwd=tmp_path)
    checkpoints = tmp_path / "cut" / "checkpoints"
    deadline = time.monotonic() + 300
    while not (checkpoints.is_dir() and len(list(checkpoints.glob("step_*.pt"))) >= 2):
        assert proc.poll() is None and time.monotonic() < deadline, "no second checkpoint"
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert not (tmp_path / "cut" / "metrics.json").exists()
    Trainer(cfg, tmp_path / "cut").run(resume=True)
    assert _csv_scalars(tmp_path / "full") == _csv_scalars(tmp_path / "cut")
    assert _csv_table(tmp_path / "full")[0] == _csv_table(tmp_path / "cut")[0]


def test_a_csv_figure_is_a_png_file_and_is_closed(tmp_path):
    import matplotlib.pyplot as plt

    figure = plt.figure()
    logger = CsvRunLogger(str(tmp_path))
    logger.log_figure("eval/cells", figure, 640)
    logger.close()
    png = tmp_path / "csv" / "figures" / "eval" / "cells_640.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not plt.fignum_exists(figure.number)


def test_train_py_logger_csv_writes_csv_and_no_tensorboard(tmp_path, train_py):
    out = train_py(*SMALL, "logger=csv", f"run_dir={tmp_path / 'run'}")
    assert out.returncode == 0, out.stderr
    epsilon = _csv_scalars(tmp_path / "run")["train/epsilon"]
    assert [step for step, _ in epsilon] == [400 * k for k in range(1, 6)]
    assert not (tmp_path / "run" / "tb").exists()
    assert "  backend: csv\n" in (tmp_path / "run" / "config.yaml").read_text()


# ---------------------------------------------------------------------- wandb, MLflow
@pytest.mark.parametrize("backend", ["wandb", "mlflow"])
def test_a_missing_logger_package_is_an_error_before_any_run_folder(tmp_path, train_py, backend):
    if importlib.util.find_spec(backend) is not None:
        pytest.skip(f"{backend} is installed")
    out = train_py(*SMALL, f"logger={backend}", f"run_dir={tmp_path / 'run'}")
    assert out.returncode == 2 and "Traceback" not in out.stderr, out.stderr
    assert (
        f"logger.backend={backend} needs the {backend} package, which is not installed: "
        f"pip install {backend}, or choose logger=tensorboard or logger=csv"
    ) in out.stderr
    assert not (tmp_path / "run").exists()
    with pytest.raises(ConfigError, match=f"pip install {backend}"):
        make_logger(_cfg(f"logger={backend}"), tmp_path / "resumed")
    assert not (tmp_path / "resumed").exists()


def test_wandb_offline_logs_into_the_run_folder_and_a_resume_continues_its_run(tmp_path):
    pytest.importorskip("wandb")
    cfg = load_config("small_2uav", [*SMALL[1:], "train.checkpoint_every=10", "logger=wandb"])
    with pytest.raises(RunInterrupted):
        Trainer(cfg, tmp_path / "run").run(stop_after=20)
    run_id = (tmp_path / "run" / "wandb" / "deepnoma-run-id").read_text()
    Trainer(cfg, tmp_path / "run").run(resume=True)
    assert (tmp_path / "run" / "wandb" / "deepnoma-run-id").read_text() == run_id
    offline = sorted(p.name for p in (tmp_path / "run" / "wandb").glob("offline-run-*"))
    assert len(offline) == 2 and all(name.endswith(f"-{run_id}") for name in offline)


def test_mlflow_logs_into_the_run_folder_and_a_resume_continues_its_run(tmp_path):
    mlflow = pytest.importorskip("mlflow")
    cfg = load_config("small_2uav", [*SMALL[1:], "train.checkpoint_every=10", "logger=mlflow"])
    with pytest.raises(RunInterrupted):
        Trainer(cfg, tmp_path / "run").run(stop_after=20)
    run_id = (tmp_path / "run" / "mlflow" / "deepnoma-run-id").read_text()
    Trainer(cfg, tmp_path / "run").run(resume=True)
    client = mlflow.MlflowClient(f"sqlite:///{tmp_path / 'run' / 'mlflow' / 'mlflow.db'}")
    (run,) = client.search_runs([client.get_experiment_by_name("deepnoma").experiment_id])
    assert run.info.run_id == run_id
    assert run.data.params["logger.backend"] == "mlflow"
    steps = sorted({m.step for m in client.get_metric_history(run_id, "train/epsilon")})
    assert steps == [400 * k for k in range(1, 6)]
