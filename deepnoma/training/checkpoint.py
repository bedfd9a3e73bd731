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
import shutil
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any

import torch

from deepnoma.errors import CheckpointError, OutputError

__all__ = [
    "CheckpointError",
    "atomic_folder",
    "atomic_save",
    "atomic_write",
    "atomic_write_bytes",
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


def atomic_write(path: str | Path, write: Callable[[IO[bytes]], object]) -> Path:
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
    except (OSError, RuntimeError) as exc:
        cause = _os_error(exc)
        if cause is None:
            raise
        kept = " (its previous version is kept)" if path.exists() else ""
        raise CheckpointError(
            f"cannot write {path}: {_explain(cause)}{kept}; free space or make the folder "
            "writable, then continue the run with resume=<run folder>"
        ) from exc
    finally:
        if tmp is not None:
            Path(tmp).unlink(missing_ok=True)
    return path


def _os_error(exc: BaseException) -> OSError | None:
    """The ``OSError`` behind ``exc``: itself, or one it was raised while handling.

    ``torch.save`` reports a failed write of its zip writer (a full disk) as a
    ``RuntimeError`` ("unexpected pos ...") raised while the file's ``OSError`` is handled.
    """
    seen: BaseException | None = exc
    while seen is not None:
        if isinstance(seen, OSError):
            return seen
        seen = seen.__cause__ or seen.__context__
    return None


def atomic_save(payload: Any, path: str | Path) -> Path:
    """``torch.save`` ``payload`` to ``path`` atomically (see ``atomic_write``)."""
    return atomic_write(path, lambda f: torch.save(payload, f))


def atomic_write_bytes(data: bytes, path: str | Path) -> Path:
    """Write ``data`` to ``path`` atomically (see ``atomic_write``)."""
    return atomic_write(path, lambda f: f.write(data))


def atomic_write_text(text: str, path: str | Path) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically (see ``atomic_write``)."""
    return atomic_write_bytes(text.encode(), path)


@contextmanager
def atomic_folder(path: str | Path) -> Iterator[Path]:
    """Write a folder's files all or none: into a hidden temporary folder, moved in at the end.

    The block writes into the yielded folder (beside ``path``, on the same file system). When
    it succeeds the folder becomes ``path``, or, when ``path`` exists, each of its entries
    replaces the entry of that name there (other entries stay); when it fails (disk full,
    read-only, or any error) the temporary folder is removed and ``path`` is as it was. A
    process killed meanwhile leaves the hidden ``.<name>.*.tmp`` folder beside ``path``.

    Args:
        path: The folder to write.

    Yields:
        The temporary folder to write into.

    Raises:
        OutputError: If writing fails for lack of space or permission, naming ``path``, the
            file and why; nothing of it is left under ``path``.
    """
    path = Path(path)
    tmp: Path | None = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=_TMP_SUFFIX, dir=path.parent))
        umask = os.umask(0o022)
        os.umask(umask)
        tmp.chmod(0o777 & ~umask)  # a folder's usual mode, not mkdtemp's private 0700
        yield tmp
        if not path.exists():
            os.replace(tmp, path)
        else:
            for entry in sorted(tmp.iterdir()):
                target = path / entry.name
                if target.is_dir() and not target.is_symlink():
                    shutil.rmtree(target)
                os.replace(entry, target)
    except (OSError, RuntimeError) as exc:
        cause = _os_error(exc)
        if cause is None:
            raise
        where = f" ({cause.filename})" if cause.filename else ""
        raise OutputError(
            f"cannot write {path}: {_explain(cause)}{where}; nothing of it was written: free "
            "space or choose a writable folder, then run again"
        ) from exc
    finally:
        if tmp is not None and tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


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
