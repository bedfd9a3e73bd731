"""Exact policy evaluation on the joint MDP: ``v_pi``, ``q_pi`` and ``mu`` of any policy.

What Sutton & Barto's chapters 9-11 measure an approximation against, for the NOMA world. The
joint MDP is the one ``oracle_vi`` solves (``deepnoma.oracles.value_iteration``): deterministic
joint moves ``next_state [S, A^N]``, the joint actions ``allowed [S, A^N]`` (every UAV stays on
the grid) and the expected reward ``r(s')`` of the state reached (eq. 7). A stochastic policy is
given by its probabilities ``pi [S, A^N]`` (each row a distribution over the allowed joint
actions); it makes the chain

    P_pi(s, s') = sum_{a: next(s, a) = s'} pi(a | s),      r_pi(s) = sum_a pi(a | s) r(next(s, a)),

whose values (``v_pi = r_pi + gamma P_pi v_pi``, ``q_pi(s, a) = r(next(s, a)) + gamma
v_pi(next(s, a))``) and on-policy distribution ``mu`` come from ``deepnoma.oracles.markov_chain``.
The policies the framework's learners act by have constructors here: the uniform random policy,
epsilon-greedy around a joint table (``Agent.joint_q()``, joint or per-UAV exploration as
``EpsilonGreedy`` draws it), the greedy policy of a table and the optimal policy.

``mu`` comes in the two forms of Sutton & Barto 9.2: for the continuing task, the long-run share
of time per state from the start distribution (``stationary_distribution``: the joint chain of
UAV moves is periodic on a grid without hovering, and may have several closed classes, so the
Cesaro limit from the start is the honest one); for training episodes of
``scenario.episode_length`` slots, the normalized expected visits (eqs. 9.2-9.3). The start
distribution is the simulator's: ``scenario.start`` when fixed, else uniform over the ordered
placements on distinct cells (``NomaSimulator.reset``).

Exact while the joint MDP fits memory (``G^N x A^N <= 5e7``: tiny_1uav, tiny_2uav, small_2uav,
paper_2uav); larger scenarios are refused here, and estimated by simulation instead
(``deepnoma.approx.monte_carlo``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import scipy.sparse as sp
import torch

from deepnoma import physics
from deepnoma.approx.objectives import PredictionProblem
from deepnoma.oracles.markov_chain import (
    discounted_values,
    episodic_distribution,
    stationary_distribution,
)
from deepnoma.oracles.sum_rate import (
    DEFAULT_CHUNK_ELEMENTS,
    SimOrScenario,
    as_simulator,
    default_draws,
    require_exact,
    sum_rate_moments,
)
from deepnoma.oracles.value_iteration import (
    MAX_EXACT_STATE_ACTIONS,
    JointMDPSolution,
    joint_states,
    joint_transitions,
)

__all__ = [
    "MAX_EXACT_STATE_ACTIONS",
    "JointMDP",
    "PolicyEvaluation",
    "check_policy",
    "epsilon_greedy_policy",
    "epsilon_greedy_probability",
    "evaluate_policy",
    "greedy_policy",
    "joint_mdp",
    "on_policy_distribution",
    "optimal_policy",
    "policy_chain",
    "prediction_problem",
    "start_distribution",
    "uniform_policy",
]


_PROB_TOL = 1e-9


@dataclass(frozen=True)
class JointMDP:
    """The centralized joint MDP of a scenario, as exact policy evaluation needs it.

    Attributes:
        next_state: ``[S, A^N]`` int64 joint state reached by each joint action.
        allowed: ``[S, A^N]`` bool: every UAV's move stays on the grid.
        reward: ``[S]`` float64 expected eq. (7) reward of the slot that ends in each joint
            state (the reward of a transition is that of the state reached).
        reward_variance: ``[S]`` float64 variance of that reward over the user draws (its
            sample variance on the common draws), or None when the rewards were given.
        start: ``[S]`` float64 start distribution of a training episode.
        episode_length: Slots per training episode.
        n_uavs: N.
        n_actions: Per-UAV actions A.
        n_cells: Grid cells G.
        n_draws: User draws behind ``reward`` (0 when given).
    """

    next_state: torch.Tensor
    allowed: torch.Tensor
    reward: torch.Tensor
    reward_variance: torch.Tensor | None
    start: torch.Tensor
    episode_length: int
    n_uavs: int
    n_actions: int
    n_cells: int
    n_draws: int

    @property
    def n_states(self) -> int:
        """Joint states S = G^N."""
        return int(self.next_state.shape[0])

    @property
    def n_joint_actions(self) -> int:
        """Joint actions A^N."""
        return int(self.next_state.shape[1])


def _check_size(n_cells: int, n_uavs: int, n_actions: int) -> None:
    n_s, n_a = n_cells**n_uavs, n_actions**n_uavs
    if n_s * n_a > MAX_EXACT_STATE_ACTIONS:
        raise ValueError(
            f"exact policy evaluation needs the joint MDP in memory: {n_cells}^{n_uavs} states "
            f"x {n_actions}^{n_uavs} joint actions = {n_s * n_a:.3g} state-actions, more than "
            f"{MAX_EXACT_STATE_ACTIONS:.0e}; it is exact on tiny_1uav, tiny_2uav, small_2uav "
            "and paper_2uav (beyond it, deepnoma.approx.monte_carlo estimates by simulation)"
        )


def start_distribution(sim_or_scenario: SimOrScenario) -> torch.Tensor:
    """The start distribution of a training episode over joint states: ``[G^N]`` float64.

    ``scenario.start`` when fixed (all mass on that joint state); otherwise uniform over the
    ordered placements on distinct cells, the distribution ``NomaSimulator.reset`` draws from.
    """
    sim = as_simulator(sim_or_scenario)
    _check_size(sim.n_cells, sim.n_uavs, sim.n_actions)
    n_s = sim.n_cells**sim.n_uavs
    start = torch.zeros(n_s, dtype=torch.float64)
    if sim.start_index is not None:
        radix = torch.tensor([sim.n_cells ** (sim.n_uavs - 1 - i) for i in range(sim.n_uavs)])
        start[int((sim.start_index.cpu() * radix).sum())] = 1.0
        return start
    distinct = ~physics.shared_cells(joint_states(sim).cpu()).any(-1)
    start[distinct] = 1.0
    return start / start.sum()


def joint_mdp(
    sim_or_scenario: SimOrScenario,
    *,
    draws: torch.Tensor | None = None,
    n_draws: int = 1024,
    seed: int = 0,
    reward: torch.Tensor | None = None,
    chunk_elements: int = DEFAULT_CHUNK_ELEMENTS,
) -> JointMDP:
    """Build the joint MDP of a scenario (transitions, expected rewards, start distribution).

    The rewards are those of ``oracle_vi`` on the same draws (``sum_rate_moments`` over every
    joint placement), so a ``JointMDP`` and a ``JointMDPSolution`` made with the same
    ``draws`` (or ``reward=solution.reward``) describe one MDP.

    Args:
        sim_or_scenario: The scenario or its simulator.
        draws: ``[M, C]`` bool common user draws; ``default_draws(n_draws, seed)`` when None.
        n_draws: M when ``draws`` is None.
        seed: Seed of the draws when ``draws`` is None.
        reward: ``[S]`` precomputed expected rewards (e.g. ``JointMDPSolution.reward``); skips
            the Monte Carlo (``reward_variance`` is then None).
        chunk_elements: Memory bound, see ``sum_rate_moments``.

    Returns:
        The ``JointMDP`` (CPU tensors).

    Raises:
        ValueError: If the joint MDP is too large (``MAX_EXACT_STATE_ACTIONS``).
        ConfigError: For a scenario the oracles are not exact for (``require_exact``) when the
            rewards are not given.
    """
    sim = as_simulator(sim_or_scenario)
    _check_size(sim.n_cells, sim.n_uavs, sim.n_actions)
    next_state, allowed = joint_transitions(sim)
    n_s = next_state.shape[0]
    if reward is None:
        require_exact(sim, "exact policy evaluation")
        draws = default_draws(sim, n_draws, seed) if draws is None else draws
        mean, se = sum_rate_moments(sim, joint_states(sim), draws, chunk_elements=chunk_elements)
        m = int(draws.shape[0])
        variance = (se.square() * m).cpu()
    else:
        mean = torch.as_tensor(reward, dtype=torch.float64)
        if mean.shape != (n_s,):
            raise ValueError(f"reward must be [{n_s}], got {list(mean.shape)}")
        variance, m = None, 0
    return JointMDP(
        next_state=next_state.cpu(),
        allowed=allowed.cpu(),
        reward=mean.cpu(),
        reward_variance=variance,
        start=start_distribution(sim),
        episode_length=sim.episode_length,
        n_uavs=sim.n_uavs,
        n_actions=sim.n_actions,
        n_cells=sim.n_cells,
        n_draws=m,
    )


# ---------------------------------------------------------------------- policies
def check_policy(allowed: torch.Tensor, pi: torch.Tensor) -> torch.Tensor:
    """A stochastic joint policy checked against the allowed joint actions.

    Args:
        allowed: ``[S, A^N]`` bool allowed joint actions.
        pi: ``[S, A^N]`` probabilities.

    Returns:
        ``pi`` as float64 (CPU).

    Raises:
        ValueError: On a wrong shape, a negative or non-finite probability, mass on a masked
            joint action, or a row that does not sum to 1.
    """
    p = torch.as_tensor(pi).to("cpu", torch.float64)
    if p.shape != allowed.shape:
        raise ValueError(f"pi must be {list(allowed.shape)} probabilities, got {list(p.shape)}")
    if not bool(torch.isfinite(p).all()) or bool((p < 0).any()):
        raise ValueError("pi must hold finite, non-negative probabilities")
    if bool((p[~allowed] > 0).any()):
        s = int(torch.nonzero((p > 0) & ~allowed)[0, 0])
        raise ValueError(f"pi puts mass on a masked joint action in joint state {s}")
    sums = p.sum(-1)
    bad = (sums - 1.0).abs() > _PROB_TOL
    if bool(bad.any()):
        s = int(torch.nonzero(bad)[0])
        raise ValueError(f"row {s} of pi sums to {float(sums[s])!r}, not 1")
    return p


def uniform_policy(allowed: torch.Tensor) -> torch.Tensor:
    """The uniform random policy over the allowed joint actions: ``[S, A^N]`` float64.

    Each UAV uniformly among its allowed moves, independently: the same distribution, since the
    allowed joint actions are the product of the UAVs' allowed moves.
    """
    a = allowed.to(torch.float64)
    return a / a.sum(-1, keepdim=True)


def epsilon_greedy_probability(
    greedy: torch.Tensor, taken: torch.Tensor, n_allowed: torch.Tensor, epsilon: float
) -> torch.Tensor:
    """``pi(a | s)`` of joint epsilon-greedy exploration at allowed joint actions ``a``.

    ``(1 - epsilon) [a = greedy(s)] + epsilon / n(s)``, ``n(s)`` the allowed joint actions
    (the uniform policy is ``epsilon = 1``): the one rule behind ``epsilon_greedy_policy``'s
    table (every joint action at once) and a prediction learner's importance ratios at the
    actions taken (``deepnoma.approx.targets``). The arguments broadcast together.

    Args:
        greedy: int64 the greedy joint action of each state.
        taken: int64 joint actions, each allowed in its state.
        n_allowed: The number of allowed joint actions of each state.
        epsilon: The exploration probability.
    """
    n = n_allowed.to(torch.float64)
    chosen = (taken == greedy).to(torch.float64)
    return (1.0 - epsilon) * chosen + epsilon * (torch.ones_like(n) / n)


def _greedy_actions(allowed: torch.Tensor, q_table: torch.Tensor) -> torch.Tensor:
    q = torch.as_tensor(q_table).to("cpu", torch.float64)
    if q.shape != allowed.shape:
        raise ValueError(f"q_table must be {list(allowed.shape)}, got {list(q.shape)}")
    low = torch.finfo(torch.float64).min
    q = torch.where(allowed, q.nan_to_num(nan=low, neginf=low), float("-inf"))
    return q.argmax(-1)


def greedy_policy(allowed: torch.Tensor, q_table: torch.Tensor) -> torch.Tensor:
    """The greedy policy of a joint table, as probabilities ``[S, A^N]`` (one-hot rows).

    The greedy action is taken among the allowed joint actions (NaN counts as -inf; ties go to
    the lowest joint action), as ``compare_to_optimal`` and the learners' greedy policies take it.

    Args:
        allowed: ``[S, A^N]`` bool allowed joint actions.
        q_table: ``[S, A^N]`` action values (e.g. ``Agent.joint_q()``).
    """
    best = _greedy_actions(allowed, q_table)
    return torch.nn.functional.one_hot(best, allowed.shape[1]).to(torch.float64)


def epsilon_greedy_policy(
    allowed: torch.Tensor,
    q_table: torch.Tensor,
    epsilon: float,
    per_uav: bool = False,
    n_uavs: int | None = None,
) -> torch.Tensor:
    """Epsilon-greedy around a joint table, as ``EpsilonGreedy`` draws it: ``[S, A^N]`` float64.

    Joint (``per_uav=False``, the centralized learners): with probability ``epsilon`` the joint
    action is uniform over the allowed ones, else the greedy one. Per UAV (``per_uav=True``, the
    decentralized learners): each UAV independently keeps its component of the greedy joint
    action with probability ``1 - epsilon`` or moves uniformly among its allowed moves.

    Args:
        allowed: ``[S, A^N]`` bool allowed joint actions.
        q_table: ``[S, A^N]`` action values whose greedy action is exploited.
        epsilon: Exploration probability in ``[0, 1]``.
        per_uav: Explore each UAV on its own coin.
        n_uavs: N (needed when ``per_uav``).

    Raises:
        ValueError: If ``epsilon`` is outside ``[0, 1]`` or N is missing or does not fit.
    """
    if not 0.0 <= epsilon <= 1.0:
        raise ValueError(f"epsilon must be in [0, 1], got {epsilon}")
    best = _greedy_actions(allowed, q_table)
    n_s, n_joint = allowed.shape
    if not per_uav:
        every = torch.arange(n_joint).unsqueeze(0)  # [1, A^N] each joint action
        n_allowed = allowed.sum(-1, keepdim=True)  # [S, 1]
        p = epsilon_greedy_probability(best.unsqueeze(-1), every, n_allowed, epsilon)
        return torch.where(allowed, p, 0.0)
    if n_uavs is None or n_uavs < 1:
        raise ValueError("per_uav exploration needs n_uavs")
    n_actions = round(n_joint ** (1.0 / n_uavs))
    if n_actions**n_uavs != n_joint:
        raise ValueError(f"{n_joint} joint actions are not A^{n_uavs} for an integer A")
    # The allowed joint actions are a product of per-UAV masks; recover each UAV's.
    shape = (n_s, *([n_actions] * n_uavs))
    grid = allowed.view(shape)
    radix = [n_actions ** (n_uavs - 1 - i) for i in range(n_uavs)]
    out = torch.ones(shape, dtype=torch.float64)
    for i in range(n_uavs):
        others = tuple(d + 1 for d in range(n_uavs) if d != i)
        own = grid.any(dim=others).to(torch.float64)  # [S, A] UAV i's allowed moves
        g = (best // radix[i]) % n_actions  # [S] UAV i's greedy move
        p = epsilon * own / own.sum(-1, keepdim=True)
        p[torch.arange(n_s), g] += 1.0 - epsilon
        view = [n_s] + [1] * n_uavs
        view[i + 1] = n_actions
        out = out * p.view(view)
    return out.reshape(n_s, n_joint)


def optimal_policy(solution: JointMDPSolution) -> torch.Tensor:
    """The greedy policy of ``oracle_vi``'s ``Q*``: an optimal policy, ``[S, A^N]`` float64."""
    return greedy_policy(solution.allowed.cpu(), solution.q.cpu())


# ---------------------------------------------------------------------- evaluation
def policy_chain(mdp: JointMDP, pi: torch.Tensor) -> tuple[sp.csr_array, torch.Tensor]:
    """The Markov chain of a policy: ``P_pi`` and ``r_pi``.

    Args:
        mdp: The joint MDP.
        pi: ``[S, A^N]`` policy probabilities (``check_policy``).

    Returns:
        ``(transition, reward)``: ``P_pi`` ``[S, S]`` as a ``scipy.sparse`` CSR array (float64,
        at most ``A^N`` entries a row) and ``r_pi`` ``[S]`` float64, the expected reward of a step.
    """
    p = check_policy(mdp.allowed, pi)
    n_s, n_a = p.shape
    rows = torch.arange(n_s).unsqueeze(-1).expand(n_s, n_a)
    keep = p > 0
    transition = sp.csr_array(
        (p[keep].numpy(), (rows[keep].numpy(), mdp.next_state[keep].numpy())), shape=(n_s, n_s)
    )
    transition.sum_duplicates()
    reward = (p * mdp.reward[mdp.next_state]).sum(-1)
    return transition, reward


def on_policy_distribution(
    mdp: JointMDP,
    pi: torch.Tensor,
    kind: Literal["continuing", "episodic"] = "continuing",
) -> torch.Tensor:
    """The on-policy state distribution ``mu`` of a policy, from the training start distribution.

    Args:
        mdp: The joint MDP (its ``start`` and ``episode_length``).
        pi: ``[S, A^N]`` policy probabilities.
        kind: ``"continuing"``: the Cesaro limit of the chain from ``start``
            (``stationary_distribution``); ``"episodic"``: the normalized expected visits of an
            episode of ``episode_length`` slots from ``start`` (eqs. 9.2-9.3).

    Returns:
        ``[S]`` float64 probabilities.
    """
    transition, _ = policy_chain(mdp, pi)
    if kind == "continuing":
        return stationary_distribution(transition, mdp.start)
    if kind == "episodic":
        return episodic_distribution(transition, mdp.start, mdp.episode_length)
    raise ValueError(f"kind must be 'continuing' or 'episodic', got {kind!r}")


@dataclass(frozen=True)
class PolicyEvaluation:
    """Exact values of a fixed policy on the joint MDP (``evaluate_policy``).

    Attributes:
        v: ``[S]`` float64 ``v_pi``.
        q: ``[S, A^N]`` float64 ``q_pi``, ``-inf`` on masked joint actions.
        transition: ``[S, S]`` ``P_pi`` (``scipy.sparse`` CSR array).
        reward: ``[S]`` float64 ``r_pi``, the expected reward of a step.
        gamma: The discount.
    """

    v: torch.Tensor
    q: torch.Tensor
    transition: sp.csr_array
    reward: torch.Tensor
    gamma: float


def evaluate_policy(
    mdp: JointMDP, pi: torch.Tensor, gamma: float, tol: float = 1e-11
) -> PolicyEvaluation:
    """``v_pi`` and ``q_pi`` of a stochastic policy, discounted (the continuing task).

    ``v_pi = (I - gamma P_pi)^-1 r_pi`` (``discounted_values``) and ``q_pi(s, a) = r(s') +
    gamma v_pi(s')`` with ``s' = next(s, a)``, the reward at the state reached as in
    ``oracle_vi``. Training episodes end by truncation only, and the learners bootstrap through
    it, so the continuing values are what they estimate.

    Args:
        mdp: The joint MDP.
        pi: ``[S, A^N]`` policy probabilities.
        gamma: Discount in ``[0, 1)``.
        tol: Relative residual of the solve (``discounted_values``: ``v`` is within ``tol
            (max|r| + 2 max|v|) / (1 - gamma)`` of the exact values in the sup norm).

    Returns:
        The ``PolicyEvaluation``.

    Raises:
        ValueError: On a bad policy or ``gamma`` outside ``[0, 1)``.
    """
    if not 0.0 <= gamma < 1.0:
        raise ValueError(f"gamma must be in [0, 1) for the continuing task, got {gamma}")
    transition, reward = policy_chain(mdp, pi)
    v = discounted_values(transition, reward, gamma, tol)
    q = mdp.reward[mdp.next_state] + gamma * v[mdp.next_state]
    q = q.masked_fill(~mdp.allowed, float("-inf"))
    return PolicyEvaluation(v=v, q=q, transition=transition, reward=reward, gamma=float(gamma))


def prediction_problem(
    mdp: JointMDP,
    target: torch.Tensor,
    gamma: float,
    behaviour: torch.Tensor | None = None,
    kind: Literal["continuing", "episodic"] = "episodic",
) -> PredictionProblem:
    """The exact prediction problem of a target policy on the joint MDP, for the objectives.

    Args:
        mdp: The joint MDP.
        target: ``[S, A^N]`` the policy whose values are learned.
        gamma: Discount in ``[0, 1)``.
        behaviour: ``[S, A^N]`` the policy that generates the data (None: the target itself,
            on-policy); its on-policy distribution is ``mu``.
        kind: Which distribution (``on_policy_distribution``): ``"episodic"`` (training
            episodes of ``episode_length`` slots from the start distribution, what the
            learners' data follow; the default) or ``"continuing"``.

    Returns:
        A ``deepnoma.approx.objectives.PredictionProblem`` (``v_pi``, ``P_pi``, ``r_pi``, the
        reward of the state reached and its variance, ``mu``).
    """
    ev = evaluate_policy(mdp, target, gamma)
    mu = on_policy_distribution(mdp, target if behaviour is None else behaviour, kind)
    return PredictionProblem(
        transition=ev.transition,
        reward=ev.reward,
        transition_reward=mdp.reward,
        reward_variance=mdp.reward_variance,
        gamma=float(gamma),
        mu=mu,
        v_pi=ev.v,
    )
