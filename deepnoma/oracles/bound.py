"""A labelled upper bound for scenarios where the oracles are not exact (moving or varying users).

``per_slot_bound`` places the UAVs, in every slot separately, where they would serve that slot's
users best, ignoring how the UAVs got there (no movement limit) and how the users move on. Two
values per slot come out of one exhaustive evaluation of every placement on the common draws:

* ``per_draw``: the mean over draws of the best placement for each draw. Every policy's reward
  in a slot is at most the best placement's for the users it meets, so this bounds every policy
  from above, including ones that observe the demand.
* ``per_slot``: the best single placement for the slot, averaged over the draws. It bounds the
  expected reward of every policy whose cells do not depend on the user draws (policies that
  see only the UAV positions, as every learner without a demand observation).

Neither is attainable in general: they are references, never "optimal". Rewards come from
``central_rewards`` (``deepnoma.physics``); fading is refused (its random gains are not in the
tables).

``even_split_bound`` is the cheap fallback for grids too large to search: every present user
served at the largest mean gain (directly below a UAV) and the users split as evenly as
possible over the N UAVs, which maximizes ``sum_i log2(1 + snr * g_max * n_i)`` (concave in
the counts ``n_i``). Looser, but it bounds every policy at a cost linear in the draws.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from deepnoma import grid as G
from deepnoma import physics
from deepnoma.errors import ConfigError
from deepnoma.oracles.static import distinct_placements, n_placements
from deepnoma.oracles.sum_rate import (
    DEFAULT_CHUNK_ELEMENTS,
    SimOrScenario,
    as_simulator,
    central_rewards,
)

__all__ = [
    "BOUND_LABEL",
    "EVEN_SPLIT_LABEL",
    "PerSlotBound",
    "even_split_bound",
    "per_slot_bound",
]

BOUND_LABEL = "upper bound: per-slot best placement of the current users, ignoring movement"
"""How reports name ``per_slot_bound`` (a bound, not an attainable optimum)."""

EVEN_SPLIT_LABEL = (
    "upper bound (loose): every present user directly below a UAV, users split evenly"
)
"""How reports name ``even_split_bound``."""


@dataclass(frozen=True)
class PerSlotBound:
    """The result of ``per_slot_bound``.

    Attributes:
        per_draw: ``[R, T]`` float64 best-placement reward of every draw and slot (bounds every
            policy).
        per_slot: ``[T]`` float64 best single placement's mean reward of every slot (bounds
            positions-only policies).
        cells: ``[T, N, 2]`` int64 1-based best single placement of every slot.
        n_placements: Placements evaluated per slot.
        label: ``BOUND_LABEL``.
    """

    per_draw: torch.Tensor
    per_slot: torch.Tensor
    cells: torch.Tensor
    n_placements: int
    label: str = BOUND_LABEL

    def steady_state(self, steady_slots: int, every_policy: bool = True) -> float:
        """Mean bound over the last ``steady_slots`` slots (``per_draw`` or ``per_slot``)."""
        per_slot = self.per_draw.mean(0) if every_policy else self.per_slot
        return float(per_slot[-steady_slots:].mean())


def per_slot_bound(
    sim_or_scenario: SimOrScenario,
    draws: torch.Tensor,
    *,
    max_elements: int = 2**30,
    chunk_elements: int = DEFAULT_CHUNK_ELEMENTS,
) -> PerSlotBound:
    """Upper bounds on the per-slot reward of any policy, from every placement on ``draws``.

    Args:
        sim_or_scenario: The scenario or its simulator (any user model, no fading).
        draws: ``[T, R, C]`` bool common user draws (``test_scenario.common_draws``).
        max_elements: Refuse when placements x T x R x N x C exceeds this (the work).
        chunk_elements: Memory bound per ``central_rewards`` call.

    Returns:
        The ``PerSlotBound``.

    Raises:
        ConfigError: Under fading, or when the exhaustive evaluation is larger than
            ``max_elements`` (use fewer draws or slots).
        ValueError: If ``draws`` is not ``[T, R, C]``.
    """
    sim = as_simulator(sim_or_scenario)
    if not sim.path.rule.deterministic:
        raise ConfigError(
            f"per_slot_bound uses the mean channel; scenario.channel.fading="
            f"{sim.params.fading!r} makes gains random and the bound would not hold"
        )
    c = sim.user_cells.shape[0]
    if draws.dim() != 3 or draws.shape[-1] != c:
        raise ValueError(f"user draws must be [T, R, {c}], got {list(draws.shape)}")
    t, r, _ = draws.shape
    total = n_placements(sim.n_cells, sim.n_uavs)
    work = total * t * r * sim.n_uavs * c
    if total * sim.n_uavs * c > max_elements:
        raise ConfigError(
            f"per_slot_bound would search {total:.3g} placements of {sim.n_uavs} UAVs on "
            f"{sim.n_cells} cells: too many for an exhaustive bound; use even_split_bound"
        )
    if work > max_elements:
        raise ConfigError(
            f"per_slot_bound would evaluate {total} placements x {t} slots x {r} draws x "
            f"{sim.n_uavs} UAVs x {c} cells = {work:.3g} elements, above max_elements="
            f"{max_elements:.3g}: use fewer draws or slots, or raise max_elements"
        )
    cand = distinct_placements(sim.n_cells, sim.n_uavs, sim.device)
    draws = draws.to(device=sim.device, dtype=torch.bool)
    p_chunk = max(1, chunk_elements // max(1, r * sim.n_uavs * c))
    per_draw = torch.full((t, r), float("-inf"), dtype=torch.float64, device=sim.device)
    per_slot = torch.full((t,), float("-inf"), dtype=torch.float64, device=sim.device)
    best = torch.zeros(t, dtype=torch.long, device=sim.device)
    for slot in range(t):
        for p0 in range(0, cand.shape[0], p_chunk):
            rew = central_rewards(sim, cand[p0 : p0 + p_chunk], draws[slot])  # [P, R]
            per_draw[slot] = torch.maximum(per_draw[slot], rew.amax(0))
            mean = rew.mean(1)
            j = int(mean.argmax())
            if float(mean[j]) > float(per_slot[slot]):  # ties keep the lowest joint index
                per_slot[slot], best[slot] = mean[j], p0 + j
    cells = G.cell_from_index(cand[best], sim.ny)
    return PerSlotBound(per_draw.T.contiguous(), per_slot, cells, int(cand.shape[0]))


def even_split_bound(sim_or_scenario: SimOrScenario, draws: torch.Tensor) -> torch.Tensor:
    """A loose upper bound on every policy's reward per draw and slot: ``[R, T]`` float64.

    With ``K`` users present, ``sum_i log2(1 + snr * g_max * n_i)`` over the most even split
    ``n_i`` of ``K`` over the N UAVs, ``g_max`` the largest mean gain on the grid (the gain of
    a user directly below a UAV when the gain falls with distance). Any placement's sum-rate is
    at most this (each served gain is at most ``g_max``, and the sum of logs of a fixed total is
    largest when the total is split evenly); a collision's penalty is not above 0.

    Args:
        sim_or_scenario: The scenario or its simulator (any user model, no fading).
        draws: ``[T, R, C]`` bool common user draws.

    Raises:
        ConfigError: Under fading, where a drawn gain may exceed ``g_max``.
    """
    sim = as_simulator(sim_or_scenario)
    if not sim.path.rule.deterministic:
        raise ConfigError(
            f"even_split_bound uses the largest mean gain; scenario.channel.fading="
            f"{sim.params.fading!r} may exceed it and the bound would not hold"
        )
    k = draws.to(torch.long).sum(-1)  # [T, R]
    rate = physics.even_split_sum_rate(k, sim.n_uavs, sim.path.peak_gain(), sim.params)
    return rate.T.contiguous()
