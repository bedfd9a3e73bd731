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

Two configs describe *the same training* when they agree on every key that changes what is
learned (``learning_differences``); budgets, logging, checkpoint cadence and runtime keys may
differ (they are what ``resume=`` may change). They give *the same result* when in addition
the budget and the test agree (``result_differences``): ``reproduce.py`` reuses such runs.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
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
from deepnoma.config.loader import read_yaml_file, validate_config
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
    PROGRESS = "progress.json"

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._lock_fd: int | None = None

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
            run._create_exclusive(allow_existing_empty=True)
        try:
            run.write_config(cfg)
        except BaseException:
            run.release()
            raise
        return run

    def _create_exclusive(self, allow_existing_empty: bool) -> bool:
        """Mkdir the folder (or adopt an empty one) and lock it; False if the name is taken."""
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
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
            self.acquire()
            if (self.path / self.CONFIG).exists():  # claimed by another process meanwhile
                self.release()
                raise RunDirError(
                    f"run_dir={self.path} was just claimed by another process"
                ) from None
            return True
        except OSError as exc:
            raise RunDirError(f"cannot create the run folder {self.path}: {exc}") from exc
        self.acquire()
        return True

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
            raise RunDirError(f"cannot lock the run folder {self.path}: {exc}") from exc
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
        os.ftruncate(fd, 0)
        os.write(fd, str(os.getpid()).encode())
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

        Raises:
            RunDirError: If ``config.yaml`` is missing, not YAML, or incomplete (damaged).
            ConfigError: If it is complete but invalid.
        """
        path = self.config_path
        if not path.is_file():
            raise RunDirError(f"{self.path} is not a deepnoma run folder (no {self.CONFIG})")
        try:
            data = OmegaConf.to_container(read_yaml_file(path, what="run config"))
        except ConfigError as exc:
            raise RunDirError(f"{path} is damaged: {exc}") from None
        cfg = validate_config(data, source=str(path))
        present = _flatten(data)
        missing = [k for k in _identity(cfg) if k not in present and not k.startswith(_ADDED_LATER)]
        if missing:
            shown = ", ".join(missing[:6]) + (", ..." if len(missing) > 6 else "")
            raise RunDirError(
                f"{path} is damaged or incomplete: {len(missing)} keys missing ({shown}); "
                "a run's config must be complete, it cannot be resumed or evaluated"
            )
        return cfg

    def record_provenance(self, argv: list[str], launcher: str = "local") -> None:
        """Append this session's command line, git commit, versions and launcher."""
        path = self.path / self.PROVENANCE
        try:
            sessions = json.loads(path.read_text()) if path.is_file() else []
            if not isinstance(sessions, list):
                sessions = []
        except (ValueError, OSError):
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

    def load_checkpoint(self, path: Path | None = None) -> tuple[dict[str, Any], Path]:
        """The newest checkpoint that loads (or the one at ``path``), and its file.

        A checkpoint that fails to load (truncated, not ours) is reported on stderr and the
        previous one is tried.

        Raises:
            CheckpointError: If none loads (the message names every file and why).
        """
        candidates = [path] if path is not None else self.checkpoints()
        if not candidates:
            raise CheckpointError(f"{self.path} has no checkpoint in {self.CHECKPOINTS}/")
        problems = []
        for i, candidate in enumerate(candidates):
            try:
                payload = load_checkpoint(candidate)
                if not isinstance(payload, dict) or payload.get("magic") != _MAGIC:
                    raise CheckpointError(f"{candidate} is not a deepnoma checkpoint")
                if payload.get("format") != CHECKPOINT_FORMAT:
                    raise CheckpointError(
                        f"{candidate} has checkpoint format {payload.get('format')!r}; this "
                        f"deepnoma reads format {CHECKPOINT_FORMAT}"
                    )
            except CheckpointError as exc:
                problems.append(str(exc))
                if i + 1 < len(candidates):
                    print(
                        f"warning: {exc}; falling back to {candidates[i + 1].name}",
                        file=sys.stderr,
                    )
                continue
            return payload, candidate
        raise CheckpointError("no usable checkpoint:\n  " + "\n  ".join(problems))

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
        if not self.is_finished():
            raise RunDirError(
                f"run {self.path} has not finished (no {self.METRICS}): finish it with "
                f"python train.py resume={self.path}"
            )
        try:
            metrics = json.loads(self.metrics_path.read_text())
        except (ValueError, OSError) as exc:
            raise RunDirError(
                f"{self.metrics_path} is damaged ({exc}); finish the run again with "
                f"python train.py resume={self.path}"
            ) from exc
        if not isinstance(metrics, dict) or "env_steps" not in metrics:
            raise RunDirError(f"{self.metrics_path} is damaged (no env_steps)")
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
            raise RunDirError(
                f"run {self.path} has not finished: it trained past its metrics.json "
                f"({newest[0].name} is newer than {name}); finish it with "
                f"python train.py resume={self.path}"
            )
        return self.checkpoint_dir / name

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
                data = yaml.safe_load(path.read_text())
                key = (data["scenario"]["name"], data["agent"], data["seed"])
            except (OSError, yaml.YAMLError, KeyError, TypeError):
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
