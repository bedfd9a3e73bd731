"""Replayed user draws: one reproducible user sequence for every policy (common random numbers).

Users never react to the UAVs, so evaluation can draw one sequence (``draw_user_sequence``) and
replay it to every policy (``NomaSimulator.replay_users``, which holds a ``UserReplay``): slot
``t`` of every episode sees ``draws[t]``.
"""

from __future__ import annotations

from typing import Literal, overload

import torch

from deepnoma.config.schema import ScenarioConfig
from deepnoma.envs.streams import bernoulli_words, random_words
from deepnoma.scenario.base import presence_thresholds

__all__ = ["UserReplay", "draw_user_sequence"]


@overload
def draw_user_sequence(
    scenario: ScenarioConfig,
    n_slots: int,
    batch_size: int | None = None,
    seed: int = 0,
    device: torch.device | str = "cpu",
    with_probability: Literal[False] = False,
    probability_rows: int | None = None,
) -> torch.Tensor: ...


@overload
def draw_user_sequence(
    scenario: ScenarioConfig,
    n_slots: int,
    batch_size: int | None = None,
    seed: int = 0,
    device: torch.device | str = "cpu",
    *,
    with_probability: Literal[True],
    probability_rows: int | None = None,
) -> tuple[torch.Tensor, torch.Tensor]: ...


@overload
def draw_user_sequence(
    scenario: ScenarioConfig,
    n_slots: int,
    batch_size: int | None = None,
    seed: int = 0,
    device: torch.device | str = "cpu",
    with_probability: bool = False,
    probability_rows: int | None = None,
) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]: ...


def draw_user_sequence(
    scenario: ScenarioConfig,
    n_slots: int,
    batch_size: int | None = None,
    seed: int = 0,
    device: torch.device | str = "cpu",
    with_probability: bool = False,
    probability_rows: int | None = None,
) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
    """A reproducible user-draw sequence for ``NomaSimulator.replay_users``.

    Works for every user model: users never react to the UAVs, so one sequence serves every
    policy (common random numbers). Dynamic models (moving clusters, time-varying presence)
    start from slot 0 of an episode; the candidate cells are ``NomaSimulator.user_cells``.

    Args:
        scenario: The scenario.
        n_slots: Number of slots T.
        batch_size: Copies B; None gives ``[T, C]`` shared by all copies.
        seed: Seed of a dedicated generator.
        device: torch device.
        with_probability: Also return the presence probabilities of slots ``0..T`` (one more
            than the draws: the last is that of the slot after), ``[T + 1, C]`` or
            ``[T + 1, B, C]`` float64, for ``replay_users(draws, probability)``. The draws are
            the same either way.
        probability_rows: With ``batch_size``, keep the probabilities of the first this many
            copies only (``[T + 1, probability_rows, C]``): what one realization needs, without
            the memory of all B (the draws are the same either way).

    Returns:
        ``[T, C]`` or ``[T, B, C]`` bool; with ``with_probability``, the pair.
    """
    keep = None if batch_size is None else (probability_rows or batch_size)
    g = torch.Generator(device=device)
    g.manual_seed(seed)
    if scenario.users.is_static:
        pmap = scenario.probability_map(torch.float64).reshape(-1)
        thresholds = presence_thresholds(pmap[pmap > 0]).to(device)
        draws = bernoulli_words(thresholds, n_slots * (batch_size or 1), g)
        if batch_size is None:
            draws = draws.view(n_slots, -1)
        else:
            draws = draws.view(n_slots, batch_size, -1)
        if not with_probability:
            return draws
        prob = pmap[pmap > 0].to(device)
        shape = draws.shape[1:] if keep is None else (keep, draws.shape[-1])
        return draws, prob.expand(n_slots + 1, *shape).clone()
    # A dynamic user model: its own part steps slot by slot with the sequence's generator,
    # from the configured start of an episode (slot t of the sequence is slot t of one).
    rows = batch_size or 1
    dev = torch.device(device)
    part = scenario.users.build(scenario.grid.nx, scenario.grid.ny, rows, dev)
    slot = torch.zeros(rows, dtype=torch.long, device=dev)
    out: list[torch.Tensor] = []
    slot_probs: list[torch.Tensor] = []
    for _ in range(n_slots):
        if with_probability:
            slot_probs.append(part.probability(slot)[:keep].to(torch.float64))
        drawn = bernoulli_words(part.thresholds(slot), rows, g)
        support = part.support(slot)
        out.append(drawn if support is None else drawn & support)
        words = random_words(rows, part.n_words, g, dev) if part.n_words else None
        part.advance(words, None)
        slot = slot + 1
    draws = torch.stack(out)
    if not with_probability:
        return draws[:, 0] if batch_size is None else draws
    probs = torch.stack([*slot_probs, part.probability(slot)[:keep].to(torch.float64)])
    return (draws[:, 0], probs[:, 0]) if batch_size is None else (draws, probs)


class UserReplay:
    """Given user draws of B copies, checked, and read slot by slot.

    Args:
        draws: ``[T, C]`` or ``[T, B, C]`` bool, ``T >= episode_length``
            (``draw_user_sequence``).
        probability: ``[T + 1, C]`` or ``[T + 1, B, C]`` presence probabilities of the replayed
            slots, or None.
        batch_size: B.
        n_candidates: C, the candidate user cells.
        episode_length: Slots per episode.
        device: torch device.

    Raises:
        ValueError: If the shapes do not fit, or the draws cover fewer than ``episode_length``
            slots.
    """

    def __init__(
        self,
        draws: torch.Tensor,
        probability: torch.Tensor | None,
        batch_size: int,
        n_candidates: int,
        episode_length: int,
        device: torch.device,
    ) -> None:
        draws = draws.to(device=device, dtype=torch.bool)
        if draws.dim() == 2:
            draws = draws.unsqueeze(1).expand(-1, batch_size, -1)
        c = n_candidates
        if draws.dim() != 3 or draws.shape[1:] != (batch_size, c):
            raise ValueError(
                f"user draws must be [T, {c}] or [T, {batch_size}, {c}], got {list(draws.shape)}"
            )
        if draws.shape[0] < episode_length:
            raise ValueError(
                f"user draws cover {draws.shape[0]} slots, fewer than episode_length="
                f"{episode_length}"
            )
        self.draws = draws.contiguous()
        """``[T, B, C]`` bool replayed users."""
        self.probability: torch.Tensor | None = None
        """``[T + 1, B, C]`` float64 presence probabilities of the replayed slots, or None."""
        if probability is not None:
            prob = probability.to(device=device, dtype=torch.float64)
            if prob.dim() == 2:
                prob = prob.unsqueeze(1).expand(-1, batch_size, -1)
            if prob.shape != (draws.shape[0] + 1, batch_size, c):
                raise ValueError(
                    f"replayed probabilities must be [{draws.shape[0] + 1}, {c}] or "
                    f"[{draws.shape[0] + 1}, {batch_size}, {c}] (one slot more than the "
                    f"draws), got {list(probability.shape)}"
                )
            self.probability = prob.contiguous()
        self._rows = torch.arange(batch_size, device=device)

    def users(self, slot: torch.Tensor, active: torch.Tensor | None) -> torch.Tensor:
        """``[B, C]`` users of the coming slot ``slot`` (``[B]``) of every copy.

        Args:
            slot: ``[B]`` slots.
            active: ``[B]`` bool rows that take the slot; the others read slot 0 (ignored by
                the caller, and never past the end of the sequence).

        Raises:
            RuntimeError: If a slot lies past the replayed draws.
        """
        slot = slot if active is None else torch.where(active, slot, 0)
        if (slot >= self.draws.shape[0]).any():
            raise RuntimeError("replayed user draws exhausted: give at least episode_length slots")
        return self.draws[slot, self._rows]

    def presence(self, slot: torch.Tensor) -> torch.Tensor | None:
        """``[B, C]`` float64 presence probability of slot ``slot`` (``[B]``), or None if unknown.

        Slots past the sequence read its last probabilities.
        """
        if self.probability is None:
            return None
        last = self.probability.shape[0] - 1
        return self.probability[slot.clamp(max=last), self._rows]
