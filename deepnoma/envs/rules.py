"""The rules every env face applies alike: which seeds it takes, and no step after an episode's end.

Each face (TorchRL ``UavNomaEnv``, Gymnasium ``UavNomaGymEnv`` and ``UavNomaVectorEnv``,
PettingZoo ``UavNomaParallelEnv``) calls these, so that one input gets one answer from all
of them (the action rule, ``deepnoma.envs.simulator.check_actions``, is the third).
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np
import torch

from deepnoma.config.schema import MAX_SEED
from deepnoma.errors import ConfigError, EpisodeEndedError

__all__ = ["MAX_SEED", "check_not_ended", "check_seed"]


def check_seed(seed: Any, what: str) -> int | None:
    """The seed rule of every face: None, or a whole number in ``0 .. 2^63 - 1``.

    A Python or numpy integer is a seed; a bool, a float (even ``1.0``), a string (even
    ``"7"``), a tensor, a negative number or one above ``MAX_SEED`` (what a torch generator
    takes, ``2^63 - 1``) is refused rather than cast, truncated or wrapped.

    Args:
        seed: The seed given to the face (``reset(seed=...)``, ``UavNomaEnv(seed=...)``).
        what: The face and argument, for messages (e.g. ``"UavNomaGymEnv.reset"``).

    Returns:
        The seed as a Python int, or None.

    Raises:
        ConfigError: A ``ValueError``, naming ``what``, the value and what is expected.
    """
    if seed is None:
        return None
    expected = f"give a whole number in 0..{MAX_SEED} (2^63 - 1), or None"
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)):
        kind = type(seed).__name__
        raise ConfigError(f"{what}: seed={seed!r} ({kind}) is not a seed: {expected}")
    if not 0 <= int(seed) <= MAX_SEED:
        raise ConfigError(f"{what}: seed={int(seed)} is out of range: {expected}")
    return int(seed)


class _Episodes(Protocol):
    """What the step-after-done rule reads of a simulator (``NomaSimulator`` has it)."""

    batch_size: int
    episode_length: int

    def ended(self, active: torch.Tensor | None = None) -> torch.Tensor | None: ...


def check_not_ended(
    sim: _Episodes, what: str, how: str, active: torch.Tensor | None = None
) -> None:
    """The step-after-done rule of every face: a copy whose episode ended must be reset first.

    An episode ends by truncation after ``episode_length`` slots; a copy at that slot may not
    take another, since its next slot would belong to no episode (and would read past replayed
    user draws). Costs no device read while every copy is known to be short of the end
    (``NomaSimulator.ended``).

    Args:
        sim: The face's simulator (a ``NomaSimulator``).
        what: The face and method, for messages (e.g. ``"UavNomaGymEnv.step"``).
        how: How to start a new episode on this face (e.g. ``"call reset()"``).
        active: ``[B]`` bool copies that take the step (None: all).

    Raises:
        EpisodeEndedError: A ``RuntimeError``, naming the copies and ``how``.
    """
    ended = sim.ended(active)
    if ended is None:
        return
    rows = torch.nonzero(ended).flatten().tolist()
    which = "" if sim.batch_size == 1 else f" of copies {rows[:8]}{'...' if len(rows) > 8 else ''}"
    raise EpisodeEndedError(
        f"{what}: the episode{which} ended at slot {sim.episode_length} (truncated) and was not "
        f"reset; {how} before stepping again"
    )
