"""A run's scalars: TensorBoard (default), a CSV table, wandb or MLflow.

``make_logger`` builds the one that ``logger.backend`` names; each has the methods the trainer
calls (``log_config``, ``log_scalars``, ``log_figure``, ``flush``, ``close``).

TensorBoard and CSV resume exactly. The trainer logs every point of an env step before it
writes that step's checkpoint, and the logger is flushed first; a resume from the checkpoint of
env step ``s`` then drops the points the killed process wrote after its checkpoint, which the
resumed run writes again. Both delete them from their files before they append: TensorBoard
rewrites each event file of ``tb/`` without its records of a step above ``s`` (and without a
torn last record), CSV (one table per run, ``csv/scalars.csv``: a ``step`` column and one column
per scalar) deletes those rows (and a torn last row). A killed-and-resumed run's files then hold
the uninterrupted run's points, each once (wall-clock and throughput tags aside), for
TensorBoard and for any other reader of event files alike (TensorBoard's own ``purge_step``
would only hide them from TensorBoard). TensorBoard, wandb and MLflow are TorchRL's loggers;
the CSV table is deepnoma's own (TorchRL's ``CSVLogger`` writes one headerless file per scalar).

wandb and MLflow cannot delete a logged point: a resume continues the same wandb or MLflow run
(its id is kept in the run folder), and the points the killed process logged after its last
checkpoint are there twice (on CPU with the same values: the training is deterministic). wandb
logs offline by default (``<run>/wandb``, upload with ``wandb sync``); MLflow logs to a SQLite
store in the run folder unless ``logger.mlflow_tracking_uri`` names another.
"""

from __future__ import annotations

import csv
import io
import os
import struct
import time
import uuid
from pathlib import Path
from typing import Any, Protocol

from torch.utils.tensorboard import SummaryWriter
from torch.utils.tensorboard.summary import hparams
from torchrl.record.loggers import MLFlowLogger, TensorboardLogger, WandbLogger

from deepnoma.config import Config
from deepnoma.errors import ConfigError
from deepnoma.training.checkpoint import atomic_write_bytes, atomic_write_text
from deepnoma.training.run_dir import RunDir

__all__ = [
    "FINAL_METRICS",
    "CsvRunLogger",
    "MlflowRunLogger",
    "RunLogger",
    "TrainingLogger",
    "WandbRunLogger",
    "drop_events_after",
    "make_logger",
]

# The scalars the HParams view shows beside each run's hyper-parameters (logged at the end).
FINAL_METRICS = ("final/test_steady_sum_rate", "final/test_last_slot_sum_rate")

# The file in a wandb or MLflow folder that holds the run id, so a resume continues that run.
_RUN_ID_FILE = "deepnoma-run-id"


class TrainingLogger(Protocol):
    """What the trainer needs of a logger (every backend of ``make_logger`` has it)."""

    def log_config(self, config: dict[str, Any]) -> None:
        """Log a run's nested config, once, when the run starts."""

    def log_scalars(self, values: dict[str, float], step: int) -> None:
        """Log several scalars at one env step."""

    def log_figure(self, tag: str, figure: Any, step: int) -> None:
        """Log a matplotlib figure (and close it)."""

    def flush(self) -> None:
        """Write every pending point to disk (before a checkpoint)."""

    def close(self) -> None:
        """Flush and close."""


def make_logger(
    cfg: Config, run_path: str | os.PathLike[str], resume_from: int | None = None
) -> TrainingLogger:
    """The logger ``cfg.logger.backend`` names, writing into the run folder ``run_path``.

    Args:
        cfg: The run's config (``cfg.logger`` chooses the backend; the scenario, learner and
            seed name the run in wandb and MLflow).
        run_path: The run folder.
        resume_from: The env step of the checkpoint a run resumes from (None for a run that
            starts at step 0): TensorBoard and CSV delete what was logged after it.

    Raises:
        ConfigError: If the backend's package (wandb, mlflow) is not installed.
    """
    opts, path = cfg.logger, Path(run_path)
    missing = opts.missing_package()
    if missing:
        raise ConfigError(missing)
    if opts.backend == "tensorboard":
        return RunLogger(str(path), resume_from=resume_from)
    if opts.backend == "csv":
        return CsvRunLogger(str(path), resume_from=resume_from)
    name = f"{cfg.scenario.name}-{cfg.agent}-s{cfg.seed}-{path.name}"
    if opts.backend == "wandb":
        return WandbRunLogger(
            str(path),
            name=name,
            project=opts.project,
            offline=opts.wandb_offline,
            resume_from=resume_from,
        )
    return MlflowRunLogger(
        str(path),
        name=name,
        experiment=opts.project,
        tracking_uri=opts.mlflow_tracking_uri,
        resume_from=resume_from,
        tags={"scenario": cfg.scenario.name, "agent": cfg.agent, "seed": str(cfg.seed)},
    )


class RunLogger(TensorboardLogger):
    """TorchRL's ``TensorboardLogger`` writing ``<run_dir>/tb``, resumable at a checkpoint.

    Args:
        run_dir: The run folder.
        resume_from: The env step of the checkpoint a run resumes from (None for a new run):
            the points logged after it are deleted from the event files
            (``drop_events_after``) before the new file is opened.
    """

    def __init__(self, run_dir: str, resume_from: int | None = None) -> None:
        self._resume_from = resume_from
        super().__init__(exp_name=RunDir.TB, log_dir=run_dir)

    def _create_experiment(self) -> SummaryWriter:
        folder = os.path.join(self.log_dir, self.exp_name)
        if self._resume_from is not None:
            drop_events_after(folder, self._resume_from)
            _wait_for_a_later_file_name(folder)
        return SummaryWriter(log_dir=folder)

    def log_config(self, config: dict[str, Any]) -> None:
        """Log a nested config as the run's HParams entry and as a markdown table.

        The HParams entry is written into the run's own event file (TensorBoard's
        ``add_hparams`` would open a second run folder) and names ``FINAL_METRICS`` as its
        metrics, which the trainer logs when the run finishes.
        """
        flat = _flatten(config)
        values = {
            k: v if isinstance(v, (int, float, str, bool)) else str(v) for k, v in flat.items()
        }
        writer = self.experiment._get_file_writer()
        for summary in hparams(values, dict.fromkeys(FINAL_METRICS, 0.0)):
            writer.add_summary(summary)
        rows = "\n".join(f"|{k}|{v}|" for k, v in flat.items())
        self.experiment.add_text("config", f"|key|value|\n|-|-|\n{rows}")

    def log_scalars(self, values: dict[str, float], step: int) -> None:
        """Log several scalars at one step."""
        for name, value in values.items():
            self.log_scalar(name, float(value), step=step)

    def log_figure(self, tag: str, figure: Any, step: int) -> None:
        """Log a matplotlib figure as an image."""
        self.experiment.add_figure(tag, figure, global_step=step, close=True)

    def flush(self) -> None:
        """Write every pending event to disk (before a checkpoint)."""
        self.experiment.flush()

    def close(self) -> None:
        """Flush and close the event file."""
        self.experiment.flush()
        self.experiment.close()


class CsvRunLogger:
    """One tidy table per run, ``<run_dir>/csv/scalars.csv``, resumable at a checkpoint.

    The table has a ``step`` column (the env steps) and one column per scalar tag, in the
    order the tags first appear; a row per logged step holds every scalar logged at it (an
    empty cell where a tag was not logged at that step). ``pandas.read_csv`` or any
    spreadsheet reads it as it is. The config is ``csv/config.txt`` (``key: value`` lines),
    figures ``csv/figures/<tag>_<step>.png``.

    A step's row is written when a later step is logged, at ``flush`` (before each
    checkpoint) and at ``close``; a tag seen for the first time rewrites the table (atomically)
    with the new column. Resuming drops the rows after the checkpoint and a torn last row, as
    for TensorBoard: the resumed run's table is the uninterrupted run's (the wall-clock
    ``perf/*`` columns aside).

    Args:
        run_dir: The run folder.
        resume_from: The env step of the checkpoint a run resumes from: rows of a later step
            are deleted first. None for a run that starts at step 0: the table is.
    """

    TABLE = "scalars.csv"

    def __init__(self, run_dir: str, resume_from: int | None = None) -> None:
        self.folder = Path(run_dir, RunDir.CSV)
        self.path = self.folder / self.TABLE
        self.columns: list[str] = []
        self._step: int | None = None  # the last step logged, and its values
        self._row: dict[str, float] = {}
        self._written = True  # whether the table holds the last step's row as it is
        self._row_at: int | None = None  # where that row starts in the file, once written
        self._file: Any = None
        _drop_rows_after(self.path, -1 if resume_from is None else resume_from)
        if self.path.is_file():
            with self.path.open(encoding="utf-8", newline="") as f:
                self.columns = next(csv.reader(f))[1:]
        self.folder.mkdir(parents=True, exist_ok=True)

    def log_config(self, config: dict[str, Any]) -> None:
        """Write a nested config as ``key: value`` lines, one per dotted key."""
        text = "".join(f"{k}: {v}\n" for k, v in _flatten(config).items())
        atomic_write_text(text, self.folder / "config.txt")

    def log_scalars(self, values: dict[str, float], step: int) -> None:
        """Log several scalars at one step (the same step again adds to its row)."""
        if step != self._step:
            self._write_row()
            self._step, self._row, self._row_at = step, {}, None
        self._row.update({k: float(v) for k, v in values.items()})
        self.columns += [k for k in values if k not in self.columns]
        self._written = False

    def log_figure(self, tag: str, figure: Any, step: int) -> None:
        """Save a matplotlib figure as ``figures/<tag>_<step>.png`` and close it."""
        import matplotlib.pyplot as plt

        path = self.folder / "figures" / f"{tag}_{step}.png"
        path.parent.mkdir(parents=True, exist_ok=True)
        figure.savefig(path)
        plt.close(figure)

    def flush(self) -> None:
        """Write the last step's row, and every byte to disk (before a checkpoint)."""
        self._write_row()
        if self._file is not None:
            self._file.flush()
            os.fsync(self._file.fileno())

    def close(self) -> None:
        """Write the last step's row and close the table."""
        self._write_row()
        if self._file is not None:
            self._file.close()
            self._file = None

    def _write_row(self) -> None:
        """The last step's row into the table: appended, or in place of its older version."""
        if self._written or self._step is None:
            return
        header = _csv_line(["step", *self.columns])
        if not self.path.is_file() or _first_line(self.path) != header:
            self._rewrite(header)  # a new column: every row again
        else:
            if self._file is None:
                self._file = self.path.open("r+b")  # byte offsets, for the in-place rewrite
            if self._row_at is None:
                self._file.seek(0, os.SEEK_END)
            else:
                self._file.seek(self._row_at)  # the row is there: values were added since
                self._file.truncate()
            self._row_at = self._file.tell()
            self._file.write(self._row_line().encode("utf-8"))
        self._written = True

    def _row_line(self) -> str:
        assert self._step is not None
        return _csv_line(
            [str(self._step), *(repr(self._row[k]) if k in self._row else "" for k in self.columns)]
        )

    def _rewrite(self, header: str) -> None:
        """The whole table again, atomically, with the current columns."""
        if self._file is not None:
            self._file.close()
            self._file = None
        lines = [header]
        if self.path.is_file():
            with self.path.open(encoding="utf-8", newline="") as f:
                reader = csv.reader(f)
                names = next(reader)[1:]
                for cells in reader:
                    if self._row_at is not None and int(cells[0]) == self._step:
                        continue  # the last step's older version
                    row = dict(zip(names, cells[1:], strict=True))
                    lines.append(_csv_line([cells[0], *(row.get(k, "") for k in self.columns)]))
        body = "".join(lines)
        atomic_write_text(body + self._row_line(), self.path)
        self._row_at = len(body.encode("utf-8"))


def _csv_line(cells: list[str]) -> str:
    out = io.StringIO()
    csv.writer(out, lineterminator="\n").writerow(cells)
    return out.getvalue()


def _first_line(path: Path) -> str:
    with path.open(encoding="utf-8", newline="") as f:
        return f.readline()


def _drop_rows_after(path: str | os.PathLike[str], step: int) -> None:
    """Delete the rows of a step above ``step`` from the table ``path`` (and a torn last row).

    A row is kept only when it is complete (ends with a newline): a process killed while writing
    leaves at most a torn last row, written after its last checkpoint, whose step may read as a
    smaller number. A table left without rows is removed. It is rewritten atomically.
    """
    path = Path(path)
    if not path.is_file():
        return
    lines = path.read_text(encoding="utf-8").splitlines(keepends=True)
    header = lines[:1] if lines and lines[0].endswith("\n") else []
    kept = [line for line in lines[1:] if line.endswith("\n") and _row_step(line) <= step]
    if not kept:
        path.unlink()
    elif header + kept != lines:
        atomic_write_text("".join(header + kept), path)


def _row_step(line: str) -> float:
    """The step of a table row (infinite for a line that is not one: it is dropped)."""
    try:
        return int(line.split(",", 1)[0])
    except ValueError:
        return float("inf")


class WandbRunLogger(WandbLogger):
    """TorchRL's ``WandbLogger`` writing ``<run_dir>/wandb``; a resume continues the same run.

    Args:
        run_dir: The run folder.
        name: The run's name in wandb.
        project: The wandb project.
        offline: Log to ``<run_dir>/wandb`` only (``wandb sync`` uploads it later).
        resume_from: The env step of the checkpoint a run resumes from (None for a new run):
            a resume logs into the wandb run whose id the run folder holds.
    """

    def __init__(
        self,
        run_dir: str,
        name: str,
        project: str,
        offline: bool = True,
        resume_from: int | None = None,
    ) -> None:
        run_id = _run_id(Path(run_dir, RunDir.WANDB), resume_from)
        # wandb.init's own mode, not TorchRL's offline flag: that one sets WANDB_MODE for the
        # whole process, so it would also hold for a later online run in the same process.
        super().__init__(
            exp_name=name,
            save_dir=run_dir,
            id=run_id,
            project=project,
            mode="offline" if offline else "online",
        )

    def log_config(self, config: dict[str, Any]) -> None:
        """Log a nested config as the wandb run's config."""
        self.log_hparams(config)

    def log_scalars(self, values: dict[str, float], step: int) -> None:
        """Log several scalars at one step (one wandb history row)."""
        self.log_metrics({k: float(v) for k, v in values.items()}, step=step)

    def log_figure(self, tag: str, figure: Any, step: int) -> None:
        """Log a matplotlib figure as an image and close it."""
        import matplotlib.pyplot as plt
        import wandb

        self.log_metrics({tag: wandb.Image(figure)}, step=step)
        plt.close(figure)

    def flush(self) -> None:
        """Nothing to do: wandb writes its own files as it goes."""

    def close(self) -> None:
        """Finish the wandb run."""
        self.experiment.finish()


class MlflowRunLogger(MLFlowLogger):
    """TorchRL's ``MLFlowLogger``; a resume continues the same MLflow run.

    Args:
        run_dir: The run folder.
        name: The run's name in MLflow.
        experiment: The MLflow experiment.
        tracking_uri: The tracking store; None: ``sqlite:///<run_dir>/mlflow/mlflow.db``, with
            the artifacts in ``<run_dir>/mlflow/artifacts``.
        resume_from: The env step of the checkpoint a run resumes from (None for a new run):
            a resume logs into the MLflow run whose id the run folder holds.
        tags: Tags of the MLflow run.
    """

    def __init__(
        self,
        run_dir: str,
        name: str,
        experiment: str,
        tracking_uri: str | None = None,
        resume_from: int | None = None,
        tags: dict[str, str] | None = None,
    ) -> None:
        folder = Path(run_dir, RunDir.MLFLOW).resolve()
        folder.mkdir(parents=True, exist_ok=True)
        self._run_name, self._run_tags = name, tags
        self._run_id_path = folder / _RUN_ID_FILE
        self._resume_id = _stored_run_id(self._run_id_path) if resume_from is not None else None
        artifacts = None
        if tracking_uri is None:
            # MLflow 3.10 and later no longer accept a plain folder as the tracking store.
            tracking_uri = f"sqlite:///{folder / 'mlflow.db'}"
            artifacts = (folder / "artifacts").as_uri()
        super().__init__(
            exp_name=experiment, tracking_uri=tracking_uri, artifact_location=artifacts
        )

    def _create_experiment(self) -> Any:
        import mlflow

        experiment = mlflow.get_experiment_by_name(self._mlflow_kwargs["name"])
        if experiment is None:
            self.id = mlflow.create_experiment(**self._mlflow_kwargs)
        else:
            self.id = experiment.experiment_id
        if self._resume_id is not None:
            return mlflow.start_run(run_id=self._resume_id)
        run = mlflow.start_run(experiment_id=self.id, run_name=self._run_name, tags=self._run_tags)
        atomic_write_text(run.info.run_id, self._run_id_path)
        return run

    def log_config(self, config: dict[str, Any]) -> None:
        """Log a nested config as the MLflow run's parameters, one per dotted key."""
        self.log_hparams({k: str(v) for k, v in _flatten(config).items()})

    def log_scalars(self, values: dict[str, float], step: int) -> None:
        """Log several scalars at one step."""
        self.log_metrics({k: float(v) for k, v in values.items()}, step=step)

    def log_figure(self, tag: str, figure: Any, step: int) -> None:
        """Log a matplotlib figure as the artifact ``<tag>_<step>.png`` and close it."""
        import matplotlib.pyplot as plt
        import mlflow

        mlflow.log_figure(figure, f"{tag}_{step}.png")
        plt.close(figure)

    def flush(self) -> None:
        """Nothing to do: MLflow writes each point as it is logged."""

    def close(self) -> None:
        """End the MLflow run."""
        import mlflow

        mlflow.end_run()


def _run_id(folder: Path, resume_from: int | None) -> str:
    """The wandb run id a run folder holds (on a resume), or a new one, stored there."""
    path = folder / _RUN_ID_FILE
    stored = _stored_run_id(path) if resume_from is not None else None
    if stored is not None:
        return stored
    folder.mkdir(parents=True, exist_ok=True)
    run_id = uuid.uuid4().hex[:16]
    atomic_write_text(run_id, path)
    return run_id


def _stored_run_id(path: Path) -> str | None:
    try:
        text = path.read_text(encoding="utf-8").strip()
    except OSError:
        return None
    return text or None


_RECORD_HEAD = struct.Struct("<QI")  # a TFRecord's length and the CRC of that length
_RECORD_CRC = 4  # the CRC of the data that follows it


def _event_records(data: bytes) -> list[tuple[int, bytes]]:
    """The complete records of an event file: ``(step, raw bytes)`` each, in file order.

    A TFRecord is its length (uint64), a CRC of it, the serialized ``Event`` and a CRC of
    that; a record cut short (a killed writer's last) ends the list, as it ends a reader's.
    """
    from tensorboard.compat.proto.event_pb2 import Event

    records, at = [], 0
    while at + _RECORD_HEAD.size <= len(data):
        length, _ = _RECORD_HEAD.unpack_from(data, at)
        end = at + _RECORD_HEAD.size + length + _RECORD_CRC
        if end > len(data):
            break
        event = Event()
        try:
            event.ParseFromString(data[at + _RECORD_HEAD.size : end - _RECORD_CRC])
        except Exception:  # protobuf's DecodeError: a damaged record ends the file too
            break
        records.append((event.step, data[at:end]))
        at = end
    return records


def drop_events_after(folder: str | os.PathLike[str], step: int) -> None:
    """Delete the records of a step above ``step`` from every event file under ``folder``.

    What a resume from the checkpoint of env step ``step`` does before it logs: the killed
    process's points after its checkpoint are logged again by the resumed run, so they go
    from the files themselves (TensorBoard's ``purge_step`` hid them from TensorBoard only;
    other readers counted them twice). Records without a step (the file version, the config
    at step 0) stay; a torn last record goes. Each changed file is rewritten atomically.
    """
    for path in sorted(Path(folder).glob("events.out.tfevents.*")):
        data = path.read_bytes()
        kept = b"".join(raw for s, raw in _event_records(data) if s <= step)
        if kept != data:
            atomic_write_bytes(kept, path)


def _wait_for_a_later_file_name(folder: str) -> None:
    """Wait until a new event file's name sorts after every existing one's.

    TensorBoard reads a folder's event files in name order, and a name holds the creation
    time in whole seconds before the pid: a resumed run's file made in the same second as the
    killed run's could sort first, and a reader would then meet its steps before the earlier
    ones.
    """
    stamps = []
    for name in os.listdir(folder) if os.path.isdir(folder) else ():
        parts = name.split(".")
        if name.startswith("events.out.tfevents.") and len(parts) > 3 and parts[3].isdigit():
            stamps.append(int(parts[3]))
    if stamps:
        while int(time.time()) <= max(stamps):
            time.sleep(0.05)


def _flatten(tree: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(_flatten(value, f"{name}."))
        else:
            out[name] = value
    return out
