"""Whether a config's batches can fit in memory: refused before anything is allocated.

``train.envs`` and ``eval.draws`` scale the tensors a run allocates: the collector's batch
holds ``train.envs x steps_per_batch`` env steps, and the test ``eval.draws x eval.slots``.
A value the schema accepts (any positive count) may still ask for terabytes, which would end
in an allocation error, or in the kernel killing the process, long after the run folder was
made. ``Config.memory_problems`` (``deepnoma.config.schema``, through the trainability check
every program makes first) refuses it, from a lower bound of those tensors' bytes computed
from the config alone (nothing is allocated), compared with the device's memory: the
machine's physical memory on CPU, the GPU's on CUDA.

The bound counts only what every run certainly holds, per env copy and slot: the action mask
``[N, A]`` bool (observation and next), the action ``[N]`` int64, the team and per-UAV rewards
(float32), the three done flags and the logged ``sum_rate`` and ``collision`` (observation and
next); the test's env emits every key (``UavNomaEnv(keys="full")``), so it adds the
observations ``[N, 2 + 3N]`` float32, the positions and cells, and the ``[C]`` users and
association, plus its ``[T, R, C]`` common draws. A run needs more than the bound (the
learner, the simulator's own tensors, copies made while stepping), so a config that passes
may still not fit; one that fails cannot.
"""

from __future__ import annotations

import os

import torch

__all__ = [
    "device_memory",
    "eval_bytes",
    "eval_memory_problem",
    "size_text",
    "train_bytes",
    "train_memory_problem",
]

_F32, _I64, _BOOL = 4, 8, 1


def device_memory(device: str) -> int | None:
    """Bytes of memory of ``device`` (a ``runtime.device`` string), or None when unknown.

    CPU: the machine's physical memory (``SC_PAGE_SIZE * SC_PHYS_PAGES``); CUDA: the GPU's
    total memory; None for other devices, an unknown device string or an unavailable GPU (the
    device check, ``deepnoma.runtime.resolve_device``, reports those).
    """
    try:
        dev = torch.device(device)
    except RuntimeError:
        return None
    if dev.type == "cpu":
        try:
            return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
        except (ValueError, OSError, AttributeError):  # not POSIX
            return None
    if dev.type == "cuda" and torch.cuda.is_available():
        index = dev.index if dev.index is not None else torch.cuda.current_device()
        if index < torch.cuda.device_count():
            return int(torch.cuda.get_device_properties(index).total_memory)
    return None


def _step_bytes(n_uavs: int, n_actions: int) -> int:
    """Bytes of one env step that every collector batch holds."""
    mask = 2 * n_uavs * n_actions * _BOOL  # ("agents", "action_mask"), observation and next
    action = n_uavs * _I64
    rewards = _F32 + n_uavs * _F32  # eq. (7) and eq. (20)
    flags = 2 * 3 * _BOOL  # done, terminated, truncated, observation and next
    logged = 2 * (_F32 + _BOOL)  # sum_rate and collision, observation and next
    return mask + action + rewards + flags + logged


def train_bytes(copies: int, slots: int, n_uavs: int, n_actions: int) -> int:
    """A lower bound of the bytes of one collector batch of ``copies x slots`` env steps.

    Args:
        copies: Env copies (``train.envs x train.seeds``).
        slots: Slots per batch (``steps_per_batch``).
        n_uavs: N.
        n_actions: A.
    """
    return copies * slots * _step_bytes(n_uavs, n_actions)


def eval_bytes(draws: int, slots: int, n_uavs: int, n_actions: int, cells: int) -> int:
    """A lower bound of the bytes of the test: its rollout and its common user draws.

    Args:
        draws: ``eval.draws`` copies of the full-key env.
        slots: ``eval.slots``.
        n_uavs: N.
        n_actions: A.
        cells: C, the candidate user cells (the draws are ``[slots, draws, C]`` bool).
    """
    n = n_uavs
    full = (
        _step_bytes(n, n_actions)
        + 2 * n * (2 + 3 * n) * _F32  # observation
        + 2 * n * (2 * _I64 + _I64 + _F32 + _BOOL)  # position, cell_index, rate, invalid_move
        + 2 * (2 * n * _F32 + _I64)  # state, slot
        + 2 * cells * 2 * _BOOL  # users and assoc (int8)
    )
    return draws * slots * (full + cells * _BOOL)


def size_text(nbytes: int) -> str:
    """``nbytes`` in GiB, MiB, KiB or bytes, whichever reads best."""
    for unit, size in (("GiB", 2**30), ("MiB", 2**20), ("KiB", 2**10)):
        if nbytes >= size:
            return f"{nbytes / size:,.1f} {unit}"
    return f"{nbytes} bytes"


def train_memory_problem(
    envs: int, seeds: int, slots: int, need: int, device: str, available: int | None
) -> str | None:
    """Why a training batch of ``need`` bytes cannot fit (None when it may).

    Args:
        envs: ``train.envs``.
        seeds: ``train.seeds``.
        slots: ``steps_per_batch``.
        need: ``train_bytes`` of the batch.
        device: ``runtime.device``.
        available: The device's bytes (``device_memory``); None: unknown, no problem.
    """
    if available is None or need <= available:
        return None
    stacked = f" x train.seeds {seeds}" if seeds > 1 else ""
    return (
        f"train.envs={envs:,}: a batch of train.envs x steps_per_batch{stacked} = "
        f"{envs * slots * seeds:,} env steps needs at least {size_text(need)}, more than the "
        f"{size_text(available)} of memory of {device}: lower train.envs (or "
        "train.steps_per_batch)"
    )


def eval_memory_problem(
    draws: int, slots: int, need: int, device: str, available: int | None
) -> str | None:
    """Why the test of ``need`` bytes cannot fit (None when it may).

    Args:
        draws: ``eval.draws``.
        slots: ``eval.slots``.
        need: ``eval_bytes`` of the test.
        device: ``runtime.device``.
        available: The device's bytes (``device_memory``); None: unknown, no problem.
    """
    if available is None or need <= available:
        return None
    return (
        f"eval.draws={draws:,}: the test of eval.draws x eval.slots = {draws * slots:,} env "
        f"steps needs at least {size_text(need)}, more than the {size_text(available)} of "
        f"memory of {device}: lower eval.draws (or eval.slots)"
    )
