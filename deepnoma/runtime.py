"""Process-wide runtime settings: torch threads, devices and compilation."""

from __future__ import annotations

import getpass
import os
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

from deepnoma.config.loader import ConfigError

__all__ = ["TimedCompile", "compile_cache_dir", "configure_threads", "resolve_device"]


def configure_threads(threads: int) -> None:
    """Set torch's intra-op thread count (``runtime.threads``).

    deepnoma defaults to 1: env steps are many small tensor ops, and on a 2-core machine the
    OpenMP pool's spin-wait turns two threads into stalls of several milliseconds per op
    (measured: up to 30x slower). ``benchmarks/env_throughput.py --threads 2`` measures it.

    Raises:
        ValueError: If ``threads < 1``.
    """
    if threads < 1:
        raise ValueError(f"runtime.threads must be >= 1, got {threads}")
    torch.set_num_threads(threads)


def resolve_device(name: str) -> torch.device:
    """``runtime.device`` as a ``torch.device``, checked to exist.

    Raises:
        ConfigError: For an unknown device string or a CUDA device that is not available (a
            ``ValueError``; the command-line tools exit 2 with its message).
    """
    try:
        device = torch.device(name)
    except RuntimeError as exc:
        raise ConfigError(
            f"runtime.device={name!r} is not a torch device ({exc}); use e.g. cpu or cuda:0"
        ) from exc
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError(f"runtime.device={name!r} but CUDA is not available; use 'cpu'")
    return device


def compile_cache_dir() -> Path:
    """Where inductor keeps compiled kernels for later runs (``runtime.compile``).

    Inductor's own choice: ``TORCHINDUCTOR_CACHE_DIR`` when set, else ``torchinductor_<user>``
    in the temporary directory. A later process compiling the same graph (same scenario,
    batch size and device) loads it from there instead of compiling again.
    """
    default = Path(tempfile.gettempdir()) / f"torchinductor_{getpass.getuser()}"
    return Path(os.environ.get("TORCHINDUCTOR_CACHE_DIR") or default)


class TimedCompile:
    """``torch.compile(fn, dynamic=False)``, with the time its first call took (the compile).

    Args:
        fn: A tensor function (here: a slot's physics).
    """

    def __init__(self, fn: Callable[..., Any]) -> None:
        self.fn = torch.compile(fn, dynamic=False)
        self.seconds: float | None = None

    def __call__(self, *args: Any) -> Any:
        """``fn(*args)``, compiled (at the first call, which is timed)."""
        if self.seconds is not None:
            return self.fn(*args)
        start = time.perf_counter()
        out = self.fn(*args)
        self.seconds = time.perf_counter() - start
        return out
