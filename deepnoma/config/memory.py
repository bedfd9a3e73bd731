"""Whether a config's batches can fit in memory: refused before anything is allocated.

``train.envs`` and ``eval.draws`` scale the tensors a run allocates: the collector's batch
holds ``train.envs x steps_per_batch`` env steps, and the test ``eval.draws x eval.slots``.
A value the schema accepts (any positive count) may still ask for terabytes, which would end
in an allocation error, or in the kernel killing the process, long after the run folder was
made. ``memory_problems`` refuses it first, from a lower bound of those tensors' bytes
computed from the config alone (nothing is allocated), compared with the device's memory: the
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
from typing import TYPE_CHECKING

import torch

if TYPE_CHECKING:
    from deepnoma.config.schema import Config, EvalConfig, ScenarioConfig

__all__ = [
    "device_memory",
    "eval_bytes",
    "eval_memory_problems",
    "memory_problems",
    "train_bytes",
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


def _step_bytes(n: int, a: int) -> int:
    """Bytes of one env step that every collector batch holds (``n`` UAVs, ``a`` actions)."""
    mask = 2 * n * a * _BOOL  # ("agents", "action_mask"), observation and next
    action = n * _I64
    rewards = _F32 + n * _F32  # eq. (7) and eq. (20)
    flags = 2 * 3 * _BOOL  # done, terminated, truncated, observation and next
    logged = 2 * (_F32 + _BOOL)  # sum_rate and collision, observation and next
    return mask + action + rewards + flags + logged


def train_bytes(cfg: Config) -> int:
    """A lower bound of the bytes of one collector batch of ``cfg`` (all stacked seeds).

    ``train.envs x train.seeds`` copies, ``steps_per_batch`` slots each (see the module
    docstring for what is counted).
    """
    s = cfg.scenario
    copies = cfg.train.envs * cfg.train.seeds
    return copies * cfg.steps_per_batch * _step_bytes(s.n_uavs, s.n_actions)


def eval_bytes(scenario: ScenarioConfig, ev: EvalConfig) -> int:
    """A lower bound of the bytes of the test: its rollout and its common user draws.

    ``eval.draws`` copies of the full-key env for ``eval.slots`` slots, and the
    ``[slots, draws, C]`` bool draws of the ``C`` candidate user cells.
    """
    n, a = scenario.n_uavs, scenario.n_actions
    part = scenario.users.build(scenario.grid.nx, scenario.grid.ny, 1, "cpu")
    c = int(part.candidate_index.numel())
    full = (
        _step_bytes(n, a)
        + 2 * n * (2 + 3 * n) * _F32  # observation
        + 2 * n * (2 * _I64 + _I64 + _F32 + _BOOL)  # position, cell_index, rate, invalid_move
        + 2 * (2 * n * _F32 + _I64)  # state, slot
        + 2 * c * 2 * _BOOL  # users and assoc (int8)
    )
    return ev.draws * ev.slots * (full + c * _BOOL)


def _gib(nbytes: int) -> str:
    """``nbytes`` in GiB, MiB, KiB or bytes, whichever reads best."""
    for unit, size in (("GiB", 2**30), ("MiB", 2**20), ("KiB", 2**10)):
        if nbytes >= size:
            return f"{nbytes / size:,.1f} {unit}"
    return f"{nbytes} bytes"


def eval_memory_problems(
    scenario: ScenarioConfig, ev: EvalConfig, device: str, available: int | None = None
) -> list[str]:
    """Why the test of ``ev`` on ``scenario`` cannot fit in ``device``'s memory (empty if it may).

    Args:
        scenario: The scenario.
        ev: The test (``eval.draws``, ``eval.slots``).
        device: The ``runtime.device`` it runs on.
        available: Bytes of memory to compare with; ``device_memory(device)`` when None.

    Returns:
        One message naming ``eval.draws``, the estimate and the memory, or nothing.
    """
    available = device_memory(device) if available is None else available
    if available is None:
        return []
    need = eval_bytes(scenario, ev)
    if need <= available:
        return []
    return [
        f"eval.draws={ev.draws:,}: the test of eval.draws x eval.slots = "
        f"{ev.draws * ev.slots:,} env steps needs at least {_gib(need)}, more than the "
        f"{_gib(available)} of memory of {device}: lower eval.draws (or eval.slots)"
    ]


def memory_problems(cfg: Config, available: int | None = None) -> list[str]:
    """Why ``cfg``'s training batch or its test cannot fit in memory (empty when they may).

    Args:
        cfg: A validated config.
        available: Bytes of memory to compare with; ``device_memory(cfg.runtime.device)`` when
            None.

    Returns:
        One message per problem, naming the key (``train.envs``, ``eval.draws``), the estimate
        and the memory.
    """
    device = cfg.runtime.device
    available = device_memory(device) if available is None else available
    if available is None:
        return []
    problems = []
    need = train_bytes(cfg)
    if need > available:
        seeds = f" x train.seeds {cfg.train.seeds}" if cfg.train.seeds > 1 else ""
        problems.append(
            f"train.envs={cfg.train.envs:,}: a batch of train.envs x steps_per_batch{seeds} = "
            f"{cfg.train.envs * cfg.steps_per_batch * cfg.train.seeds:,} env steps needs at "
            f"least {_gib(need)}, more than the {_gib(available)} of memory of {device}: "
            "lower train.envs (or train.steps_per_batch)"
        )
    return problems + eval_memory_problems(cfg.scenario, cfg.eval, device, available)
