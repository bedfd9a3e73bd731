"""The paper's conventional optimization baseline (section II-B-2, eqs. 10-16).

With the user clusters and their presence probability known in advance, one UAV is assigned to
each cluster, and each UAV's cell maximizes the expected gain it collects from its own cluster:

    max_{S_i in G}  sum_{k in K_i}  p_k / (c^2 * ((x_k - x_i)^2 + (y_k - y_i)^2) + H^2)   (eq. 14)

(``p_k / d_k^alpha`` for a path-loss exponent alpha, ``physics.expected_served_gain``). Eq. (14) is
the expectation (eqs. 12-13) of the gain inside the logarithm of eq. (10); the log being monotone,
the paper maximizes the expected gain instead of the expected rate.

The user sets then stay FIXED (eqs. 15-16): UAV i serves exactly the users of cluster i, even a
user nearer to the other UAV. ``optimization_sum_rate`` computes the per-slot sum-rate of that
scheme through ``physics.fixed_association_keys`` (``GainPath.fixed_association``) and
``physics.central_served``.

Assignment rule for N UAVs and K clusters: only K == N is defined (UAV i -> cluster i, in the
order of ``scenario.users.clusters``); any other K raises ``ValueError``, as does a scenario given
by a probability map rather than clusters. The paper gives no rule for K != N.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from deepnoma import grid as G
from deepnoma import physics
from deepnoma.config.schema import Config, ScenarioConfig
from deepnoma.envs.simulator import NomaSimulator
from deepnoma.oracles.sum_rate import (
    DEFAULT_CHUNK_ELEMENTS,
    SimOrScenario,
    as_simulator,
    central_rewards,
    default_draws,
    require_exact,
    sum_rate_moments,
)

__all__ = [
    "OptimizationPlacement",
    "cluster_owner",
    "optimization_expected_sum_rate",
    "optimization_placement",
    "optimization_sum_rate",
]


def _scenario(sim_or_scenario: SimOrScenario) -> ScenarioConfig:
    if isinstance(sim_or_scenario, NomaSimulator):
        return sim_or_scenario.scenario
    if isinstance(sim_or_scenario, Config):
        return sim_or_scenario.scenario
    if isinstance(sim_or_scenario, ScenarioConfig):
        return sim_or_scenario
    raise TypeError(
        f"expected a NomaSimulator, ScenarioConfig or Config, got {type(sim_or_scenario).__name__}"
    )


def _check_clusters(scenario: ScenarioConfig) -> None:
    k, n = len(scenario.users.clusters), scenario.n_uavs
    if k == 0:
        raise ValueError(
            "the optimization baseline (eq. 14) needs users.clusters; this scenario has none "
            "(a prob_map has no cluster sets K_i)"
        )
    if k != n:
        raise ValueError(
            f"the optimization baseline assigns one UAV per cluster (eqs. 15-16) and needs as "
            f"many clusters as UAVs; got {k} clusters for n_uavs={n}"
        )


@dataclass(frozen=True)
class OptimizationPlacement:
    """The eq. (14) solution: one cell per cluster, UAV i on cluster i.

    Attributes:
        cells: ``[N, 2]`` int64 1-based cells.
        index: ``[N]`` int64 0-based flat cells.
        state_numbers: ``[N]`` int64 paper state numbers (paper_2uav: 45 and 145).
        objective: ``[N]`` float64 eq. (14) value at the chosen cell of each cluster.
        objective_map: ``[N, Nx, Ny]`` float64 eq. (14) value of every cell for every cluster.
    """

    cells: torch.Tensor
    index: torch.Tensor
    state_numbers: torch.Tensor
    objective: torch.Tensor
    objective_map: torch.Tensor


def optimization_placement(
    sim_or_scenario: SimOrScenario, rtol: float = 1e-12
) -> OptimizationPlacement:
    """Solve eq. (14) exhaustively for each cluster (the paper: 200 cells per UAV).

    Ties (values within ``rtol`` of the maximum) go to the lowest state number.

    Args:
        sim_or_scenario: The scenario (or its simulator / config).
        rtol: Relative tolerance deciding ties.

    Returns:
        The ``OptimizationPlacement``; on paper_2uav cells (5, 5) and (15, 5).

    Raises:
        ValueError: If the scenario has no clusters, or not exactly one cluster per UAV.
        ConfigError: For moving or time-varying users or fading (``require_exact``).
    """
    scenario = _scenario(sim_or_scenario)
    require_exact(scenario, "the optimization baseline (eq. 14)")
    _check_clusters(scenario)
    nx, ny = scenario.grid.nx, scenario.grid.ny
    cells = G.grid_cells(nx, ny)
    maps, best = [], []
    for cl in scenario.users.clusters:
        xs = torch.arange(cl.x[0], cl.x[1] + 1)
        ys = torch.arange(cl.y[0], cl.y[1] + 1)
        users = torch.cartesian_prod(xs, ys)
        prob = torch.full((users.shape[0],), cl.p, dtype=torch.float64)
        value = physics.expected_served_gain(cells, users, prob, scenario.channel)  # [G]
        top = value.max()
        tied = value >= top - rtol * top.abs()
        best.append(int(torch.nonzero(tied)[0]))  # flat order == state-number order
        maps.append(value.view(nx, ny))
    index = torch.tensor(best, dtype=torch.long)
    objective_map = torch.stack(maps)
    out_cells = G.cell_from_index(index, ny)
    return OptimizationPlacement(
        cells=out_cells,
        index=index,
        state_numbers=G.state_number(out_cells, ny),
        objective=objective_map.view(len(best), -1)[torch.arange(len(best)), index],
        objective_map=objective_map,
    )


def cluster_owner(sim_or_scenario: SimOrScenario) -> torch.Tensor:
    """The fixed user sets of eqs. (15-16): the UAV serving each candidate user cell.

    Args:
        sim_or_scenario: The scenario or its simulator.

    Returns:
        ``[C]`` int64, ``owner[c] = i`` when candidate cell ``sim.user_cells[c]`` lies in cluster i.

    Raises:
        ValueError: If the scenario has no clusters, or not exactly one cluster per UAV.
    """
    sim = as_simulator(sim_or_scenario)
    _check_clusters(sim.scenario)
    uc = sim.user_cells
    owner = torch.full((uc.shape[0],), -1, dtype=torch.long, device=sim.device)
    for i, cl in enumerate(sim.scenario.users.clusters):
        inside = (
            (uc[:, 0] >= cl.x[0])
            & (uc[:, 0] <= cl.x[1])
            & (uc[:, 1] >= cl.y[0])
            & (uc[:, 1] <= cl.y[1])
        )
        owner[inside] = i
    if (owner < 0).any():  # cannot happen: candidate cells are exactly the cluster cells
        raise ValueError("a candidate user cell lies in no cluster")
    return owner


def optimization_sum_rate(
    sim_or_scenario: SimOrScenario,
    draws: torch.Tensor,
    placement: OptimizationPlacement | torch.Tensor | None = None,
) -> torch.Tensor:
    """Per-slot sum-rate of the optimization baseline under fixed user sets (eqs. 15-16).

    UAV i sits at its eq. (14) cell and serves exactly the users of cluster i present in the
    slot (``physics.fixed_association_keys``); the reward is eq. (7) through
    ``physics.central_served`` (so ``collision_penalty`` if two clusters had the same optimal
    cell).

    Args:
        sim_or_scenario: The scenario or its simulator.
        draws: ``[T, C]`` or ``[T, B, C]`` bool user draws (``draw_user_sequence``).
        placement: The UAV cells: an ``OptimizationPlacement``, ``[N]`` flat cells, or None for
            ``optimization_placement(scenario)``.

    Returns:
        ``[T]`` or ``[T, B]`` float64 sum-rate per slot.
    """
    sim = as_simulator(sim_or_scenario)
    c = sim.user_cells.shape[0]
    if draws.dim() not in (2, 3) or draws.shape[-1] != c:
        raise ValueError(f"user draws must be [T, {c}] or [T, B, {c}], got {list(draws.shape)}")
    index = _placement_index(sim, placement)
    flat = draws.to(device=sim.device, dtype=torch.bool).reshape(-1, c)
    rewards = central_rewards(sim, index.unsqueeze(0), flat, owner=cluster_owner(sim))
    return rewards[0].view(draws.shape[:-1])


def _placement_index(
    sim: NomaSimulator, placement: OptimizationPlacement | torch.Tensor | None
) -> torch.Tensor:
    if placement is None:
        placement = optimization_placement(sim.scenario)
    index = placement.index if isinstance(placement, OptimizationPlacement) else placement
    index = torch.as_tensor(index, dtype=torch.long, device=sim.device)
    if index.shape != (sim.n_uavs,):
        raise ValueError(f"placement must be [{sim.n_uavs}] flat cells, got {list(index.shape)}")
    return index


def optimization_expected_sum_rate(
    sim_or_scenario: SimOrScenario,
    draws: torch.Tensor | None = None,
    *,
    n_draws: int = 1024,
    seed: int = 0,
    placement: OptimizationPlacement | torch.Tensor | None = None,
    chunk_elements: int = DEFAULT_CHUNK_ELEMENTS,
) -> tuple[float, float]:
    """Monte Carlo expected sum-rate of the optimization baseline (fixed sets, eqs. 14-16).

    Args:
        sim_or_scenario: The scenario or its simulator.
        draws: ``[M, C]`` bool common user draws; ``default_draws(n_draws, seed)`` when None.
        n_draws: M when ``draws`` is None.
        seed: Seed of the draws when ``draws`` is None.
        placement: UAV cells, as in ``optimization_sum_rate``.
        chunk_elements: Memory bound, see ``sum_rate_moments``.

    Returns:
        ``(mean, std_error)`` of the per-slot eq. (7) reward.
    """
    sim = as_simulator(sim_or_scenario)
    draws = default_draws(sim, n_draws, seed) if draws is None else draws
    mean, se = sum_rate_moments(
        sim,
        _placement_index(sim, placement),
        draws,
        owner=cluster_owner(sim),
        chunk_elements=chunk_elements,
    )
    return float(mean), float(se)
