"""Process-wide runtime settings: torch threads and devices."""

from __future__ import annotations

import torch

from deepnoma.config.loader import ConfigError

__all__ = ["configure_threads", "resolve_device"]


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
