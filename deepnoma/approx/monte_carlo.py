"""Monte Carlo targets for prediction where the joint MDP does not fit memory, with intervals.

Beyond the presets whose joint MDP is exact (``deepnoma.oracles.policy_evaluation``), the value
error of a prediction learner, ``VE(w) = sum_s mu(s) (v_pi(s) - v_hat(s, w))^2``, is estimated
from simulation alone, and always labelled so (``LABEL``):

1. **States from mu.** ``M`` independent training episodes of the behaviour policy (the
   target on-policy) start from the scenario's start distribution, in a simulator of their
   own; episode ``m`` stops at a step ``t_m`` drawn uniformly from ``0 .. L - 1``
   (``L = episode_length``) and gives its state ``S_m``. The ``S_m`` are independent draws
   from the episodic on-policy distribution ``mu = (1/L) sum_t d_t`` the learners' data follow
   (Sutton & Barto 9.2).
2. **Labels.** From each ``S_m``, ``R`` independent rollouts of the target policy for ``H``
   slots give the discounted returns ``G_mr = sum_{h<H} gamma^h R_{h+1}`` in a second
   simulator (the copies are placed at ``S_m`` by ``NomaSimulator.index``, and the episode
   truncation is ignored: ``v_pi`` is the continuing task's value). ``H`` is the least
   horizon with ``gamma^H r_max / (1 - gamma) <= tolerance``, ``r_max`` a bound on every
   slot's reward (``physics.central_reward_bound``), so the labels' truncation bias
   ``|E G_mr - v_pi(S_m)|`` is at most ``tolerance`` (``MonteCarloLabels.truncation``).
3. **The estimate.** With ``Gbar_m`` and ``s_m^2`` the mean and sample variance of state m's
   returns, ``e_m = (Gbar_m - v_hat(S_m))^2 - s_m^2 / R`` is unbiased for
   ``(v_H(S_m) - v_hat(S_m))^2`` (the rollouts' own variance removed), so their mean is an
   unbiased estimate of VE against the truncated values ``v_H``; its 95% interval is the
   Student-t interval over the ``M`` independent ``e_m`` (the central limit theorem).

The estimate draws from nothing but its own streams: the two simulators and a
``torch.Generator`` for the policies' exploration, all seeded from ``seed``, so it is
reproducible bit for bit and never moves a learner's or an env's random state. The labels do
not depend on the weights: they are computed once per process and cached by content (the
scenario, the policies' digests, the discount and the settings), and each evaluation of a
learner then costs ``M`` values of ``v_hat``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from deepnoma import physics, stats
from deepnoma.approx.cache import cached, content_digest, scenario_key
from deepnoma.approx.targets import StepPolicy
from deepnoma.config.schema import ScenarioConfig
from deepnoma.envs.simulator import NomaSimulator
from deepnoma.policies import explore_or_exploit

__all__ = [
    "LABEL",
    "MonteCarloLabels",
    "MonteCarloValueError",
    "horizon",
    "monte_carlo_labels",
    "monte_carlo_value_error",
    "reward_bound",
    "value_error_difference",
]

LABEL = "VE (Monte Carlo, 95% CI)"
"""How a Monte Carlo value error is named wherever it is shown (never beside exact values)."""

F64 = torch.float64


def reward_bound(scenario: ScenarioConfig) -> float:
    """A bound on ``|R|`` of every slot of ``scenario`` (``physics.central_reward_bound``)."""
    grid = scenario.grid
    n_user_cells = int((scenario.probability_map(torch.float64) > 0).sum())
    max_d2 = (grid.nx - 1) ** 2 + (grid.ny - 1) ** 2
    return physics.central_reward_bound(scenario.channel, scenario.n_uavs, n_user_cells, max_d2)


def horizon(gamma: float, r_max: float, tolerance: float) -> int:
    """The least ``H >= 1`` with ``gamma^H r_max / (1 - gamma) <= tolerance``.

    Args:
        gamma: Discount in ``[0, 1)``.
        r_max: A bound on every reward's magnitude (> 0).
        tolerance: The largest truncation bias of a label (> 0).
    """
    if gamma == 0.0:
        return 1
    tail = r_max / (1.0 - gamma)
    h = max(1, math.ceil(math.log(tolerance / tail) / math.log(gamma)))
    while gamma**h * tail > tolerance:  # the logarithms' rounding
        h += 1
    return h


@dataclass(frozen=True)
class MonteCarloLabels:
    """Sampled states of ``mu`` and the Monte Carlo values of the target there.

    Attributes:
        cells: ``[M, N]`` int64 the sampled states' 0-based flat cells.
        steps: ``[M]`` int64 the episode step each state was taken at.
        mean: ``[M]`` float64 the mean of each state's ``R`` truncated discounted returns.
        variance: ``[M]`` float64 their sample variance (``R - 1`` degrees of freedom).
        n_rollouts: R.
        horizon: H, the slots of each rollout.
        truncation: ``gamma^H r_max / (1 - gamma)``: the bound on each label's truncation
            bias (at most the requested tolerance).
        reward_bound: ``r_max``.
        seed: The seed of every stream the labels were drawn from.
        key: The cache key.
    """

    cells: torch.Tensor
    steps: torch.Tensor
    mean: torch.Tensor
    variance: torch.Tensor
    n_rollouts: int
    horizon: int
    truncation: float
    reward_bound: float
    seed: int
    key: str

    @property
    def n_states(self) -> int:
        """M."""
        return int(self.cells.shape[0])

    def describe(self) -> dict[str, float | int | str]:
        """The settings in a JSON-able dict (a run's ``reference``)."""
        return {
            "label": LABEL,
            "states": self.n_states,
            "rollouts": self.n_rollouts,
            "horizon": self.horizon,
            "truncation_bias_bound": self.truncation,
            "reward_bound": self.reward_bound,
            "seed": self.seed,
        }


def _seeds(seed: int, n: int) -> list[int]:
    """``n`` independent 63-bit seeds derived from ``seed`` (the labels' streams)."""
    words = np.random.SeedSequence([int(seed), 26]).generate_state(n, dtype=np.uint64)
    return [int(w) >> 1 for w in words]


def _act(policy: StepPolicy, sim: NomaSimulator, generator: torch.Generator) -> torch.Tensor:
    """The policy's epsilon-greedy moves ``[B, N]`` in every copy of ``sim``."""
    mask = sim.action_mask()
    greedy = policy.greedy(sim.index, mask)
    uniform = torch.rand(mask.shape[:-1].numel(), generator=generator)
    coin = torch.rand(mask.shape[:-2], generator=generator)
    return explore_or_exploit(mask, greedy, uniform, coin, policy.epsilon, False)


def sample_states(
    scenario: ScenarioConfig, behaviour: StepPolicy, n_states: int, seed: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """``M`` independent states of the behaviour's episodic distribution ``mu``.

    Returns:
        ``cells [M, N]`` int64 and the episode step ``[M]`` each was taken at.
    """
    sim_seed, draw_seed = _seeds(seed, 4)[:2]
    generator = torch.Generator().manual_seed(draw_seed)
    steps = torch.randint(scenario.episode_length, (n_states,), generator=generator)
    sim = NomaSimulator(scenario, batch_size=n_states, seed=sim_seed)  # reset: the start
    cells = sim.index.clone()
    for t in range(int(steps.max()) + 1):
        here = steps == t
        cells[here] = sim.index[here]
        if t < int(steps.max()):
            sim.step(_act(behaviour, sim, generator))
    return cells, steps


def rollout_returns(
    scenario: ScenarioConfig,
    target: StepPolicy,
    cells: torch.Tensor,
    gamma: float,
    n_rollouts: int,
    n_slots: int,
    seed: int,
) -> torch.Tensor:
    """``[M, R]`` float64 discounted returns of ``n_slots`` slots of the target from ``cells``."""
    sim_seed, draw_seed = _seeds(seed, 4)[2:]
    generator = torch.Generator().manual_seed(draw_seed)
    m = cells.shape[0]
    sim = NomaSimulator(scenario, batch_size=m * n_rollouts, seed=sim_seed, dtype=F64)
    sim.index = cells.repeat_interleave(n_rollouts, dim=0)
    sim.slot = torch.zeros_like(sim.slot)
    returns = torch.zeros(m * n_rollouts, dtype=F64)
    discount = 1.0
    for _ in range(n_slots):
        outcome = sim.step(_act(target, sim, generator))
        returns += discount * outcome.rewards.central.to(F64)
        discount *= gamma
    return returns.view(m, n_rollouts)


def monte_carlo_labels(
    scenario: ScenarioConfig,
    target: StepPolicy,
    behaviour: StepPolicy | None,
    gamma: float,
    n_states: int,
    n_rollouts: int,
    tolerance: float,
    seed: int,
) -> MonteCarloLabels:
    """States of ``mu`` and the target's Monte Carlo values there, cached by content.

    Args:
        scenario: The scenario (any size: nothing is tabulated over its joint states).
        target: The policy whose values are estimated.
        behaviour: The policy whose episodes give the states (None: the target).
        gamma: Discount in ``[0, 1)``.
        n_states: M (>= 2).
        n_rollouts: R (>= 2).
        tolerance: The largest truncation bias of a label (> 0): fixes the horizon.
        seed: The seed of the labels' own streams.

    Raises:
        ValueError: For ``n_states`` or ``n_rollouts`` below 2 or a tolerance <= 0.
    """
    if n_states < 2 or n_rollouts < 2:
        raise ValueError(f"need >= 2 states and rollouts, got {n_states} and {n_rollouts}")
    if not tolerance > 0:
        raise ValueError(f"tolerance must be > 0, got {tolerance}")
    acting = target if behaviour is None else behaviour
    key = content_digest(
        scenario_key(scenario),
        target.digest,
        acting.digest,
        gamma,
        n_states,
        n_rollouts,
        tolerance,
        seed,
    )

    def make() -> MonteCarloLabels:
        r_max = reward_bound(scenario)
        h = horizon(gamma, r_max, tolerance)
        cells, steps = sample_states(scenario, acting, n_states, seed)
        returns = rollout_returns(scenario, target, cells, gamma, n_rollouts, h, seed)
        return MonteCarloLabels(
            cells=cells,
            steps=steps,
            mean=returns.mean(-1),
            variance=returns.var(-1, correction=1),
            n_rollouts=n_rollouts,
            horizon=h,
            truncation=gamma**h * r_max / (1.0 - gamma),
            reward_bound=r_max,
            seed=seed,
            key=key,
        )

    return cached("monte_carlo", key, make)


@dataclass(frozen=True)
class MonteCarloValueError:
    """A Monte Carlo estimate of VE and its 95% interval (``monte_carlo_value_error``).

    Attributes:
        estimate: The unbiased estimate (it may be slightly negative when VE is near 0).
        low: The interval's lower end.
        high: Its upper end.
        terms: ``[M]`` float64 the per-state terms ``e_m`` whose mean is the estimate.
    """

    estimate: float
    low: float
    high: float
    terms: torch.Tensor

    @property
    def half_width(self) -> float:
        """Half the interval's width."""
        return 0.5 * (self.high - self.low)


def _t_interval(terms: torch.Tensor, level: float) -> tuple[float, float, float]:
    """The mean of ``[M]`` independent terms and its Student-t interval ``(mean, low, high)``."""
    centre, half = stats.t_interval(terms.cpu().numpy(), level)
    assert half is not None  # M >= 2 (monte_carlo_labels)
    mean, spread = float(centre), float(half)
    return mean, mean - spread, mean + spread


def monte_carlo_value_error(
    labels: MonteCarloLabels, values: torch.Tensor, level: float = 0.95
) -> MonteCarloValueError:
    """VE of ``values`` against the labels, unbiased, with its Student-t interval over states.

    Args:
        labels: The states and their labels.
        values: ``[M]`` ``v_hat`` at ``labels.cells``.
        level: The interval's coverage.

    Raises:
        ValueError: If ``values`` is not ``[M]``.
    """
    v = values.to("cpu", F64)
    if v.shape != labels.mean.shape:
        raise ValueError(f"values must be [{labels.n_states}], got {list(v.shape)}")
    terms = (labels.mean - v).square() - labels.variance / labels.n_rollouts
    return MonteCarloValueError(*_t_interval(terms, level), terms)


def value_error_difference(
    labels: MonteCarloLabels, values: torch.Tensor, other: torch.Tensor, level: float = 0.95
) -> MonteCarloValueError:
    """``VE(values) - VE(other)`` on the same states and labels, with its paired interval.

    Per state ``(Gbar_m - v_m)^2 - (Gbar_m - u_m)^2``: the labels' noise variance cancels, so
    the difference of two value functions scored on one set of labels is resolved far more
    finely than either interval (its terms are independent over the states, as VE's are).

    Args:
        labels: The states and their labels.
        values: ``[M]`` the first values at ``labels.cells``.
        other: ``[M]`` the values compared with.
        level: The interval's coverage.
    """
    v, u = values.to("cpu", F64), other.to("cpu", F64)
    if v.shape != labels.mean.shape or u.shape != labels.mean.shape:
        raise ValueError(f"values must be [{labels.n_states}]")
    terms = (labels.mean - v).square() - (labels.mean - u).square()
    return MonteCarloValueError(*_t_interval(terms, level), terms)
