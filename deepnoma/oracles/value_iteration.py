"""Value iteration on the centralized joint MDP (eqs. 3-7): the exact optimum Q-learning targets.

The centralized learner of the paper sees the joint state ``s = (s_1, ..., s_N)`` and picks a
joint action ``a = (a_1, ..., a_N)`` (eqs. 3-4). The UAV moves are deterministic, and the only
randomness, the users, is independent of the state and action, so the dynamics (eq. 5) reduce to
a deterministic next state and the expected reward of that next state (eq. 7, the reward of "the
transition to a state"):

    Q*(s, a) = r(s') + gamma * max_{a' allowed at s'} Q*(s', a'),    s' = next(s, a),

with ``r(s') = E[central reward at s']`` (``expected_sum_rate``; exactly ``collision_penalty``
when two UAVs share a cell). A masked move (off the grid) is not available: the max runs over the
allowed joint actions only, and masked entries of Q* are ``-inf``.

Encodings (the same as the env and the tabular learners): joint state
``s = sum_i index_i * G^(N-1-i)`` (``NomaSimulator.joint_index``, ``G = Nx * Ny``), joint action
``a = sum_i a_i * A^(N-1-i)`` with per-UAV actions ``a_i`` from ``deepnoma.grid``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import torch

from deepnoma import grid as G
from deepnoma.envs.simulator import NomaSimulator
from deepnoma.oracles.sum_rate import (
    DEFAULT_CHUNK_ELEMENTS,
    SimOrScenario,
    as_simulator,
    default_draws,
    require_exact,
    sum_rate_moments,
)

__all__ = [
    "MAX_EXACT_STATE_ACTIONS",
    "GreedyTrajectory",
    "JointMDPSolution",
    "compare_policy_to_optimal",
    "compare_to_optimal",
    "joint_states",
    "joint_transitions",
    "oracle_vi",
    "policy_value",
]

MAX_EXACT_STATE_ACTIONS = 50_000_000
"""Largest ``G^N x A^N`` joint MDP solved exactly (value iteration, policy evaluation)."""


def joint_states(sim: NomaSimulator) -> torch.Tensor:
    """Per-UAV flat cells of every joint state: ``[G^N, N]`` int64 (``sim.joint_states()``)."""
    return sim.joint_states()


def joint_transitions(sim: NomaSimulator) -> tuple[torch.Tensor, torch.Tensor]:
    """Deterministic joint transitions from the per-UAV ``grid.move_tables``.

    Args:
        sim: The simulator (grid, N, A).

    Returns:
        ``(next_state, allowed)``, both ``[S, A^N]`` with ``S = G^N``: the joint state reached
        (int64; a masked move leaves that UAV in place, as in the non-strict simulator) and
        whether every UAV's move stays on the grid (bool).

    Raises:
        ValueError: If ``S * A^N`` exceeds 5e7 (too large for tabular methods), or some state
            has no allowed joint action.
    """
    n, g, a = sim.n_uavs, sim.n_cells, sim.n_actions
    n_s, n_a = g**n, a**n
    if n_s * n_a > MAX_EXACT_STATE_ACTIONS:
        raise ValueError(
            f"the joint MDP has {g}^{n} x {a}^{n} = {n_s * n_a:.3g} state-actions, more than "
            f"{MAX_EXACT_STATE_ACTIONS:.0e}: value iteration is for small N (use oracle_static)"
        )
    nxt, ok = G.move_tables(sim.nx, sim.ny, a, sim.device)  # [G, A]
    cells = joint_states(sim)  # [S, N]
    a_rad = torch.tensor([a ** (n - 1 - i) for i in range(n)], device=sim.device)
    g_rad = torch.tensor([g ** (n - 1 - i) for i in range(n)], device=sim.device)
    acts = (torch.arange(n_a, device=sim.device).unsqueeze(-1) // a_rad) % a  # [A^N, N]
    next_state = torch.zeros(n_s, n_a, dtype=torch.long, device=sim.device)
    allowed = torch.ones(n_s, n_a, dtype=torch.bool, device=sim.device)
    for i in range(n):
        flat = cells[:, i : i + 1] * a + acts[:, i]  # [S, A^N]
        next_state += nxt.reshape(-1)[flat] * g_rad[i]
        allowed &= ok.reshape(-1)[flat]
    if not allowed.any(-1).all():
        raise ValueError("some joint state has no allowed joint action (a 1-cell-wide grid?)")
    return next_state, allowed


def _converged_threshold(tol: float, gamma: float) -> float:
    # ||V_{k+1} - V_k|| <= tol (1 - gamma) / gamma  implies  ||V_{k+1} - V*|| <= tol.
    return tol * (1.0 - gamma) / gamma if gamma > 0 else 0.0


def _evaluate_policy(
    next_pi: torch.Tensor, reward: torch.Tensor, gamma: float, tol: float, max_iter: int
) -> tuple[torch.Tensor, int]:
    """Iterative policy evaluation of a deterministic policy with successor ``next_pi [S]``."""
    r = reward[next_pi]
    v = torch.zeros_like(reward)
    thr = _converged_threshold(tol, gamma)
    for it in range(1, max_iter + 1):
        new = torch.add(r, v[next_pi], alpha=gamma)
        delta = float((new - v).abs().max())
        v = new
        if delta <= thr:
            return v, it
    raise RuntimeError(f"policy evaluation did not converge in {max_iter} iterations")


@dataclass(frozen=True)
class GreedyTrajectory:
    """A path of the greedy optimal policy.

    Attributes:
        cells: ``[T + 1, N, 2]`` int64 1-based cells, the start first.
        state_numbers: ``[T + 1, N]`` paper state numbers.
        joint_states: ``[T + 1]`` joint states.
        actions: ``[T, N]`` per-UAV actions taken (``deepnoma.grid`` codes).
        expected_reward: ``[T]`` float64 expected eq. (7) reward of each slot (at the cell reached).
    """

    cells: torch.Tensor
    state_numbers: torch.Tensor
    joint_states: torch.Tensor
    actions: torch.Tensor
    expected_reward: torch.Tensor


@dataclass(frozen=True)
class JointMDPSolution:
    """Optimal values of the centralized joint MDP (``oracle_vi``).

    Attributes:
        q: ``[S, A^N]`` float64 optimal action values Q*, ``-inf`` on masked joint actions.
        v: ``[S]`` float64 optimal state values V* (discounted, reward at the next state).
        reward: ``[S]`` float64 expected eq. (7) reward of being in each joint state.
        reward_std_error: ``[S]`` float64 Monte Carlo standard error of ``reward``.
        next_state: ``[S, A^N]`` int64 deterministic successor.
        allowed: ``[S, A^N]`` bool joint action mask.
        gamma: Discount factor.
        tol: Sup-norm accuracy of ``v`` guaranteed by the stopping rule.
        n_iter: Value-iteration sweeps run.
        n_draws: User draws M behind ``reward``.
        seconds_reward: Wall time of the expected-reward table.
        seconds_vi: Wall time of the sweeps.
        n_uavs: N.
        n_actions: Per-UAV actions A.
        n_cells: Grid cells G.
        ny: Grid height (for state numbers).
        test_start: ``[N, 2]`` the scenario's ``test_start`` cells, or None.
        episode_length: The scenario's slots per episode.
    """

    q: torch.Tensor
    v: torch.Tensor
    reward: torch.Tensor
    reward_std_error: torch.Tensor
    next_state: torch.Tensor
    allowed: torch.Tensor
    gamma: float
    tol: float
    n_iter: int
    n_draws: int
    seconds_reward: float
    seconds_vi: float
    n_uavs: int
    n_actions: int
    n_cells: int
    ny: int
    test_start: torch.Tensor | None = None
    episode_length: int = 40

    # ---------------------------------------------------------------- encodings
    def joint_state(self, cells: torch.Tensor) -> torch.Tensor:
        """Joint state of ``[..., N, 2]`` 1-based cells: ``[...]`` int64."""
        idx = G.index_of_cell(torch.as_tensor(cells, dtype=torch.long), self.ny)
        radix = torch.tensor([self.n_cells ** (self.n_uavs - 1 - i) for i in range(self.n_uavs)])
        return (idx * radix.to(idx.device)).sum(-1)

    def joint_action(self, actions: torch.Tensor) -> torch.Tensor:
        """Joint action of ``[..., N]`` per-UAV actions: ``[...]`` int64."""
        a = torch.as_tensor(actions, dtype=torch.long)
        radix = torch.tensor([self.n_actions ** (self.n_uavs - 1 - i) for i in range(self.n_uavs)])
        return (a * radix.to(a.device)).sum(-1)

    def split_action(self, joint: torch.Tensor) -> torch.Tensor:
        """Per-UAV actions ``[..., N]`` of ``[...]`` joint actions."""
        j = torch.as_tensor(joint, dtype=torch.long)
        radix = torch.tensor([self.n_actions ** (self.n_uavs - 1 - i) for i in range(self.n_uavs)])
        return (j.unsqueeze(-1) // radix.to(j.device)) % self.n_actions

    def cells_of(self, joint: torch.Tensor) -> torch.Tensor:
        """1-based cells ``[..., N, 2]`` of ``[...]`` joint states."""
        j = torch.as_tensor(joint, dtype=torch.long)
        radix = torch.tensor([self.n_cells ** (self.n_uavs - 1 - i) for i in range(self.n_uavs)])
        return G.cell_from_index((j.unsqueeze(-1) // radix.to(j.device)) % self.n_cells, self.ny)

    # ---------------------------------------------------------------- policies
    def greedy_actions(self) -> torch.Tensor:
        """``[S]`` int64 greedy optimal joint action (ties: lowest joint action)."""
        return self.q.argmax(-1)

    def trajectory(
        self, start: torch.Tensor | None = None, n_slots: int | None = None
    ) -> GreedyTrajectory:
        """Follow the greedy optimal policy for ``n_slots`` slots.

        Args:
            start: ``[N, 2]`` 1-based start cells; the scenario's ``test_start`` when None (the
                paper's test: UAV1 (20, 5), UAV2 (20, 6)).
            n_slots: Number of slots T; the scenario's ``episode_length`` when None.

        Returns:
            The ``GreedyTrajectory`` (``T + 1`` joint cells, the start included).

        Raises:
            ValueError: If no start is given and the scenario has no ``test_start``.
        """
        if start is None:
            if self.test_start is None:
                raise ValueError("give start cells: the scenario has no test_start")
            start = self.test_start
        n_slots = self.episode_length if n_slots is None else n_slots
        start = torch.as_tensor(start, dtype=torch.long)
        if start.shape != (self.n_uavs, 2):
            raise ValueError(f"start must be [{self.n_uavs}, 2] cells, got {list(start.shape)}")
        s = int(self.joint_state(start))
        greedy = self.greedy_actions()
        states, acts = [s], []
        for _ in range(n_slots):
            a = int(greedy[s])
            s = int(self.next_state[s, a])
            states.append(s)
            acts.append(a)
        js = torch.tensor(states, dtype=torch.long)
        cells = self.cells_of(js)
        return GreedyTrajectory(
            cells=cells,
            state_numbers=G.state_number(cells, self.ny),
            joint_states=js,
            actions=self.split_action(torch.tensor(acts, dtype=torch.long)).view(-1, self.n_uavs),
            expected_reward=self.reward[js[1:]],
        )

    def policy_value(
        self,
        policy_actions: torch.Tensor,
        tol: float | None = None,
        max_iter: int = 1_000_000,
        allow_masked: bool = False,
    ) -> torch.Tensor:
        """V^pi of a deterministic joint policy (see module-level ``policy_value``)."""
        return policy_value(self, policy_actions, tol, max_iter, allow_masked)

    def compare_to_optimal(
        self,
        q_table: torch.Tensor,
        state_weights: torch.Tensor | None = None,
        tol: float = 1e-6,
    ) -> dict[str, float]:
        """Score the greedy policy of ``q_table`` (see module-level ``compare_to_optimal``)."""
        return compare_to_optimal(self, q_table, state_weights, tol)


def policy_value(
    solution: JointMDPSolution,
    policy_actions: torch.Tensor,
    tol: float | None = None,
    max_iter: int = 1_000_000,
    allow_masked: bool = False,
) -> torch.Tensor:
    """Iterative policy evaluation: ``V^pi(s) = r(s') + gamma V^pi(s')``, ``s' = next(s, pi(s))``.

    Args:
        solution: The solved MDP (transitions, expected rewards, gamma).
        policy_actions: ``[S]`` int joint action of every joint state.
        tol: Sup-norm accuracy; the solution's ``tol`` when None.
        max_iter: Sweep limit.
        allow_masked: Accept masked joint actions, with the simulator's non-strict meaning (the
            UAV whose move leaves the grid stays in place). That move is NOT part of the MDP
            ``oracle_vi`` solves, so ``V*`` need not bound such a policy's value.

    Returns:
        ``[S]`` float64 ``V^pi``.

    Raises:
        ValueError: On a wrong shape, an out-of-range action, or (unless ``allow_masked``) a
            masked one.
        RuntimeError: If the evaluation does not converge in ``max_iter`` sweeps.
    """
    pi = torch.as_tensor(policy_actions, device=solution.q.device)
    n_s, n_a = solution.q.shape
    if pi.shape != (n_s,) or pi.dtype.is_floating_point:
        raise ValueError(f"policy_actions must be [{n_s}] integer joint actions, got {pi.shape}")
    pi = pi.long()
    if ((pi < 0) | (pi >= n_a)).any():
        raise ValueError(f"joint actions must be in 0..{n_a - 1}")
    rows = torch.arange(n_s, device=pi.device)
    if not allow_masked and not bool(solution.allowed[rows, pi].all()):
        bad = int(torch.nonzero(~solution.allowed[rows, pi])[0])
        raise ValueError(
            f"policy takes masked joint action {int(pi[bad])} in joint state {bad}; pass "
            "allow_masked=True to evaluate it with the simulator's stay-in-place rule"
        )
    v, _ = _evaluate_policy(
        solution.next_state[rows, pi],
        solution.reward,
        solution.gamma,
        solution.tol if tol is None else tol,
        max_iter,
    )
    return v


def compare_to_optimal(
    solution: JointMDPSolution,
    q_table: torch.Tensor,
    state_weights: torch.Tensor | None = None,
    tol: float = 1e-6,
) -> dict[str, float]:
    """Score the greedy policy of a learned joint Q table against the optimum.

    The greedy action is taken among the allowed joint actions only (NaN counts as -inf; ties go
    to the lowest joint action); ``compare_policy_to_optimal`` then scores it.

    Args:
        solution: The solved MDP.
        q_table: ``[S, A^N]`` action values (e.g. a tabular Q-learner's table).
        state_weights: ``[S]`` weights of the states to average over (see
            ``compare_policy_to_optimal``); uniform over all joint states when None.
        tol: An action is optimal when ``Q*(s, a) >= V*(s) - tol``.

    Returns:
        The scores of ``compare_policy_to_optimal``.
    """
    q = torch.as_tensor(q_table, device=solution.q.device).to(torch.float64)
    if q.shape != solution.q.shape:
        raise ValueError(f"q_table must be {list(solution.q.shape)}, got {list(q.shape)}")
    low = torch.finfo(torch.float64).min
    q = torch.where(solution.allowed, q.nan_to_num(nan=low, neginf=low), float("-inf"))
    return compare_policy_to_optimal(solution, q.argmax(-1), state_weights, tol)


def compare_policy_to_optimal(
    solution: JointMDPSolution,
    policy_actions: torch.Tensor,
    state_weights: torch.Tensor | None = None,
    tol: float = 1e-6,
) -> dict[str, float]:
    """Score a deterministic joint policy against the optimum: its value lost and optimal share.

    Any learner's greedy policy can be scored this way, tabular or not: evaluate it on every
    joint state (``deepnoma.test_scenario.policy_joint_actions``).

    Args:
        solution: The solved MDP.
        policy_actions: ``[S]`` int joint action of every joint state (never a masked one).
        state_weights: ``[S]`` non-negative weights (or a bool mask) of the states to average
            over, e.g. a visitation distribution; uniform over all joint states when None.
        tol: An action is optimal when ``Q*(s, a) >= V*(s) - tol``.

    Returns:
        ``mean_value_loss`` (weighted mean of ``V* - V^pi``), ``max_value_loss`` (over states of
        positive weight), ``optimal_action_share`` (weighted share of states whose action is
        optimal), ``mean_optimal_value``, ``mean_policy_value`` and ``n_states`` (states of
        positive weight).

    Raises:
        ValueError: On a wrong shape, an out-of-range or masked action, or bad weights.
    """
    pi = torch.as_tensor(policy_actions, device=solution.q.device)
    v_pi = policy_value(solution, pi, tol=min(tol, solution.tol))
    pi = pi.long()
    if state_weights is None:
        w = torch.ones_like(solution.v)
    else:
        w = torch.as_tensor(state_weights, device=solution.v.device).to(torch.float64)
        if w.shape != solution.v.shape or (w < 0).any() or float(w.sum()) <= 0:
            raise ValueError(f"state_weights must be [{solution.v.shape[0]}], >= 0, not all 0")
    total = w.sum()
    loss = solution.v - v_pi
    rows = torch.arange(pi.shape[0], device=pi.device)
    optimal = (solution.q[rows, pi] >= solution.v - tol).to(torch.float64)
    pos = w > 0
    return {
        "mean_value_loss": float((w * loss).sum() / total),
        "max_value_loss": float(loss[pos].max()),
        "optimal_action_share": float((w * optimal).sum() / total),
        "mean_optimal_value": float((w * solution.v).sum() / total),
        "mean_policy_value": float((w * v_pi).sum() / total),
        "n_states": int(pos.sum()),
    }


def oracle_vi(
    sim_or_scenario: SimOrScenario,
    gamma: float = 0.9,
    draws: torch.Tensor | None = None,
    *,
    n_draws: int = 1024,
    seed: int = 0,
    tol: float = 1e-8,
    max_iter: int = 1_000_000,
    reward: torch.Tensor | None = None,
    chunk_elements: int = DEFAULT_CHUNK_ELEMENTS,
) -> JointMDPSolution:
    """Solve the centralized joint MDP by value iteration (torch float64, vectorized).

    Builds the expected reward of every joint state once (``sum_rate_moments`` over all ``G^N``
    joint placements on the common draws; collisions give exactly ``collision_penalty``), then
    sweeps ``V <- max_{a allowed} r(next(s, a)) + gamma V(next(s, a))`` until the sup-norm change
    guarantees ``||V - V*|| <= tol``.

    Args:
        sim_or_scenario: The scenario or its simulator (small N: ``G^N x A^N <= 5e7``).
        gamma: Discount factor in ``[0, 1)`` (a continuing task).
        draws: ``[M, C]`` bool common user draws; ``default_draws(n_draws, seed)`` when None.
        n_draws: M when ``draws`` is None.
        seed: Seed of the draws when ``draws`` is None.
        tol: Sup-norm accuracy of V*.
        max_iter: Sweep limit.
        reward: ``[S]`` precomputed expected reward per joint state (skips the Monte Carlo).
        chunk_elements: Memory bound, see ``sum_rate_moments``.

    Returns:
        The ``JointMDPSolution``.

    Raises:
        ValueError: If ``gamma`` is not in ``[0, 1)`` or the MDP is too large.
        ConfigError: For moving or time-varying users or fading (``require_exact``): the joint
            MDP over UAV cells alone is then not Markov in the users (unless ``reward`` is
            given, for which the solution is exact).
        RuntimeError: If the sweeps do not converge in ``max_iter``.
    """
    if not 0.0 <= gamma < 1.0:
        raise ValueError(f"gamma must be in [0, 1) for the continuing task, got {gamma}")
    sim = as_simulator(sim_or_scenario)
    if reward is None:
        require_exact(sim, "oracle_vi")
    next_state, allowed = joint_transitions(sim)
    n_s, n_a = next_state.shape
    t0 = time.perf_counter()
    if reward is None:
        draws = default_draws(sim, n_draws, seed) if draws is None else draws
        reward, reward_se = sum_rate_moments(
            sim, joint_states(sim), draws, chunk_elements=chunk_elements
        )
        m = draws.shape[0]
    else:
        reward = torch.as_tensor(reward, dtype=torch.float64, device=sim.device)
        if reward.shape != (n_s,):
            raise ValueError(f"reward must be [{n_s}], got {list(reward.shape)}")
        reward_se, m = torch.zeros_like(reward), 0
    t1 = time.perf_counter()
    base = torch.where(allowed, reward[next_state], float("-inf"))  # [S, A^N]
    flat_next = next_state.reshape(-1)
    v = torch.zeros(n_s, dtype=torch.float64, device=sim.device)
    thr = _converged_threshold(tol, gamma)
    n_iter = 0
    for n_iter in range(1, max_iter + 1):  # noqa: B007 (the count is reported)
        q = torch.add(base, v.index_select(0, flat_next).view(n_s, n_a), alpha=gamma)
        new = q.amax(-1)
        delta = float((new - v).abs().max())
        v = new
        if delta <= thr:
            break
    else:
        raise RuntimeError(f"value iteration did not converge in {max_iter} sweeps")
    q = torch.add(base, v.index_select(0, flat_next).view(n_s, n_a), alpha=gamma)
    return JointMDPSolution(
        q=q,
        v=q.amax(-1),
        reward=reward,
        reward_std_error=reward_se,
        next_state=next_state,
        allowed=allowed,
        gamma=float(gamma),
        tol=float(tol),
        n_iter=n_iter,
        n_draws=m,
        seconds_reward=t1 - t0,
        seconds_vi=time.perf_counter() - t1,
        n_uavs=sim.n_uavs,
        n_actions=sim.n_actions,
        n_cells=sim.n_cells,
        ny=sim.ny,
        test_start=(
            None
            if sim.scenario.test_start is None
            else torch.tensor(sim.scenario.test_start, dtype=torch.long)
        ),
        episode_length=sim.episode_length,
    )
