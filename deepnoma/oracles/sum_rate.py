"""The building block of every oracle: the expected sum-rate of UAVs parked at given cells.

``sum_rate_moments`` / ``expected_sum_rate`` give the expected centralized reward (eq. 7, users
joining their nearest UAV by eq. 9, or fixed user sets through ``owner``) of UAVs parked at given
cells, estimated by Monte Carlo over common random user draws (``draw_user_sequence``). Every
reward goes through ``deepnoma.physics``: eq. (9) from the scenario's ``physics.GainPath`` (the
rule the simulator steps on), eq. (7) from ``physics.central_served``; nothing here re-derives a
gain, a rate or which rule applies.

The static oracle, the optimization baseline and value iteration all build on this module, and
it imports none of them.
"""

from __future__ import annotations

import torch

from deepnoma import physics
from deepnoma.config.schema import Config, ScenarioConfig
from deepnoma.envs.replay import draw_user_sequence
from deepnoma.envs.simulator import NomaSimulator
from deepnoma.errors import ConfigError

__all__ = [
    "DEFAULT_CHUNK_ELEMENTS",
    "SimOrScenario",
    "as_simulator",
    "central_rewards",
    "check_draws",
    "default_draws",
    "exactness_problems",
    "expected_sum_rate",
    "require_exact",
    "sum_rate_moments",
]

SimOrScenario = NomaSimulator | ScenarioConfig | Config
"""A simulator, a scenario or a whole config: what the oracles accept."""

DEFAULT_CHUNK_ELEMENTS = 2**19
"""Placements x draws x N x C evaluated per ``central_rewards`` call."""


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


def exactness_problems(sim_or_scenario: SimOrScenario) -> list[str]:
    """Why the oracles are not exact for a scenario (empty when they are).

    The oracles (``oracle_static``, ``oracle_vi``, the ``optimization`` baseline) take the
    expectation of the reward over i.i.d. user draws with fixed probabilities and a
    deterministic mean channel. Users that move or whose presence varies from slot to slot
    break the first; small-scale fading the second (its random gains are not in the tables).

    Args:
        sim_or_scenario: The scenario or its simulator.

    Returns:
        One message per reason, naming the model.
    """
    sim = as_simulator(sim_or_scenario)
    scenario = sim.scenario
    problems = []
    if not scenario.users.is_static:
        problems.append(
            f"scenario.users.model={scenario.users.model!r} changes the users from slot to slot"
        )
    if not sim.path.rule.deterministic:
        problems.append(f"scenario.channel.fading={scenario.channel.fading!r} makes gains random")
    return problems


def require_exact(sim_or_scenario: SimOrScenario, what: str) -> None:
    """Refuse a scenario for which the oracle ``what`` would not be exact.

    Raises:
        ConfigError: Naming the models that break exactness and the labelled alternative.
    """
    problems = exactness_problems(sim_or_scenario)
    if problems:
        raise ConfigError(
            f"{what} is exact only for static users and a channel without fading, and "
            f"{'; '.join(problems)}: use oracles.per_slot_bound for a labelled upper bound"
        )


def _path64(sim: NomaSimulator) -> physics.GainPath:
    """The simulator's gain path (``physics.GainPath``) with float64 gains."""
    return sim.path.with_dtype(torch.float64)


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


def check_draws(sim: NomaSimulator, draws: torch.Tensor) -> torch.Tensor:
    """Common user draws checked against the simulator: ``[M, C]`` bool on its device.

    Args:
        sim: The simulator (its user cells and device).
        draws: ``[M, C]`` user presence, any dtype convertible to bool.

    Raises:
        ValueError: Unless ``draws`` is ``[M, C]`` with ``M >= 1`` and ``C`` the user cells.
    """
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
    path: physics.GainPath | None = None,
) -> torch.Tensor:
    """Centralized reward (eq. 7) of every placement under every draw, in one call.

    No chunking: the rewards are made from ``[P, M, C]`` intermediates. Use ``sum_rate_moments``
    for large inputs. Eq. (9) comes from the scenario's gain path (``physics.GainPath``: the
    association keys when the mean gain falls with distance, the mean gains otherwise), once
    per placement, broadcast over the draws (``physics.central_served``).

    Args:
        sim: The simulator (its gain path and user cells).
        index: ``[P, N]`` 0-based flat UAV cells.
        draws: ``[M, C]`` bool user presence.
        owner: ``[C]`` UAV assigned to each user cell (fixed sets, eqs. 15-16, through
            ``physics.fixed_association_keys``); None for the real association of eq. 9.
        path: The float64 gain path; the simulator's when None.

    Returns:
        ``[P, M]`` float64 rewards: the sum-rate, or ``collision_penalty`` when UAVs share a cell.

    Raises:
        ConfigError: Under fading (its random gains are not in the tables), see
            ``require_exact``; any user model is fine, since the draws are given.
    """
    path = _path64(sim) if path is None else path
    if not path.rule.deterministic:
        require_exact(sim, "central_rewards")
    p, m = index.shape[0], draws.shape[0]
    if owner is None:
        nearest, gain = path.association(index)  # [P, C]
    else:
        nearest, gain = path.fixed_association(index, owner.to(sim.device))
    central = physics.central_served(
        nearest.unsqueeze(1), gain.unsqueeze(1), draws, index.unsqueeze(1), sim.params
    )
    return central.expand(p, m)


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

    Raises:
        ConfigError: For moving or time-varying users or fading (``require_exact``).
    """
    sim = as_simulator(sim_or_scenario)
    require_exact(sim, "the expected sum-rate of fixed placements")
    index = _check_index(sim, index)
    draws = default_draws(sim, n_draws, seed) if draws is None else check_draws(sim, draws)
    lead = index.shape[:-1]
    flat = index.reshape(-1, sim.n_uavs)
    n_p, (m, c) = flat.shape[0], draws.shape
    path = _path64(sim)
    per = max(1, sim.n_uavs * c)
    m_chunk = max(1, min(m, chunk_elements // per))
    p_chunk = max(1, chunk_elements // (per * m_chunk))
    s1 = torch.zeros(n_p, dtype=torch.float64, device=sim.device)
    s2 = torch.zeros_like(s1)
    for p0 in range(0, n_p, p_chunk):
        rows = flat[p0 : p0 + p_chunk]
        for m0 in range(0, m, m_chunk):
            r = central_rewards(sim, rows, draws[m0 : m0 + m_chunk], owner, path)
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
