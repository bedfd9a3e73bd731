"""Atomic file writes: a crash or a kill mid-write never leaves a broken file under its name.

Every file of a run folder that is read back (checkpoints, ``config.yaml``, ``metrics.json``,
tables and curves) is written here: to a hidden temporary file in the same folder, flushed and
fsynced, then renamed over its name. The rename is atomic on POSIX, so a reader sees either the
previous complete file or the new complete one. A failed write removes its temporary file; a
temporary file left by a killed process is removed by ``remove_stale_temporaries``.
"""

from __future__ import annotations

import errno
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

import torch

from deepnoma.errors import CheckpointError

__all__ = [
    "CheckpointError",
    "atomic_save",
    "atomic_write",
    "atomic_write_text",
    "load_checkpoint",
    "remove_stale_temporaries",
]

_TMP_SUFFIX = ".tmp"


def _explain(exc: OSError) -> str:
    if exc.errno == errno.ENOSPC:
        return "the disk is full"
    if exc.errno in (errno.EROFS, errno.EACCES, errno.EPERM):
        return "the folder is read-only or not writable"
    return f"{type(exc).__name__}: {exc}"


def atomic_write(path: str | Path, write: Callable[[IO[bytes]], None]) -> Path:
    """Write ``path`` atomically: ``write(f)`` into a temporary file, fsync, rename over ``path``.

    Raises:
        CheckpointError: If the file cannot be written (disk full, read-only folder, ...); the
            previous content of ``path``, if any, is left as it was.
    """
    path = Path(path)
    tmp: str | None = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=_TMP_SUFFIX, dir=path.parent)
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
        tmp = None
        dir_fd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dir_fd)
        finally:
            os.close(dir_fd)
    except OSError as exc:
        kept = " (its previous version is kept)" if path.exists() else ""
        raise CheckpointError(
            f"cannot write {path}: {_explain(exc)}{kept}; free space or make the folder "
            "writable, then continue the run with resume=<run folder>"
        ) from exc
    finally:
        if tmp is not None:
            Path(tmp).unlink(missing_ok=True)
    return path


def atomic_save(payload: Any, path: str | Path) -> Path:
    """``torch.save`` ``payload`` to ``path`` atomically (see ``atomic_write``)."""
    return atomic_write(path, lambda f: torch.save(payload, f))


def atomic_write_text(text: str, path: str | Path) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically (see ``atomic_write``)."""
    return atomic_write(path, lambda f: f.write(text.encode()))


def remove_stale_temporaries(folder: str | Path) -> list[Path]:
    """Delete the temporary files that killed writers left in ``folder``; returns them.

    Call only while holding the folder exclusively (a live writer's temporary file would be
    removed from under it).
    """
    removed = []
    for tmp in Path(folder).glob(f".*{_TMP_SUFFIX}"):
        if tmp.is_file():
            tmp.unlink(missing_ok=True)
            removed.append(tmp)
    return removed


def load_checkpoint(path: str | Path) -> Any:
    """Load a checkpoint written by ``atomic_save``.

    Raises:
        CheckpointError: If the file is missing or unreadable (truncated, random bytes, not a
            torch file).
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"no checkpoint at {path}")
    try:
        return torch.load(path, map_location="cpu", weights_only=False)
    except Exception as exc:  # torch and pickle raise many types for a damaged file
        raise CheckpointError(
            f"checkpoint {path} is unreadable ({type(exc).__name__}: {exc})"
        ) from exc
