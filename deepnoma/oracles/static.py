"""The static oracle: the best fixed placement of the N UAVs under the real association.

``oracle_static`` maximizes the expected centralized reward (eq. 7, users joining their nearest
UAV by eq. 9) of UAVs parked at given cells, estimated by Monte Carlo over common random user
draws (``deepnoma.oracles.sum_rate``), over placements of N distinct cells: exhaustively when the
placements are few (N = 2 on the paper grid: 39,800 ordered pairs), else by local search with
random restarts, labelled "best known" rather than "optimal".

Placements are ordered: UAV ``i`` sits at ``index[i]``. The order matters, if only a little: a
user equidistant from two UAVs joins the one of lowest index (``physics.association_keys``), so
swapping two UAVs can change the sum-rate.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Literal

import torch

from deepnoma import grid as G
from deepnoma import physics
from deepnoma.envs.simulator import NomaSimulator
from deepnoma.oracles.optimization import optimization_placement
from deepnoma.oracles.sum_rate import (
    DEFAULT_CHUNK_ELEMENTS,
    SimOrScenario,
    as_simulator,
    check_draws,
    default_draws,
    expected_sum_rate,
    require_exact,
    sum_rate_moments,
)

__all__ = [
    "StaticPlacement",
    "distinct_placements",
    "n_placements",
    "oracle_static",
]


def n_placements(n_cells: int, n_uavs: int) -> int:
    """Number of ordered placements of ``n_uavs`` UAVs on distinct cells: ``G! / (G - N)!``."""
    return math.perm(n_cells, n_uavs)


def distinct_placements(
    n_cells: int, n_uavs: int, device: torch.device | str = "cpu", block: int = 2**20
) -> torch.Tensor:
    """All ordered placements on distinct cells, ``[G! / (G - N)!, N]`` int64 flat cells.

    In increasing joint index ``sum_i index_i * G^(N-1-i)`` (lexicographic in the UAV order), the
    order ``NomaSimulator.joint_index`` uses.

    Args:
        n_cells: Grid cells G.
        n_uavs: UAVs N.
        device: Device of the result.
        block: Joint indices decoded at a time (memory bound).
    """
    radix = torch.tensor([n_cells ** (n_uavs - 1 - i) for i in range(n_uavs)], device=device)
    out = []
    for j0 in range(0, n_cells**n_uavs, block):
        j = torch.arange(j0, min(j0 + block, n_cells**n_uavs), device=device)
        idx = (j.unsqueeze(-1) // radix) % n_cells
        out.append(idx[~physics.shared_cells(idx).any(-1)])
    return torch.cat(out) if out else torch.zeros(0, n_uavs, dtype=torch.long, device=device)


@dataclass(frozen=True)
class StaticPlacement:
    """The result of ``oracle_static``.

    Attributes:
        cells: ``[N, 2]`` int64 1-based cells, UAV i at ``cells[i]``.
        index: ``[N]`` int64 0-based flat cells.
        state_numbers: ``[N]`` int64 paper state numbers ``(x - 1) * Ny + y``.
        expected_sum_rate: Monte Carlo expected eq. (7) reward of the placement.
        std_error: Its Monte Carlo standard error.
        n_draws: Number of user draws M of the estimate.
        exact: True when every placement was evaluated (optimal for the M draws), False for
            local search ("best known").
        method: ``"exhaustive"`` or ``"local_search"``.
        n_evaluated: Placements evaluated (with repetitions in local search).
        seconds: Wall time of the search.
    """

    cells: torch.Tensor
    index: torch.Tensor
    state_numbers: torch.Tensor
    expected_sum_rate: float
    std_error: float
    n_draws: int
    exact: bool
    method: str
    n_evaluated: int
    seconds: float

    @property
    def label(self) -> str:
        """``"optimal"`` for an exhaustive search, else ``"best known"``."""
        return "optimal" if self.exact else "best known"


def _neighbour_cells(
    sim: NomaSimulator, cell: int, others: torch.Tensor, mode: str
) -> torch.Tensor:
    """Candidate cells of one UAV: all cells or the 4 neighbours, minus the other UAVs' cells."""
    if mode == "any":
        cand = torch.arange(sim.n_cells, device=sim.device)
    else:
        nxt, ok = G.move_tables(sim.nx, sim.ny, 4, sim.device)
        cand = nxt[cell][ok[cell]]
    return cand[~torch.isin(cand, others)]


def _local_search(
    sim: NomaSimulator,
    start: torch.Tensor,
    draws: torch.Tensor,
    mode: str,
    chunk_elements: int,
) -> tuple[torch.Tensor, float, int]:
    """Coordinate ascent from ``start [N]``: move one UAV at a time while the value improves."""
    cur = start.clone()
    val = float(expected_sum_rate(sim, cur, draws, chunk_elements=chunk_elements))
    n_eval, improved = 1, True
    while improved:
        improved = False
        for i in range(sim.n_uavs):
            others = torch.cat([cur[:i], cur[i + 1 :]])
            cand = _neighbour_cells(sim, int(cur[i]), others, mode)
            if cand.numel() == 0:
                continue
            trial = cur.expand(cand.shape[0], -1).clone()
            trial[:, i] = cand
            vals = expected_sum_rate(sim, trial, draws, chunk_elements=chunk_elements)
            n_eval += cand.shape[0]
            j = int(vals.argmax())
            if float(vals[j]) > val + 1e-12 * max(1.0, abs(val)):
                cur, val, improved = trial[j], float(vals[j]), True
    return cur, val, n_eval


def _search_starts(
    sim: NomaSimulator, n_restarts: int, seed: int, include_optimization: bool
) -> list[torch.Tensor]:
    starts: list[torch.Tensor] = []
    if include_optimization:
        try:
            opt = optimization_placement(sim.scenario).index.to(sim.device)
        except ValueError:
            opt = None
        if opt is not None and not bool(physics.shared_cells(opt).any()):
            starts.append(opt)
    gen = torch.Generator().manual_seed(seed)
    for _ in range(n_restarts):
        starts.append(torch.randperm(sim.n_cells, generator=gen)[: sim.n_uavs].to(sim.device))
    return starts


def oracle_static(
    sim_or_scenario: SimOrScenario,
    draws: torch.Tensor | None = None,
    *,
    n_draws: int = 1024,
    seed: int = 0,
    max_exhaustive: int = 10**6,
    n_restarts: int = 8,
    neighbourhood: Literal["any", "adjacent"] = "any",
    search_draws: int | None = None,
    chunk_elements: int = DEFAULT_CHUNK_ELEMENTS,
) -> StaticPlacement:
    """The placement of N distinct cells with the highest expected eq. (7) sum-rate.

    The UAVs stay put and users join their nearest UAV each slot (eq. 9); the expectation is the
    Monte Carlo mean over the common draws (``sum_rate_moments``), so "optimal" means optimal for
    those M draws (the sample-average problem).

    * Exhaustive when the ordered placements ``G! / (G - N)!`` number at most ``max_exhaustive``
      (N = 2 on the paper's 20x10 grid: 39,800). Ties go to the lowest joint index.
    * Otherwise local search: from the eq. (14) placement (``optimization_placement``, when the
      scenario has one cluster per UAV) and from ``n_restarts`` random placements (seeded by
      ``seed``), repeatedly move one UAV to the best cell of its neighbourhood (every free cell for
      ``"any"``, the 4 adjacent cells for ``"adjacent"``) while that strictly improves the value.
      The best local optimum is returned with ``exact=False`` ("best known", not "optimal").

    Args:
        sim_or_scenario: The scenario or its simulator.
        draws: ``[M, C]`` bool user draws; ``default_draws(n_draws, seed)`` when None.
        n_draws: M when ``draws`` is None.
        seed: Seed of the draws (when ``draws`` is None) and of the random restarts.
        max_exhaustive: Largest number of placements searched exhaustively.
        n_restarts: Random restarts of the local search.
        neighbourhood: Local-search move set, ``"any"`` or ``"adjacent"``.
        search_draws: Local search only: climb on the first ``search_draws`` draws (faster),
            then pick the best local optimum on all M draws. None: climb on all draws.
        chunk_elements: Memory bound, see ``sum_rate_moments``.

    Returns:
        A ``StaticPlacement``.

    Raises:
        ValueError: For an unknown ``neighbourhood``.
        ConfigError: For moving or time-varying users or fading, where no fixed placement's
            expectation is what the oracle computes (``require_exact``); see
            ``per_slot_bound`` for a labelled bound.
    """
    if neighbourhood not in ("any", "adjacent"):
        raise ValueError(f"neighbourhood must be 'any' or 'adjacent', got {neighbourhood!r}")
    t0 = time.perf_counter()
    sim = as_simulator(sim_or_scenario)
    require_exact(sim, "oracle_static")
    draws = default_draws(sim, n_draws, seed) if draws is None else check_draws(sim, draws)
    m = draws.shape[0]
    total = n_placements(sim.n_cells, sim.n_uavs)
    if total <= max_exhaustive:
        cand = distinct_placements(sim.n_cells, sim.n_uavs, sim.device)
        mean = expected_sum_rate(sim, cand, draws, chunk_elements=chunk_elements)
        best = cand[int(mean.argmax())]
        exact, method, n_eval = True, "exhaustive", cand.shape[0]
    else:
        climb = draws if search_draws is None else draws[: max(1, min(m, search_draws))]
        optima, n_eval = [], 0
        for start in _search_starts(sim, n_restarts, seed, include_optimization=True):
            idx, _, k = _local_search(sim, start, climb, neighbourhood, chunk_elements)
            optima.append(idx)
            n_eval += k
        optima_t = torch.stack(optima)
        final = expected_sum_rate(sim, optima_t, draws, chunk_elements=chunk_elements)
        best = optima_t[int(final.argmax())]
        exact, method = False, "local_search"
    mean_b, se_b = sum_rate_moments(sim, best, draws, chunk_elements=chunk_elements)
    cells = G.cell_from_index(best, sim.ny)
    return StaticPlacement(
        cells=cells,
        index=best,
        state_numbers=G.state_number(cells, sim.ny),
        expected_sum_rate=float(mean_b),
        std_error=float(se_b),
        n_draws=m,
        exact=exact,
        method=method,
        n_evaluated=n_eval,
        seconds=time.perf_counter() - t0,
    )
