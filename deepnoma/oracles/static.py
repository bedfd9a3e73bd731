"""The static oracle: the best fixed placement of the N UAVs under the real association.

The building block of every oracle is ``sum_rate_moments`` / ``expected_sum_rate``: the expected
centralized reward (eq. 7, users joining their nearest UAV by eq. 9) of UAVs parked at given cells,
estimated by Monte Carlo over common random user draws (``draw_user_sequence``). Every reward goes
through ``deepnoma.physics.evaluate``; nothing here re-derives a gain or a rate.

``oracle_static`` then maximizes that expectation over placements of N distinct cells: exhaustively
when the placements are few (N = 2 on the paper grid: 39,800 ordered pairs), else by local search
with random restarts, labelled "best known" rather than "optimal".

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
from deepnoma.config.schema import Config, ScenarioConfig
from deepnoma.envs.simulator import NomaSimulator, draw_user_sequence

__all__ = [
    "DEFAULT_CHUNK_ELEMENTS",
    "SimOrScenario",
    "StaticPlacement",
    "as_simulator",
    "central_rewards",
    "default_draws",
    "distinct_placements",
    "expected_sum_rate",
    "n_placements",
    "oracle_static",
    "sum_rate_moments",
]

SimOrScenario = NomaSimulator | ScenarioConfig | Config
"""A simulator, a scenario or a whole config: what the oracles accept."""

DEFAULT_CHUNK_ELEMENTS = 2**19
"""Association keys (placements x draws x N x C) evaluated per ``physics.evaluate`` call."""


def as_simulator(sim_or_scenario: SimOrScenario) -> NomaSimulator:
    """The simulator of a scenario (a float64 one, batch 1), or the simulator itself.

    Args:
        sim_or_scenario: A ``NomaSimulator``, a ``ScenarioConfig`` or a ``Config``.

    Returns:
        A ``NomaSimulator``; only its static tables (cells, keys, user cells) are used.

    Raises:
        TypeError: For any other argument.
    """
    if isinstance(sim_or_scenario, NomaSimulator):
        return sim_or_scenario
    if isinstance(sim_or_scenario, Config):
        sim_or_scenario = sim_or_scenario.scenario
    if isinstance(sim_or_scenario, ScenarioConfig):
        return NomaSimulator(sim_or_scenario, batch_size=1, dtype=torch.float64)
    raise TypeError(
        f"expected a NomaSimulator, ScenarioConfig or Config, got {type(sim_or_scenario).__name__}"
    )


def _lut64(sim: NomaSimulator) -> torch.Tensor:
    """float64 gain table of the simulator's grid (``physics.gain_lut``)."""
    if sim.gain_lut.dtype == torch.float64:
        return sim.gain_lut
    max_d2 = (sim.nx - 1) ** 2 + (sim.ny - 1) ** 2
    return physics.gain_lut(max_d2, sim.params, torch.float64).to(sim.device)


def default_draws(
    sim_or_scenario: SimOrScenario, n_draws: int = 1024, seed: int = 0
) -> torch.Tensor:
    """``n_draws`` common random user draws, ``[M, C]`` bool (``draw_user_sequence``).

    Args:
        sim_or_scenario: The scenario (or its simulator).
        n_draws: Number of draws M.
        seed: Seed of the draw sequence.
    """
    if n_draws < 1:
        raise ValueError(f"n_draws must be >= 1, got {n_draws}")
    sim = as_simulator(sim_or_scenario)
    return draw_user_sequence(sim.scenario, n_draws, seed=seed, device=sim.device)


def _check_draws(sim: NomaSimulator, draws: torch.Tensor) -> torch.Tensor:
    c = sim.user_cells.shape[0]
    if draws.dim() != 2 or draws.shape[1] != c or draws.shape[0] < 1:
        raise ValueError(f"user draws must be [M, {c}] with M >= 1, got {list(draws.shape)}")
    return draws.to(device=sim.device, dtype=torch.bool)


def _check_index(sim: NomaSimulator, index: torch.Tensor) -> torch.Tensor:
    index = torch.as_tensor(index, device=sim.device)
    if index.dim() < 1 or index.shape[-1] != sim.n_uavs:
        raise ValueError(f"index must be [..., {sim.n_uavs}] flat cells, got {list(index.shape)}")
    if index.dtype.is_floating_point or index.dtype == torch.bool:
        raise ValueError(f"index must hold integer flat cells, got dtype {index.dtype}")
    index = index.long()
    if index.numel() and ((index < 0).any() or (index >= sim.n_cells).any()):
        raise ValueError(f"flat cells must lie in 0..{sim.n_cells - 1}")
    return index


def central_rewards(
    sim: NomaSimulator,
    index: torch.Tensor,
    draws: torch.Tensor,
    owner: torch.Tensor | None = None,
    lut: torch.Tensor | None = None,
) -> torch.Tensor:
    """Centralized reward (eq. 7) of every placement under every draw, in one ``evaluate`` call.

    No chunking: the keys tensor is ``[P, M, N, C]`` (an expanded view; ``evaluate`` materializes
    ``[P, M, C]`` intermediates). Use ``sum_rate_moments`` for large inputs.

    Args:
        sim: The simulator (its key table and user cells).
        index: ``[P, N]`` 0-based flat UAV cells.
        draws: ``[M, C]`` bool user presence.
        owner: ``[C]`` UAV assigned to each user cell (fixed sets, eqs. 15-16, through
            ``physics.fixed_association_keys``); None for the real association of eq. 9.
        lut: float64 gain table; the simulator's grid table when None.

    Returns:
        ``[P, M]`` float64 rewards: the sum-rate, or ``collision_penalty`` when UAVs share a cell.
    """
    lut = _lut64(sim) if lut is None else lut
    p, n = index.shape
    m, c = draws.shape
    if owner is None:
        keys = sim.keys_at(index)  # [P, N, C]
    else:
        d2 = physics.squared_cell_distance(sim.cells[index], sim.user_cells)
        keys = physics.fixed_association_keys(d2, owner.to(sim.device))
    # UAV axis outermost in memory: the min over UAVs in `evaluate` is then fastest.
    keys = keys.transpose(0, 1).unsqueeze(2).expand(n, p, m, c).permute(1, 2, 0, 3)
    out = physics.evaluate(keys, draws, index.unsqueeze(1), lut, sim.params)
    return out.central.expand(p, m)


def sum_rate_moments(
    sim_or_scenario: SimOrScenario,
    index: torch.Tensor,
    draws: torch.Tensor | None = None,
    *,
    n_draws: int = 1024,
    seed: int = 0,
    owner: torch.Tensor | None = None,
    chunk_elements: int = DEFAULT_CHUNK_ELEMENTS,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Monte Carlo mean and standard error of the centralized reward (eq. 7) of placements.

    The expectation is over the user presence (each candidate cell independently, eq. 11),
    estimated on common random draws: every placement sees the same ``M`` draws, so differences
    between placements are much more precise than the standard error of each.

    Args:
        sim_or_scenario: The scenario or its simulator.
        index: ``[..., N]`` 0-based flat UAV cells (``grid.index_of_cell``).
        draws: ``[M, C]`` bool user draws; ``default_draws(n_draws, seed)`` when None.
        n_draws: M when ``draws`` is None.
        seed: Seed of the draws when ``draws`` is None.
        owner: ``[C]`` fixed serving UAV of each user cell (eqs. 15-16); None for eq. 9.
        chunk_elements: Bound on ``placements x draws x N x C`` per ``evaluate`` call; peak
            memory is a few tens of bytes per element (2**19, the default, is fastest on CPU).

    Returns:
        ``(mean, std_error)``, both ``[...]`` float64; ``std_error`` is ``s / sqrt(M)`` with the
        unbiased sample deviation ``s`` (0 when M = 1).
    """
    sim = as_simulator(sim_or_scenario)
    index = _check_index(sim, index)
    draws = default_draws(sim, n_draws, seed) if draws is None else _check_draws(sim, draws)
    lead = index.shape[:-1]
    flat = index.reshape(-1, sim.n_uavs)
    n_p, (m, c) = flat.shape[0], draws.shape
    lut = _lut64(sim)
    per = max(1, sim.n_uavs * c)
    m_chunk = max(1, min(m, chunk_elements // per))
    p_chunk = max(1, chunk_elements // (per * m_chunk))
    s1 = torch.zeros(n_p, dtype=torch.float64, device=sim.device)
    s2 = torch.zeros_like(s1)
    for p0 in range(0, n_p, p_chunk):
        rows = flat[p0 : p0 + p_chunk]
        for m0 in range(0, m, m_chunk):
            r = central_rewards(sim, rows, draws[m0 : m0 + m_chunk], owner, lut)
            s1[p0 : p0 + p_chunk] += r.sum(1)
            s2[p0 : p0 + p_chunk] += r.square().sum(1)
    mean = s1 / m
    if m > 1:
        var = ((s2 - s1 * mean) / (m - 1)).clamp(min=0.0)
        se = (var / m).sqrt()
    else:
        se = torch.zeros_like(mean)
    return mean.view(lead), se.view(lead)


def expected_sum_rate(
    sim_or_scenario: SimOrScenario,
    index: torch.Tensor,
    draws: torch.Tensor | None = None,
    *,
    n_draws: int = 1024,
    seed: int = 0,
    owner: torch.Tensor | None = None,
    chunk_elements: int = DEFAULT_CHUNK_ELEMENTS,
) -> torch.Tensor:
    """Expected centralized reward (eq. 7) of UAVs parked at ``index``: ``[...]`` float64.

    The Monte Carlo mean of ``sum_rate_moments`` (same arguments): the sum-rate averaged over the
    user draws, or exactly ``collision_penalty`` for placements with a shared cell.

    Args:
        sim_or_scenario: The scenario or its simulator.
        index: ``[..., N]`` 0-based flat UAV cells.
        draws: ``[M, C]`` bool user draws; ``default_draws(n_draws, seed)`` when None.
        n_draws: M when ``draws`` is None.
        seed: Seed of the draws when ``draws`` is None.
        owner: ``[C]`` fixed serving UAV of each user cell (eqs. 15-16); None for eq. 9.
        chunk_elements: Memory bound, see ``sum_rate_moments``.

    Returns:
        ``[...]`` float64 expected reward.
    """
    mean, _ = sum_rate_moments(
        sim_or_scenario,
        index,
        draws,
        n_draws=n_draws,
        seed=seed,
        owner=owner,
        chunk_elements=chunk_elements,
    )
    return mean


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
        from deepnoma.oracles.optimization import optimization_placement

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
    """
    if neighbourhood not in ("any", "adjacent"):
        raise ValueError(f"neighbourhood must be 'any' or 'adjacent', got {neighbourhood!r}")
    t0 = time.perf_counter()
    sim = as_simulator(sim_or_scenario)
    draws = default_draws(sim, n_draws, seed) if draws is None else _check_draws(sim, draws)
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
