"""The run folder: the one place that knows its layout and how to claim, find, match and finish it.

Layout of ``runs/<scenario>/<agent>/<time>_s<seed>/``::

    .lock              held (``flock``) by the one process that owns the run while it trains
    config.yaml        the resolved config, complete (a truncated one is refused as damaged)
    provenance.json    one entry per session: command line, overrides, git commit, versions
    checkpoints/       step_<env steps>.pt, the ``train.keep_checkpoints`` newest, atomic
    tb/                TensorBoard events (logger=tensorboard, the default)
    csv/               scalars.csv: a step column and one per scalar (logger=csv)
    wandb/, mlflow/    wandb's offline run, MLflow's SQLite store (logger=wandb, logger=mlflow)
    tables.pt          the learned tables                       } written at the end,
    curves.npz         episode returns and test evaluations     } metrics.json last: a run
    metrics.json       final metrics, naming the checkpoint     } is finished when it exists
    outcome.json       (sweep jobs only) a failure, or the earlier run a job reused
    damaged/           files a resume found damaged and moved aside (a checkpoint whose
                       content is not what its name says, an unreadable provenance.json)

Two configs describe *the same training* when they agree on every key that changes what is
learned (``learning_differences``); budgets, logging, checkpoint cadence and runtime keys may
differ (they are what ``resume=`` may change). They give *the same result* when in addition
the budget and the test agree (``result_differences``): ``reproduce.py`` reuses such runs.
"""

from __future__ import annotations

import errno
import fcntl
import hashlib
import json
import math
import os
import platform
import shutil
import subprocess
import sys
from collections.abc import Iterable, Iterator
from datetime import datetime
from pathlib import Path
from typing import Any

import yaml
from omegaconf import OmegaConf

from deepnoma.config import Config
from deepnoma.config.loader import (
    check_yaml_size,
    missing_config_keys,
    read_yaml_file,
    validate_config,
)
from deepnoma.errors import CheckpointError, ConfigError, RunDirError, UserError
from deepnoma.training.checkpoint import (
    atomic_save,
    atomic_write_text,
    load_checkpoint,
    remove_stale_temporaries,
)

__all__ = [
    "CHECKPOINT_FORMAT",
    "RunDir",
    "config_hash",
    "learning_differences",
    "result_differences",
    "run_config_yaml",
]

CHECKPOINT_FORMAT = 2
_MAGIC = "deepnoma-checkpoint"

# Keys that do not change what a run learns: budgets, logging, checkpoints and the runtime.
_NOT_LEARNING = (
    "train.total_frames",
    "train.log_every",
    "train.eval_every",
    "train.checkpoint_every",
    "train.keep_checkpoints",
    "train.max_table_mib",
    "train.progress",
    "train.seeds",
    "runtime.",
    "eval.",
    "debug.",
    "logger.",
)
# Keys added to the schema after run folders existed; their defaults are what older runs did,
# so a config.yaml without them is complete.
_ADDED_LATER = (
    "logger.",
    "train.env_seeding",
    "train.seeds",
    "train.fuse_networks",
    *(f"agents.{name}.encoder" for name in ("dqn", "idqn", "vdn", "qmix")),
    "scenario.channel.model",
    "scenario.channel.fading",
    "scenario.channel.rician_k",
    "scenario.channel.association",
    "scenario.users.model",
    "scenario.users.cluster_profiles",
    "scenario.observation.",
    "eval.figure_width",
)
# Of those, the keys that change a finished run's numbers (the budget and the test).
_RESULT = ("train.total_frames", "train.eval_every", "eval.")
# Keys of the test that change only how the report looks, not its numbers.
_PRESENTATION = ("eval.figure_width",)


def _flatten(tree: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(tree, dict):
        out: dict[str, Any] = {}
        for key, value in tree.items():
            out.update(_flatten(value, f"{prefix}{key}."))
        return out
    return {prefix[:-1]: tree}


def _identity(cfg: Config | dict[str, Any]) -> dict[str, Any]:
    """Flat dotted keys of a config, the other learners' sections left out."""
    data = cfg.model_dump() if isinstance(cfg, Config) else cfg
    agent = data.get("agent")
    flat = _flatten(data)
    return {
        k: v
        for k, v in flat.items()
        if not k.startswith("agents.") or k.startswith(f"agents.{agent}.")
    }


def _differences(a: Config | dict, b: Config | dict, ignore: tuple[str, ...]) -> list[str]:
    x, y = _identity(a), _identity(b)
    keys = sorted(set(x) | set(y))
    return [
        k
        for k in keys
        if not k.startswith(ignore) and x.get(k, "<missing>") != y.get(k, "<missing>")
    ]


def learning_differences(a: Config | dict, b: Config | dict) -> list[str]:
    """The dotted keys on which ``a`` and ``b`` would learn differently (empty: same training)."""
    return _differences(a, b, _NOT_LEARNING)


def result_differences(a: Config | dict, b: Config | dict) -> list[str]:
    """The dotted keys on which ``a`` and ``b`` give different finished results."""
    ignore = (*(k for k in _NOT_LEARNING if k not in _RESULT), *_PRESENTATION)
    return _differences(a, b, ignore)


def config_hash(cfg: Config | dict[str, Any]) -> str:
    """SHA-256 of the keys that define what a run learns (stable across processes)."""
    ident = {k: v for k, v in _identity(cfg).items() if not k.startswith(_NOT_LEARNING)}
    return hashlib.sha256(json.dumps(ident, sort_keys=True).encode()).hexdigest()


def package_versions() -> dict[str, str]:
    """Versions of Python and the libraries a run's numbers depend on."""
    from importlib import metadata

    versions = {"python": platform.python_version()}
    for name in ("deepnoma", "torch", "torchrl", "tensordict", "numpy"):
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = "not installed"
    return versions


def _git_commit() -> str | None:
    here = Path(__file__).resolve().parents[2]
    if not (here / ".git").exists():
        return None
    try:
        out = subprocess.run(
            ["git", "-C", str(here), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=5,
            check=True,
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", str(here), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=5,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return f"{out}{'-dirty' if dirty else ''}"


def run_config_yaml(cfg: Config) -> str:
    """A config as YAML with the chosen learner's section only (what ``config.yaml`` holds)."""
    data = cfg.model_dump()
    data["agents"] = {cfg.agent: data["agents"][cfg.agent]}
    return yaml.safe_dump(data, sort_keys=False)


class RunDir:
    """One run folder (see the module docstring for its layout).

    Build one with ``RunDir.claim`` (a new run) or ``RunDir.open`` (an existing one); both hold
    the folder's lock until ``release``, so no two processes write one run.

    Args:
        path: The folder.
    """

    CONFIG = "config.yaml"
    METRICS = "metrics.json"
    PROVENANCE = "provenance.json"
    CHECKPOINTS = "checkpoints"
    TB = "tb"
    CSV = "csv"
    WANDB = "wandb"
    MLFLOW = "mlflow"
    TABLES = "tables.pt"
    CURVES = "curves.npz"
    LOCK = ".lock"
    OUTCOME = "outcome.json"
    DAMAGED = "damaged"
    PROGRESS = "progress.json"

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._lock_fd: int | None = None
        self._made: str | None = None  # what a claim created: "folder", "lock" or nothing

    def __repr__(self) -> str:
        return f"RunDir({str(self.path)!r})"

    def __fspath__(self) -> str:
        return str(self.path)

    # ------------------------------------------------------------------ naming
    @staticmethod
    def default_path(cfg: Config, root: str | Path = "runs") -> Path:
        """``<root>/<scenario>/<agent>/<time>_s<seed>`` for a new run (not created)."""
        stamp = datetime.now().strftime("%Y%m%d-%H%M%S-%f")
        return Path(root) / cfg.scenario.name / cfg.agent / f"{stamp}_s{cfg.seed}"

    # ------------------------------------------------------------------ claiming
    @classmethod
    def claim(
        cls, cfg: Config, path: str | Path | None = None, root: str | Path = "runs"
    ) -> RunDir:
        """Create a run folder exclusively, lock it and write its config.

        ``path`` (``run_dir=``) may name a folder that does not exist yet or an empty one; a
        folder that already holds a run, or anything else, is refused. Without ``path`` a fresh
        ``default_path`` is created (a name taken by a concurrent run gets a suffix).

        Raises:
            RunDirError: If the folder holds a run or other files, is locked by another
                process, or cannot be created.
        """
        if path is None:
            base = cls.default_path(cfg, root)
            _check_parents(base)
            for k in range(1000):
                candidate = (
                    base
                    if k == 0
                    else base.with_name(f"{base.name[: -len(f'_s{cfg.seed}')]}-{k}_s{cfg.seed}")
                )
                run = cls(candidate)
                if run._create_exclusive(allow_existing_empty=False):
                    break
            else:
                raise RunDirError(f"cannot find a free run folder name under {base.parent}")
        else:
            run = cls(path)
            _check_parents(run.path)
            run._create_exclusive(allow_existing_empty=True)
        try:
            run.write_config(cfg)
        except BaseException:
            run._abandon()
            raise
        return run

    def _create_exclusive(self, allow_existing_empty: bool) -> bool:
        """Mkdir the folder (or adopt an empty one) and lock it; False if the name is taken.

        A claim that fails after the folder was made (the lock cannot be written: disk full)
        removes what it made, so no folder without a config is left behind.
        """
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise RunDirError(f"cannot create the run folder {self.path}: {exc}") from exc
        try:
            self.path.mkdir()
        except FileExistsError:
            if not allow_existing_empty:
                return False
            if not self.path.is_dir():
                raise RunDirError(
                    f"run_dir={self.path} is a file, not a folder: choose another run_dir="
                ) from None
            if (self.path / self.CONFIG).exists():
                raise RunDirError(
                    f"run_dir={self.path} already holds a run: continue it with "
                    f"resume={self.path}, or choose another run_dir= (nothing was changed)"
                ) from None
            others = [
                p.name for p in self.path.iterdir() if p.name not in (self.LOCK, self.OUTCOME)
            ]
            if others:
                raise RunDirError(
                    f"run_dir={self.path} is not empty ({', '.join(sorted(others)[:5])}): "
                    "a run needs a new or empty folder; choose another run_dir="
                ) from None
            had_lock = (self.path / self.LOCK).exists()
            try:
                self.acquire()
            except RunDirError:
                if not had_lock:
                    (self.path / self.LOCK).unlink(missing_ok=True)
                raise
            self._made = "lock" if not had_lock else None
            if (self.path / self.CONFIG).exists():  # claimed by another process meanwhile
                self.release()
                raise RunDirError(
                    f"run_dir={self.path} was just claimed by another process"
                ) from None
            return True
        except OSError as exc:
            raise RunDirError(f"cannot create the run folder {self.path}: {exc}") from exc
        try:
            self.acquire()
        except RunDirError:
            shutil.rmtree(self.path, ignore_errors=True)  # the folder this claim just made
            raise
        self._made = "folder"
        return True

    def _abandon(self) -> None:
        """Undo a claim whose config could not be written: remove what the claim made."""
        made, self._made = self._made, None
        self.release()
        if made == "folder":
            shutil.rmtree(self.path, ignore_errors=True)
        elif made == "lock":
            (self.path / self.LOCK).unlink(missing_ok=True)

    @classmethod
    def open(cls, path: str | Path) -> RunDir:
        """An existing run folder, locked for this process (to resume it).

        Raises:
            RunDirError: If ``path`` is not a run folder or another process holds it.
        """
        run = cls(path)
        if not (run.path / cls.CONFIG).is_file():
            raise RunDirError(
                f"{run.path} is not a deepnoma run folder (no {cls.CONFIG}); give a folder "
                "written by train.py, e.g. resume=runs/paper_2uav/central_q/<time>_s0"
            )
        run.acquire()
        return run

    def acquire(self) -> None:
        """Take the folder's lock (non-blocking); released by ``release`` or process exit.

        Raises:
            RunDirError: If another live process holds it.
        """
        if self._lock_fd is not None:
            return
        try:
            fd = os.open(self.path / self.LOCK, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as exc:
            raise RunDirError(
                f"cannot lock the run folder {self.path}: {_explain(exc)} ({exc})"
            ) from exc
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            try:
                holder = os.read(fd, 64).decode(errors="replace").strip() or "?"
            finally:
                os.close(fd)
            raise RunDirError(
                f"{self.path} is in use by another process (pid {holder}); wait for it to "
                "finish or stop it, then resume the run"
            ) from None
        try:
            os.ftruncate(fd, 0)
            os.write(fd, str(os.getpid()).encode())
        except OSError as exc:
            fcntl.flock(fd, fcntl.LOCK_UN)
            os.close(fd)
            raise RunDirError(
                f"cannot lock the run folder {self.path}: writing {self.LOCK} failed "
                f"({_explain(exc)}); free space or make the folder writable"
            ) from exc
        self._lock_fd = fd

    def release(self) -> None:
        """Release the folder's lock (idempotent)."""
        if self._lock_fd is not None:
            fcntl.flock(self._lock_fd, fcntl.LOCK_UN)
            os.close(self._lock_fd)
            self._lock_fd = None

    def __enter__(self) -> RunDir:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()

    # ------------------------------------------------------------------ config
    @property
    def config_path(self) -> Path:
        """``<run>/config.yaml``."""
        return self.path / self.CONFIG

    def write_config(self, cfg: Config) -> None:
        """Write ``config.yaml`` atomically: the resolved config, the chosen learner's only."""
        atomic_write_text(run_config_yaml(cfg), self.config_path)

    def read_config(self) -> Config:
        """The run's config, which must be complete.

        Completeness is checked before the values: a file cut short (it does not end with a
        line break, or lacks keys of the schema) is reported as damaged, never with the
        message its remaining values would give (users off the grid, ``agents = None``).

        Raises:
            RunDirError: If ``config.yaml`` is missing, not YAML, or incomplete (damaged).
            ConfigError: If it is complete but invalid.
        """
        path = self.config_path
        if not path.is_file():
            raise RunDirError(f"{self.path} is not a deepnoma run folder (no {self.CONFIG})")
        fix = "a run's config must be complete, it cannot be resumed or evaluated"
        try:
            text = path.read_bytes()
        except OSError as exc:
            raise RunDirError(f"{path} is damaged: cannot read it ({exc})") from None
        if text and not text.endswith(b"\n"):
            raise RunDirError(
                f"{path} is damaged or incomplete: it ends in the middle of a line (the file "
                f"was cut short); {fix}"
            )
        try:
            data = OmegaConf.to_container(read_yaml_file(path, what="run config"))
        except ConfigError as exc:
            raise RunDirError(f"{path} is damaged: {exc}") from None
        missing = [
            k
            for k in missing_config_keys(data)
            if not (k.startswith(_ADDED_LATER) or f"{k}.".startswith(_ADDED_LATER))
        ]
        if missing:
            shown = ", ".join(missing[:6]) + (", ..." if len(missing) > 6 else "")
            raise RunDirError(
                f"{path} is damaged or incomplete: {len(missing)} keys missing ({shown}); {fix}"
            )
        train = data.get("train") if isinstance(data, dict) else None
        if isinstance(train, dict) and "env_seeding" not in train:
            # Before the key existed every run drew shared streams; the default is now "auto"
            # (per copy for a sequential learner), which such a run did not use.
            train["env_seeding"] = "shared"
        return validate_config(data, source=str(path))

    def record_provenance(self, argv: list[str], launcher: str = "local") -> None:
        """Append this session's command line, git commit, versions and launcher."""
        path = self.path / self.PROVENANCE
        sessions: list[Any] = []
        if path.exists():
            try:
                sessions = json.loads(path.read_text())
                if not isinstance(sessions, list):
                    raise ValueError("not a list of sessions")
            except (ValueError, OSError) as exc:
                # The earlier sessions' records are kept aside, never overwritten.
                self.set_aside(path, f"is damaged ({type(exc).__name__}: {exc})")
                sessions = []
        sessions.append(
            {
                "started": datetime.now().isoformat(timespec="seconds"),
                "argv": [sys.argv[0], *argv],
                "cwd": os.getcwd(),
                "host": platform.node(),
                "pid": os.getpid(),
                "launcher": launcher,
                "git_commit": _git_commit(),
                "versions": package_versions(),
            }
        )
        atomic_write_text(json.dumps(sessions, indent=1), path)

    def set_aside(self, path: Path, why: str) -> Path:
        """Move a damaged file of the run into ``damaged/`` (kept, never deleted); say so.

        The caller holds the lock. The file keeps its name with the time appended.

        Returns:
            Where the file is now.

        Raises:
            RunDirError: If it cannot be moved (the run is left as it was).
        """
        stamp = datetime.now().strftime("%Y%m%d-%H%M%S-%f")
        target = self.path / self.DAMAGED / f"{path.name}.{stamp}"
        try:
            target.parent.mkdir(exist_ok=True)
            os.replace(path, target)
        except OSError as exc:
            raise RunDirError(
                f"{path} {why}, and it cannot be moved aside to {target.parent} "
                f"({_explain(exc)}): move it away yourself, then run again"
            ) from exc
        print(f"warning: {path} {why}: moved it to {target}", file=sys.stderr)
        return target

    def check_layout(self, logger_backend: str = "tensorboard") -> None:
        """Refuse to resume into a folder whose files a run writes cannot be written.

        Called before a resume changes anything: each path the run writes must be absent or
        of its kind (``checkpoints/`` and the logger's folder folders; ``metrics.json`` and
        the other results files files), and the folders writable.

        Args:
            logger_backend: ``logger.backend`` (which logger folder the run writes).

        Raises:
            RunDirError: Naming every path in the way and the fix; nothing was changed.
        """
        logger_folder = {
            "tensorboard": self.TB,
            "csv": self.CSV,
            "wandb": self.WANDB,
            "mlflow": self.MLFLOW,
        }.get(logger_backend)
        folders = [self.CHECKPOINTS, *([logger_folder] if logger_folder else [])]
        files = [self.CONFIG, self.PROVENANCE, self.TABLES, self.CURVES, self.METRICS]
        files.append(self.PROGRESS)
        problems = []
        for name in folders:
            path = self.path / name
            if path.exists() and not path.is_dir():
                problems.append(f"{path} is a file, not a folder")
            elif path.is_dir() and not os.access(path, os.W_OK | os.X_OK):
                problems.append(f"{path} is not writable")
        for name in files:
            path = self.path / name
            if path.is_dir():
                problems.append(f"{path} is a folder, not a file")
        if not os.access(self.path, os.W_OK | os.X_OK):
            problems.append(f"{self.path} is not writable")
        if problems:
            raise RunDirError(
                f"cannot continue the run {self.path}: " + "; ".join(problems) + ". Move what "
                "is in the way aside (or make the folder writable) and run again; nothing was "
                "changed"
            )

    # ------------------------------------------------------------------ checkpoints
    @property
    def checkpoint_dir(self) -> Path:
        """``<run>/checkpoints``."""
        return self.path / self.CHECKPOINTS

    def checkpoints(self) -> list[Path]:
        """The checkpoint files, newest (most env steps) first."""
        if not self.checkpoint_dir.is_dir():
            return []
        found = []
        for p in self.checkpoint_dir.glob("step_*.pt"):
            stem = p.stem.removeprefix("step_")
            if stem.isdigit():
                found.append((int(stem), p))
        return [p for _, p in sorted(found, reverse=True)]

    def save_checkpoint(self, state: dict[str, Any], frames: int, keep: int) -> Path:
        """Write the checkpoint of ``frames`` env steps atomically; keep the ``keep`` newest.

        ``state`` is stored with a format marker, the config hash and the package versions.

        Raises:
            CheckpointError: If it cannot be written (disk full, read-only); the previous
                checkpoints are kept.
        """
        payload = {
            "magic": _MAGIC,
            "format": CHECKPOINT_FORMAT,
            "frames": frames,
            "versions": package_versions(),
            **state,
        }
        path = atomic_save(payload, self.checkpoint_dir / f"step_{frames:015d}.pt")
        for old in self.checkpoints()[keep:]:
            old.unlink(missing_ok=True)
        return path

    def load_checkpoint(
        self, path: Path | None = None, set_aside: bool = False
    ) -> tuple[dict[str, Any], Path]:
        """The newest checkpoint that loads (or the one at ``path``), and its file.

        A checkpoint that fails to load (truncated, not ours, another format, or a content
        that is not what its name says: ``step_<N>.pt`` must hold N env steps) is reported on
        stderr and the previous one is tried.

        Args:
            path: Load this file only (its name checked against its content too).
            set_aside: Once one loads, move the newer ones that failed into ``damaged/``
                (a resume does, holding the lock), so that they are never taken for the run's
                newest checkpoint again.

        Raises:
            CheckpointError: If none loads (the message names every file and why).
        """
        candidates = [path] if path is not None else self.checkpoints()
        if not candidates:
            raise CheckpointError(f"{self.path} has no checkpoint in {self.CHECKPOINTS}/")
        problems: list[tuple[Path, str]] = []
        for i, candidate in enumerate(candidates):
            try:
                payload = load_checkpoint(candidate)
                _check_payload(candidate, payload)
            except CheckpointError as exc:
                problems.append((candidate, str(exc)))
                if i + 1 < len(candidates):
                    print(
                        f"warning: {exc}; falling back to {candidates[i + 1].name}",
                        file=sys.stderr,
                    )
                continue
            if set_aside:
                for bad, _ in problems:
                    self.set_aside(bad, "could not be loaded")
            return payload, candidate
        raise CheckpointError("no usable checkpoint:\n  " + "\n  ".join(w for _, w in problems))

    def clean_temporaries(self) -> None:
        """Remove temporary files killed writers left (the caller holds the lock)."""
        for folder in (self.path, self.checkpoint_dir):
            if folder.is_dir():
                remove_stale_temporaries(folder)

    def discard_progress(self) -> None:
        """Remove checkpoints, TensorBoard events and results: the run restarts from step 0."""
        for name in (self.CHECKPOINTS, self.TB, self.CSV):
            shutil.rmtree(self.path / name, ignore_errors=True)
        (self.path / self.PROGRESS).unlink(missing_ok=True)
        self.discard_results()

    def discard_results(self) -> None:
        """Remove ``metrics.json`` first (the run is unfinished from then on), then the rest."""
        for name in (self.METRICS, self.TABLES, self.CURVES):
            (self.path / name).unlink(missing_ok=True)

    # ------------------------------------------------------------------ results
    @property
    def metrics_path(self) -> Path:
        """``<run>/metrics.json``."""
        return self.path / self.METRICS

    def is_finished(self) -> bool:
        """Whether ``metrics.json`` exists (written last, atomically, by ``finish``)."""
        return self.metrics_path.is_file()

    def read_metrics(self) -> dict[str, Any]:
        """The final metrics of a finished run.

        Raises:
            RunDirError: If the run has not finished, or ``metrics.json`` is damaged.
        """
        if self.metrics_path.is_dir():
            raise RunDirError(
                f"{self.metrics_path} is a folder, not a file: move it aside, then finish the "
                f"run with python train.py resume={self.path}"
            )
        if not self.is_finished():
            raise RunDirError(
                f"run {self.path} has not finished (no {self.METRICS}): finish it with "
                f"python train.py resume={self.path}"
            )
        try:
            metrics = json.loads(self.metrics_path.read_text())
        except (ValueError, OSError) as exc:
            raise RunDirError(
                f"{self.metrics_path} is damaged ({exc}); python train.py resume={self.path} "
                "rebuilds it from the run's final checkpoint"
            ) from exc
        problem = _metrics_problem(metrics)
        if problem:
            raise RunDirError(
                f"{self.metrics_path} is damaged ({problem}); python train.py "
                f"resume={self.path} rebuilds it from the run's final checkpoint"
            )
        return metrics

    def final_checkpoint(self) -> Path:
        """The checkpoint ``metrics.json`` was computed from.

        Raises:
            RunDirError: If the run is unfinished, or its newest checkpoint is past its metrics
                (resumed with a larger budget and stopped): it is reported as unfinished.
        """
        metrics = self.read_metrics()
        name = metrics.get("checkpoint")
        newest = self.checkpoints()
        if name is None or not (self.checkpoint_dir / name).is_file():
            raise RunDirError(
                f"run {self.path}: the checkpoint of its metrics ({name}) is missing; "
                f"finish it again with python train.py resume={self.path}"
            )
        if newest and newest[0].name != name:
            try:  # a file named as a newer checkpoint that is not one is what to say
                self.load_checkpoint(newest[0])
            except CheckpointError as exc:
                raise RunDirError(
                    f"run {self.path}: {exc}; python train.py resume={self.path} moves it aside"
                ) from None
            raise RunDirError(
                f"run {self.path} has not finished: it trained past its metrics.json "
                f"({newest[0].name} is newer than {name}); finish it with "
                f"python train.py resume={self.path}"
            )
        return self.checkpoint_dir / name

    def read_final(self) -> tuple[dict[str, Any], dict[str, Any], Path]:
        """A finished run's metrics with the checkpoint they were computed from, both checked.

        What ``reuse=true`` and the evaluation take a finished run for: ``metrics.json``
        readable and well-formed, its checkpoint the newest, loadable, named after its
        content, and holding the env steps and config hash the metrics state.

        Returns:
            ``(metrics, checkpoint payload, checkpoint file)``.

        Raises:
            RunDirError: If the run is unfinished or its metrics are damaged or disagree with
                their checkpoint (``resume=`` finishes or rebuilds it).
            CheckpointError: If the final checkpoint cannot be loaded.
        """
        metrics = self.read_metrics()
        path = self.final_checkpoint()
        payload, _ = self.load_checkpoint(path)
        if payload.get("frames") != metrics["env_steps"] or (
            "config_hash" in metrics and payload.get("config_hash") != metrics["config_hash"]
        ):
            raise RunDirError(
                f"{self.metrics_path} and its checkpoint {path.name} disagree (env steps "
                f"{metrics['env_steps']!r} and {payload.get('frames')!r}, or the config hash): "
                f"python train.py resume={self.path} rebuilds the metrics from the checkpoint"
            )
        return metrics, payload, path

    def write_json(self, name: str, data: Any) -> Path:
        """Write ``<run>/<name>`` as JSON atomically; non-finite numbers are refused.

        Raises:
            ValueError: If ``data`` holds NaN or infinity (it would not be valid JSON).
        """
        return atomic_write_text(json.dumps(data, indent=2, allow_nan=False), self.path / name)

    # ------------------------------------------------------------------ finding
    @classmethod
    def candidates(cls, cfg: Config, root: str | Path = "runs") -> Iterator[RunDir]:
        """Run folders anywhere under ``root`` with ``cfg``'s scenario, learner and seed.

        Oldest first (by the time their config was written); sweep folders included.
        """
        found = []
        for path in Path(root).rglob(cls.CONFIG):
            try:
                text = path.read_text()
                check_yaml_size(text, str(path))
                data = yaml.safe_load(text)
                key = (data["scenario"]["name"], data["agent"], data["seed"])
            except (OSError, UnicodeDecodeError, yaml.YAMLError, ConfigError, KeyError, TypeError):
                continue
            if key == (cfg.scenario.name, cfg.agent, cfg.seed):
                found.append((path.stat().st_mtime, path.parent))
        for _, folder in sorted(found):
            yield cls(folder)

    @classmethod
    def find(cls, cfg: Config, root: str | Path = "runs") -> RunDir | None:
        """The newest run under ``root`` giving ``cfg``'s result (finished first), or None.

        What ``reuse=true`` reuses (finished) or continues (unfinished).
        """
        matches = []
        for run in cls.candidates(cfg, root):
            try:
                saved = run.read_config()
            except UserError:
                continue
            if not result_differences(saved, cfg):
                matches.append(run)
        finished = [r for r in matches if r.is_finished()]
        pool = finished or matches
        return pool[-1] if pool else None

    # ------------------------------------------------------------------ sweep jobs
    def record_progress(self, frames: int) -> None:
        """Write ``progress.json``: the env steps trained so far, for a sweep's progress bar.

        Between checkpoints too (the trainer writes it about once a second), so that a watcher
        sees a run move before its first checkpoint; it never decides anything about the run.
        """
        atomic_write_text(json.dumps({"frames": int(frames)}), self.path / self.PROGRESS)

    def read_progress(self) -> int:
        """The env steps of ``progress.json`` (0 when there is none or it cannot be read)."""
        try:
            frames = json.loads((self.path / self.PROGRESS).read_text())["frames"]
        except (OSError, ValueError, KeyError, TypeError):
            return 0
        return frames if isinstance(frames, int) and frames >= 0 else 0

    def record_outcome(self, outcome: dict[str, Any]) -> None:
        """Write ``outcome.json``: what a sweep job did here (failed, or reused another run)."""
        atomic_write_text(json.dumps(outcome, indent=1), self.path / self.OUTCOME)

    def read_outcome(self) -> dict[str, Any]:
        """``outcome.json`` as written by ``record_outcome`` ({} when there is none)."""
        try:
            data = json.loads((self.path / self.OUTCOME).read_text())
        except (OSError, ValueError):
            return {}
        return data if isinstance(data, dict) else {}

    @classmethod
    def discover(cls, paths: Iterable[str | Path]) -> list[RunDir]:
        """Run folders named directly, or the finished runs found under the given folders.

        Raises:
            RunDirError: For a path that is neither, or a folder without finished runs.
        """
        runs: list[RunDir] = []
        for p in map(Path, paths):
            if (p / cls.CONFIG).is_file():
                runs.append(cls(p))
            elif p.is_dir():
                found = sorted(m.parent for m in p.rglob(cls.METRICS))
                found = [f for f in found if (f / cls.CONFIG).is_file()]
                if not found:
                    raise RunDirError(f"no finished runs under {p}")
                runs.extend(cls(f) for f in found)
            else:
                raise RunDirError(f"{p} is not a run folder or a folder of runs")
        return runs


def _explain(exc: OSError) -> str:
    if exc.errno == errno.ENOSPC:
        return "the disk is full"
    if exc.errno in (errno.EROFS, errno.EACCES, errno.EPERM):
        return "the folder is read-only or not writable"
    return f"{type(exc).__name__}: {exc}"


def _check_parents(path: Path) -> None:
    """Refuse a run folder path below a file (``runs/<scenario>/<agent>`` made a file).

    Raises:
        RunDirError: Naming the file in the way.
    """
    for parent in reversed(path.parents):
        if parent.exists() and not parent.is_dir():
            raise RunDirError(
                f"cannot create the run folder {path}: {parent} is a file, not a folder; move "
                "it away or choose another run_dir="
            )


def _check_payload(path: Path, payload: Any) -> None:
    """Refuse a loaded checkpoint that is not ours, of another format, or misnamed.

    Raises:
        CheckpointError: Naming the file and what is wrong.
    """
    if not isinstance(payload, dict) or payload.get("magic") != _MAGIC:
        raise CheckpointError(f"{path} is not a deepnoma checkpoint")
    if payload.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(
            f"{path} has checkpoint format {payload.get('format')!r}; this deepnoma reads "
            f"format {CHECKPOINT_FORMAT}"
        )
    stem = path.name.removeprefix("step_").removesuffix(".pt")
    frames = payload.get("frames")
    if path.name.startswith("step_") and stem.isdigit() and frames != int(stem):
        raise CheckpointError(
            f"{path} holds the checkpoint of {frames:,} env steps, not the {int(stem):,} its name "
            f"says (renamed or copied over): give it back its name, step_{frames:015d}.pt, or "
            "remove it"
            if isinstance(frames, int)
            else f"{path} holds no env step count (frames): it is damaged"
        )


# What metrics.json must hold for the programs that read it (sweep summaries, the report).
_METRIC_TYPES: dict[str, tuple[tuple[type, ...], str]] = {
    "agent": ((str,), "a string"),
    "seed": ((int,), "an integer"),
    "env_steps": ((int,), "an integer"),
    "wall_time_s": ((int, float), "a number"),
    "test_steady_sum_rate": ((int, float), "a number"),
    "checkpoint": ((str,), "a string"),
}


def _metrics_problem(metrics: Any) -> str | None:
    """What is wrong with a parsed ``metrics.json`` (None when it is well-formed)."""
    if not isinstance(metrics, dict):
        return f"it holds a {type(metrics).__name__}, not the metrics"
    prediction = metrics.get("kind") == "prediction"  # scored by its objectives, not the test
    for key, (types, kind) in _METRIC_TYPES.items():
        if prediction and key == "test_steady_sum_rate":
            continue
        if key not in metrics:
            return f"no {key}"
        value = metrics[key]
        if isinstance(value, bool) or not isinstance(value, types):
            return f"{key} = {value!r} is not {kind}"
        if isinstance(value, float) and not math.isfinite(value):
            return f"{key} = {value!r} is not finite"
    if prediction:
        objectives = metrics.get("objectives")
        if not isinstance(objectives, dict) or not objectives:
            return "a prediction run without its objectives"
        for key, value in objectives.items():
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                return f"objectives.{key} = {value!r} is not a number"
    if metrics["env_steps"] < 0:
        return f"env_steps = {metrics['env_steps']} is negative"
    return None


def check_resumable(saved: Config, cfg: Config, frames_done: int) -> None:
    """Refuse a resume whose config would learn differently or shrink the budget.

    Raises:
        ConfigError: Naming the differing keys, or the budget below what is done.
    """
    diff = learning_differences(saved, cfg)
    if diff:
        shown = ", ".join(diff[:8]) + (", ..." if len(diff) > 8 else "")
        raise ConfigError(
            f"cannot resume: the config differs in {shown}; a resume keeps the run's own "
            "config (only budgets, logging, checkpoints and runtime keys may change)"
        )
    if cfg.train.total_frames < frames_done:
        raise ConfigError(
            f"train.total_frames={cfg.train.total_frames:,} is below the {frames_done:,} env "
            "steps this run has already trained: give at least that many"
        )
