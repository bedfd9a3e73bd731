"""The contract of a user model: a config class (``UserModelBase``) and its batched part.

A user model says where users may appear (the candidate cells, ``C`` of them) and with which
probability in each slot, for ``B`` copies at once. The simulator owns the randomness: each
slot it gives the part ``n_words`` random int64 words per copy, drawn from its own generator
(or per-copy streams), and draws the users from the part's thresholds itself. A part never
touches torch's global generator, and its draws never depend on the UAVs, so evaluation can
replay one user sequence for every policy.
"""

from __future__ import annotations

from typing import Any

import torch
from pydantic import BaseModel, ConfigDict

__all__ = ["Section", "StaticPart", "UserModelBase", "UserPart", "presence_thresholds"]


class Section(BaseModel):
    """A frozen, strict config section (unknown keys, wrong types and NaN refused)."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False)


def presence_thresholds(prob: torch.Tensor) -> torch.Tensor:
    """int32 thresholds ``t`` with ``P(w <= t) = ceil(p * 2^32) / 2^32`` for uniform int32 words.

    That is ``p`` to within 2^-32 (``torch.rand`` in float32 resolves only 2^-24), for ``p`` in
    (0, 1]; ``p = 1`` gives a user every slot (``p = 0`` one slot in 2^32).
    """
    t = torch.ceil(prob.to(torch.float64) * 2.0**32) - 2.0**31 - 1
    return t.clamp(-(2.0**31), 2.0**31 - 1).to(torch.int32)


class UserPart:
    """The batched state and per-slot presence probabilities of a user model, ``B`` copies.

    Subclasses set ``candidate_index`` and implement ``probability``; dynamic ones also
    ``reset``, ``advance`` and the state methods, and set ``n_words`` and ``static = False``.

    Attributes:
        candidate_index: ``[C]`` int64 flat 0-based cells where a user may ever appear.
        n_words: Random int64 words per copy that ``advance`` consumes each slot.
        static: True when the probabilities never change (then ``thresholds`` is ``[C]``).
    """

    n_words: int = 0
    static: bool = True

    def __init__(self, batch_size: int, device: torch.device) -> None:
        self.batch_size = batch_size
        self.device = device
        self.candidate_index = torch.zeros(0, dtype=torch.long, device=device)

    def probability(self, slot: torch.Tensor) -> torch.Tensor:
        """``[B, C]`` float64 presence probability of the slot ``slot`` (``[B]``) of each copy."""
        raise NotImplementedError

    def thresholds(self, slot: torch.Tensor) -> torch.Tensor:
        """int32 draw thresholds of slot ``slot`` (``[B]``): ``[B, C]``, or ``[C]`` if static."""
        return presence_thresholds(self.probability(slot))

    def support(self, slot: torch.Tensor) -> torch.Tensor | None:
        """``[B, C]`` bool cells where a user may appear in slot ``slot``, or None for all.

        The thresholds cannot express probability 0 (a threshold gives at least 2^-32), so a
        part whose probabilities are 0 in some candidate cells says where they are not.
        """
        return None

    def reset(self, rows: torch.Tensor) -> None:
        """Start new episodes in ``rows`` (``[B]`` bool): back to the configured state."""

    def advance(self, words: torch.Tensor | None, active: torch.Tensor | None) -> None:
        """Move on one slot.

        Args:
            words: ``[B, n_words]`` int64 random words (None when ``n_words == 0``).
            active: ``[B]`` bool rows that take the slot (all when None).
        """

    def get_state(self) -> dict[str, Any]:
        """The part's state (tensors), for checkpoints."""
        return {}

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore ``get_state``'s result."""


class StaticPart(UserPart):
    """A fixed presence-probability map: the paper's model (clusters or ``prob_map``)."""

    def __init__(self, pmap: torch.Tensor, batch_size: int, device: torch.device) -> None:
        super().__init__(batch_size, device)
        flat = pmap.reshape(-1).to(device=device, dtype=torch.float64)
        self.candidate_index = torch.nonzero(flat > 0).squeeze(-1)
        self.prob = flat[self.candidate_index]
        self._thresholds = presence_thresholds(self.prob)

    def probability(self, slot: torch.Tensor) -> torch.Tensor:
        """``[B, C]`` float64 presence probability of slot ``slot`` (``[B]``) of each copy."""
        return self.prob.expand(slot.shape[0], -1)

    def thresholds(self, slot: torch.Tensor) -> torch.Tensor:
        """int32 draw thresholds of slot ``slot`` (``[B]``); see ``UserPart.thresholds``."""
        return self._thresholds


class UserModelBase(Section):
    """The contract of a user-model config (``scenario.users``); ``model`` names its kind.

    Registered models derive from ``deepnoma.scenario.UserModel`` (the static model, which
    implements this contract), so that every saved config holds the same keys. A model sets
    ``model: Literal["<name>"] = "<name>"``, implements ``probability_map`` (the map of slot 0,
    used for the candidate cells of static models, figures and the oracles) and, for users
    that change over time, ``is_static`` (False) and ``build`` returning its ``UserPart``.
    Register it with ``deepnoma.scenario.register_user_model``.
    """

    model: str

    @property
    def is_static(self) -> bool:
        """True when the presence probabilities never change (the oracles are exact then)."""
        return True

    def grid_problems(self, nx: int, ny: int) -> list[str]:
        """What does not fit an ``nx x ny`` grid (empty when all fits)."""
        return []

    def probability_map(self, nx: int, ny: int, dtype: torch.dtype = torch.float64) -> torch.Tensor:
        """``[Nx, Ny]`` presence probability of slot 0, ``[x-1, y-1]`` for cell (x, y)."""
        raise NotImplementedError(f"{type(self).__name__} must implement probability_map")

    def build(self, nx: int, ny: int, batch_size: int, device: torch.device) -> UserPart:
        """The batched part of ``batch_size`` copies; a ``StaticPart`` of the map by default."""
        return StaticPart(self.probability_map(nx, ny), batch_size, device)
