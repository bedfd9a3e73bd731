"""The learning rules of Sutton & Barto's chapters 9-11, each written once, over stacked members.

Every rule is a pure function: it reads weights and one step's transitions and returns new
tensors (nothing is modified in place). The same functions serve the small-MDP tests and the
registry learners on the NOMA world.

**Shapes.** ``K`` members (the seeds of a stack: each its own weights, never mixed), ``M``
transitions per member per call, ``F`` features, ``A`` actions, ``n`` steps of an n-step window.

* Weights: ``w [K, F]`` for state values (``v_hat(s) = w . x(s)``); ``w [K, A, F]`` for action
  values with the stacked state-action features of Sutton & Barto 10.1, ``q(s, a) = w[a] .
  x(s)`` (``x(s, a) = e_a (x) x(s)``, the layout of ``LinearSarsa``).
* Transitions: ``x [K, M, F]`` features of ``S_t``; ``reward [K, M]``; ``action [K, M]`` int64;
  windows ``[K, M, n]``.

**A call is one synchronous step.** Each of the ``M`` transitions' increments is computed from
the weights before the call, and the call applies their mean: ``w + alpha * mean_m(...)``. With
``M = 1`` this is the textbook's update, step for step; with ``M`` parallel env copies it is the
minibatch form of the same rule (the step size then means the same thing whatever ``M``).
Per-stream state that a rule carries across calls (emphatic TD's follow-on trace) is ``[K, M]``:
transition ``m`` of every call must come from the same stream ``m``.

**Values come in, except for the linear-only rules.** The semi-gradient rules take the values
they bootstrap from (``next_value``, ``next_values``) as inputs, computed by the caller with
``linear_value`` / ``action_values`` or by a network, and ``x`` is the gradient of
``v_hat(S_t)``: features for a linear ``v_hat``, the parameters' gradient for a network
(``deepnoma.approx.features.ValueNetwork``), in which case the caller also passes ``value``
(``v_hat(S_t)``; computed as ``w . x`` when omitted). LSTD and the gradient-TD family (GTD2, TDC,
Greedy-GQ) are linear by construction and take the next state's features ``next_x``.

**Termination and truncation.** ``continues [K, M]`` (float 0/1, or None for all 1) is 0 where
``S_{t+1}`` is terminal: the bootstrap is dropped. A truncated episode (the NOMA world's only
kind of end) is not terminal: bootstrap from the value of the state it was cut at. In n-step
windows, ``stops [K, M, n]`` marks the step after which the window ends (termination or
truncation, its bootstrap in ``next_values`` there, 0 when terminal); the last step always ends
it.

**Bits.** A member's result depends on its own rows alone, computed with the same operations in
the same order whatever ``K``: elementwise arithmetic, sums taken left to right along one
member's axis (a cumulative sum's last element, not torch's pairwise or threaded reductions),
scatter-adds in transition order, and the matrix products and solves of LSTD one member at a
time. So a ``K``-member call equals ``K`` one-member calls bit for bit on CPU (tested).

Step sizes ``alpha``, ``beta`` are floats, or ``[K]`` tensors (one per member). Floating inputs
are expected in one dtype (the weights').
"""

from __future__ import annotations

import torch

__all__ = [
    "action_values",
    "differential_n_step_sarsa",
    "emphatic_td",
    "gradient_mc",
    "greedy_gq",
    "gtd2",
    "linear_value",
    "lstd_accumulate",
    "lstd_weights",
    "n_step_return",
    "n_step_sarsa",
    "n_step_td",
    "off_policy_n_step_td",
    "off_policy_td",
    "per_decision_return",
    "semi_gradient_q_learning",
    "semi_gradient_step",
    "semi_gradient_td",
    "td_error",
    "tdc",
]

Step = float | torch.Tensor


# ---------------------------------------------------------------------- building blocks
def _sum_last(t: torch.Tensor) -> torch.Tensor:
    """Sum over the last axis, left to right (the same bits whatever the other axes hold)."""
    if t.shape[-1] == 0:
        return t.sum(-1)
    return t.cumsum(-1).select(-1, -1)


def _mean_transitions(t: torch.Tensor) -> torch.Tensor:
    """Mean over axis 1 (the M transitions) of ``[K, M, ...]``, summed left to right."""
    m = t.shape[1]
    return t.cumsum(1).select(1, -1) / m


def _per_member(step: Step, like: torch.Tensor) -> Step:
    """A float, or a ``[K]`` tensor shaped to broadcast over ``like`` ``[K, ...]``."""
    if isinstance(step, torch.Tensor):
        if step.shape != (like.shape[0],):
            raise ValueError(f"a per-member step size must be [{like.shape[0]}], got {step.shape}")
        return step.to(like.dtype).view(-1, *([1] * (like.dim() - 1)))
    return float(step)


def _boot(next_value: torch.Tensor, continues: torch.Tensor | None) -> torch.Tensor:
    return next_value if continues is None else next_value * continues


def _terminal_safe(value: torch.Tensor, continues: torch.Tensor | None) -> torch.Tensor:
    """0 where the next state is terminal (its mask may allow nothing: no ``-inf * 0``)."""
    return value if continues is None else torch.where(continues > 0, value, 0.0)


def _check(x: torch.Tensor, lead: tuple[int, ...], what: str) -> None:
    """Check that ``x`` leads with ``lead``, the ``(K, M)`` of the rule's other inputs."""
    k, m = lead
    if x.shape[:2] != (k, m):
        raise ValueError(f"{what} must lead with [K={k}, M={m}], got {list(x.shape)}")


def linear_value(w: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """``v_hat = w . x`` of every member's feature vectors.

    Args:
        w: ``[K, F]`` weights.
        x: ``[K, ..., F]`` features (e.g. ``[K, M, F]`` or ``[K, M, n, F]``).

    Returns:
        ``[K, ...]`` values.
    """
    wb = w.view(w.shape[0], *([1] * (x.dim() - 2)), w.shape[-1])
    return _sum_last(wb * x)


def action_values(w: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """``q(s, a) = w[a] . x(s)`` for every action (stacked state-action features, 10.1).

    Args:
        w: ``[K, A, F]`` weights.
        x: ``[K, M, F]`` state features.

    Returns:
        ``[K, M, A]`` action values.
    """
    return _sum_last(w.unsqueeze(1) * x.unsqueeze(2))


def _taken_value(w: torch.Tensor, x: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
    """``q(S_t, A_t) = w[A_t] . x(S_t)``: ``[K, M]`` (the bits of ``action_values``' entry)."""
    rows = w.gather(1, action.unsqueeze(-1).expand(*action.shape, w.shape[-1]))
    return _sum_last(rows * x)


def td_error(
    reward: torch.Tensor,
    value: torch.Tensor,
    next_value: torch.Tensor,
    gamma: float,
    continues: torch.Tensor | None = None,
) -> torch.Tensor:
    """``delta = R_{t+1} + gamma v_hat(S_{t+1}) - v_hat(S_t)`` (6.5; 0 bootstrap at termination).

    Args:
        reward: ``[K, M]``.
        value: ``[K, M]`` ``v_hat(S_t)`` (or ``q(S_t, A_t)``).
        next_value: ``[K, M]`` the bootstrap value of ``S_{t+1}``.
        gamma: Discount.
        continues: ``[K, M]`` 0 where ``S_{t+1}`` is terminal (None: never).
    """
    return reward + gamma * _boot(next_value, continues) - value


def n_step_return(
    rewards: torch.Tensor,
    next_values: torch.Tensor,
    gamma: float,
    stops: torch.Tensor | None = None,
) -> torch.Tensor:
    """The n-step return ``G_{t:t+n}`` (eqs. 7.1, 9.16, 10.4), cut where a window stops.

    ``G = R_{t+1} + gamma R_{t+2} + ... + gamma^{h-1} R_{t+h} + gamma^h B``, ``h`` the first
    step after which the window stops (``stops``, or ``n``) and ``B = next_values[..., h - 1]``
    the value it bootstraps from there (0 for a terminal state: the Monte Carlo return when the
    window reaches the episode's end). Computed backwards, ``G_i = R_{i+1} + gamma B_i`` with
    ``B_i`` the bootstrap at a stop and ``G_{i+1}`` otherwise.

    Args:
        rewards: ``[K, M, n]`` ``R_{t+1} .. R_{t+n}`` (finite padding after a stop).
        next_values: ``[K, M, n]`` values of ``S_{t+1} .. S_{t+n}`` (only those at the stops
            are read: ``q(S, A)`` of the action taken there for Sarsa).
        gamma: Discount.
        stops: ``[K, M, n]`` bool, True where the window ends after that step (None: only at
            the last step).

    Returns:
        ``[K, M]`` returns.
    """
    n = rewards.shape[-1]
    g = next_values[..., n - 1]
    for i in range(n - 1, -1, -1):
        if i < n - 1 and stops is not None:
            g = torch.where(stops[..., i], next_values[..., i], g)
        g = rewards[..., i] + gamma * g
    return g


def per_decision_return(
    rewards: torch.Tensor,
    next_values: torch.Tensor,
    value: torch.Tensor,
    rho: torch.Tensor,
    gamma: float,
    stops: torch.Tensor | None = None,
) -> torch.Tensor:
    """The off-policy n-step return with per-decision importance sampling (eq. 7.13).

    ``G_{i} = rho_i (R_{i+1} + gamma G_{i+1}) + (1 - rho_i) v_hat(S_{t+i})``, backwards from the
    bootstrap at the window's stop (as ``n_step_return``): each ratio weights only its own
    step, and a step the target policy would not take (``rho = 0``) contributes the control
    variate ``v_hat(S_{t+i})``, so ``G - v_hat(S_t)`` has mean zero there.

    Args:
        rewards: ``[K, M, n]``.
        next_values: ``[K, M, n]`` values of ``S_{t+1} .. S_{t+n}`` (0 where terminal).
        value: ``[K, M]`` ``v_hat(S_t)``.
        rho: ``[K, M, n]`` ``pi(A_{t+i} | S_{t+i}) / b(A_{t+i} | S_{t+i})``.
        gamma: Discount.
        stops: ``[K, M, n]`` bool window ends (None: only at the last step).

    Returns:
        ``[K, M]`` returns.
    """
    n = rewards.shape[-1]
    g = next_values[..., n - 1]
    for i in range(n - 1, -1, -1):
        if i < n - 1 and stops is not None:
            g = torch.where(stops[..., i], next_values[..., i], g)
        here = value if i == 0 else next_values[..., i - 1]
        g = rho[..., i] * (rewards[..., i] + gamma * g) + (1.0 - rho[..., i]) * here
    return g


def semi_gradient_step(
    w: torch.Tensor,
    x: torch.Tensor,
    error: torch.Tensor,
    alpha: Step,
    weight: torch.Tensor | None = None,
) -> torch.Tensor:
    """The general semi-gradient update ``w + alpha mean_m(weight * error * x)`` (eq. 9.7).

    ``error`` is ``U_t - v_hat(S_t)`` for the rule's target ``U_t``; ``weight`` an importance
    ratio or emphasis (11.2, 11.26).

    Args:
        w: ``[K, F]`` weights.
        x: ``[K, M, F]`` gradients of ``v_hat(S_t)`` (the features, for a linear ``v_hat``).
        error: ``[K, M]``.
        alpha: Step size (float or ``[K]``).
        weight: ``[K, M]`` per-transition factors (None: 1).

    Returns:
        ``[K, F]`` new weights.
    """
    coef = error if weight is None else weight * error
    return w + _per_member(alpha, w) * _mean_transitions(coef.unsqueeze(-1) * x)


def _action_step(
    w: torch.Tensor,
    parts: list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]],
    alpha: Step,
) -> torch.Tensor:
    """``w + alpha mean_m sum_parts coef e_a (x) x`` for ``[K, A, F]`` stacked weights.

    Each part is ``(action [K, M], coef [K, M], x [K, M, F])``. The increments are added into
    zeros in one scatter (``index_add_``, in order: part by part, then transition by
    transition); every row ``k * A + a`` receives member ``k``'s increments only, in the order a
    one-member call adds them.
    """
    k, a, f = w.shape
    m = parts[0][0].shape[1]
    base = (torch.arange(k, device=w.device) * a).unsqueeze(-1)  # [K, 1]
    index = torch.cat([(base + act).reshape(-1) for act, _, _ in parts])
    source = torch.cat([(coef.unsqueeze(-1) * x).reshape(-1, f) for _, coef, x in parts])
    total = torch.zeros(k * a, f, dtype=w.dtype, device=w.device)
    total.index_add_(0, index, source)
    return w + _per_member(alpha, w) * (total.view(k, a, f) / m)


# ---------------------------------------------------------------------- ch. 9: prediction
def gradient_mc(
    w: torch.Tensor,
    x: torch.Tensor,
    returns: torch.Tensor,
    alpha: Step,
    value: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Gradient Monte Carlo: ``w += alpha (G_t - v_hat(S_t)) grad v_hat(S_t)`` (eq. 9.5, 9.3).

    Converges to the minimizer of ``VE`` weighted by the on-policy distribution (with
    decreasing step sizes): ``objectives.best_approximation``.

    Args:
        w: ``[K, F]`` weights.
        x: ``[K, M, F]`` features (gradients) of ``S_t``.
        returns: ``[K, M]`` complete returns ``G_t`` (``n_step_return`` to the episode's end).
        alpha: Step size.
        value: ``[K, M]`` ``v_hat(S_t)`` (None: ``linear_value(w, x)``).

    Returns:
        ``(w', error)``: new weights ``[K, F]`` and ``G_t - v_hat(S_t)`` ``[K, M]``.
    """
    _check(x, returns.shape, "x")
    value = linear_value(w, x) if value is None else value
    error = returns - value
    return semi_gradient_step(w, x, error, alpha), error


def semi_gradient_td(
    w: torch.Tensor,
    x: torch.Tensor,
    reward: torch.Tensor,
    next_value: torch.Tensor,
    gamma: float,
    alpha: Step,
    continues: torch.Tensor | None = None,
    value: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Semi-gradient TD(0): ``w += alpha delta_t grad v_hat(S_t)`` (9.3's algorithm, eq. 9.7).

    Linear and on-policy it converges to the TD fixed point ``objectives.td_fixed_point``
    (9.4).

    Args:
        w: ``[K, F]`` weights.
        x: ``[K, M, F]`` features (gradients) of ``S_t``.
        reward: ``[K, M]`` ``R_{t+1}``.
        next_value: ``[K, M]`` ``v_hat(S_{t+1})`` from the same weights.
        gamma: Discount.
        alpha: Step size.
        continues: ``[K, M]`` 0 where ``S_{t+1}`` is terminal (None: never).
        value: ``[K, M]`` ``v_hat(S_t)`` (None: ``linear_value(w, x)``).

    Returns:
        ``(w', delta)``: ``[K, F]`` and the TD errors ``[K, M]``.
    """
    _check(x, reward.shape, "x")
    value = linear_value(w, x) if value is None else value
    delta = td_error(reward, value, next_value, gamma, continues)
    return semi_gradient_step(w, x, delta, alpha), delta


def n_step_td(
    w: torch.Tensor,
    x: torch.Tensor,
    rewards: torch.Tensor,
    next_values: torch.Tensor,
    gamma: float,
    alpha: Step,
    stops: torch.Tensor | None = None,
    value: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """n-step semi-gradient TD: ``w += alpha (G_{t:t+n} - v_hat(S_t)) grad v_hat(S_t)`` (9.15).

    ``n = 1`` is ``semi_gradient_td``; a window that reaches the episode's end (a terminal stop,
    bootstrap 0) gives the Monte Carlo return, i.e. ``gradient_mc``: the n-step rules
    interpolate between the two (7.1, 9.5).

    Args:
        w: ``[K, F]``.
        x: ``[K, M, F]`` features (gradients) of ``S_t``.
        rewards: ``[K, M, n]`` ``R_{t+1} .. R_{t+n}``.
        next_values: ``[K, M, n]`` ``v_hat(S_{t+1}) .. v_hat(S_{t+n})`` (0 where terminal).
        gamma: Discount.
        alpha: Step size.
        stops: ``[K, M, n]`` window ends (see ``n_step_return``).
        value: ``[K, M]`` ``v_hat(S_t)`` (None: ``linear_value(w, x)``).

    Returns:
        ``(w', error)``: ``[K, F]`` and ``G - v_hat(S_t)`` ``[K, M]``.
    """
    _check(x, rewards.shape[:2], "x")
    value = linear_value(w, x) if value is None else value
    error = n_step_return(rewards, next_values, gamma, stops) - value
    return semi_gradient_step(w, x, error, alpha), error


def lstd_accumulate(
    a: torch.Tensor,
    b: torch.Tensor,
    x: torch.Tensor,
    reward: torch.Tensor,
    next_x: torch.Tensor,
    gamma: float,
    continues: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """LSTD's sums: ``A += sum_m x_m (x_m - gamma x'_m)^T``, ``b += sum_m R_m x_m`` (eq. 9.20).

    The sums (not means) of every transition seen; ``lstd_weights`` solves for ``w``. Each
    member's ``[F, F]`` product is one matrix product on that member's rows alone.

    Args:
        a: ``[K, F, F]`` running ``A`` (zeros to start).
        b: ``[K, F]`` running ``b``.
        x: ``[K, M, F]`` features of ``S_t``.
        reward: ``[K, M]``.
        next_x: ``[K, M, F]`` features of ``S_{t+1}``.
        gamma: Discount.
        continues: ``[K, M]`` 0 where ``S_{t+1}`` is terminal (its features then drop out).

    Returns:
        ``(a', b')``.
    """
    _check(x, reward.shape, "x")
    boot = next_x if continues is None else next_x * continues.unsqueeze(-1)
    d = x - gamma * boot
    outer = torch.stack([xk.clone().T @ dk.clone() for xk, dk in zip(x, d, strict=True)])
    return a + outer, b + _sum_last((reward.unsqueeze(-1) * x).transpose(1, 2))


def lstd_weights(a: torch.Tensor, b: torch.Tensor, ridge: float) -> torch.Tensor:
    """LSTD's weights ``w = (A + ridge I)^-1 b`` (eq. 9.21, ``A_hat`` with ``epsilon I``).

    With the sums of ``lstd_accumulate`` over on-policy data, ``w`` tends to the TD fixed
    point (9.4): ``A / t`` and ``b / t`` tend to ``objectives.td_system``'s ``A`` and ``b``,
    and the ridge's pull shrinks as ``ridge / t``.

    Args:
        a: ``[K, F, F]``.
        b: ``[K, F]``.
        ridge: ``epsilon > 0`` (a small multiple of the identity keeps early ``A`` invertible).

    Returns:
        ``[K, F]`` weights (member by member).
    """
    eye = torch.eye(a.shape[-1], dtype=a.dtype, device=a.device)
    return torch.stack(
        [
            torch.linalg.solve(ak.clone() + ridge * eye, bk.clone())
            for ak, bk in zip(a, b, strict=True)
        ]
    )


# ---------------------------------------------------------------------- ch. 11: off-policy
def off_policy_td(
    w: torch.Tensor,
    x: torch.Tensor,
    reward: torch.Tensor,
    next_value: torch.Tensor,
    rho: torch.Tensor,
    gamma: float,
    alpha: Step,
    continues: torch.Tensor | None = None,
    value: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Semi-gradient off-policy TD(0): ``w += alpha rho_t delta_t grad v_hat(S_t)`` (eq. 11.2).

    ``rho_t = pi(A_t | S_t) / b(A_t | S_t)`` (eq. 11.1); it diverges on Baird's counterexample
    (11.2, the deadly triad).

    Args:
        w: ``[K, F]``.
        x: ``[K, M, F]``.
        reward: ``[K, M]``.
        next_value: ``[K, M]`` ``v_hat(S_{t+1})``.
        rho: ``[K, M]`` importance ratios.
        gamma: Discount.
        alpha: Step size.
        continues: ``[K, M]`` 0 where ``S_{t+1}`` is terminal.
        value: ``[K, M]`` ``v_hat(S_t)`` (None: linear).

    Returns:
        ``(w', delta)``.
    """
    _check(x, reward.shape, "x")
    value = linear_value(w, x) if value is None else value
    delta = td_error(reward, value, next_value, gamma, continues)
    return semi_gradient_step(w, x, delta, alpha, weight=rho), delta


def off_policy_n_step_td(
    w: torch.Tensor,
    x: torch.Tensor,
    rewards: torch.Tensor,
    next_values: torch.Tensor,
    rho: torch.Tensor,
    gamma: float,
    alpha: Step,
    stops: torch.Tensor | None = None,
    value: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """n-step semi-gradient off-policy TD with per-decision importance sampling (7.4, 11.1).

    ``w += alpha (G_{t:t+n} - v_hat(S_t)) grad v_hat(S_t)`` with the per-decision return of
    eq. 7.13 (``per_decision_return``), the state-value form of eq. 11.6 whose ratios each
    weight their own step. ``n = 1`` equals ``off_policy_td``.

    Args:
        w: ``[K, F]``.
        x: ``[K, M, F]``.
        rewards: ``[K, M, n]``.
        next_values: ``[K, M, n]`` values of ``S_{t+1} .. S_{t+n}`` (0 where terminal).
        rho: ``[K, M, n]`` ratios of ``A_t .. A_{t+n-1}``.
        gamma: Discount.
        alpha: Step size.
        stops: ``[K, M, n]`` window ends.
        value: ``[K, M]`` ``v_hat(S_t)`` (None: linear).

    Returns:
        ``(w', error)``: ``[K, F]`` and ``G - v_hat(S_t)`` ``[K, M]``.
    """
    _check(x, rewards.shape[:2], "x")
    value = linear_value(w, x) if value is None else value
    error = per_decision_return(rewards, next_values, value, rho, gamma, stops) - value
    return semi_gradient_step(w, x, error, alpha), error


def tdc(
    w: torch.Tensor,
    v: torch.Tensor,
    x: torch.Tensor,
    reward: torch.Tensor,
    next_x: torch.Tensor,
    gamma: float,
    alpha: Step,
    beta: Step,
    rho: torch.Tensor | None = None,
    continues: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """TDC (GTD(0)), linear: gradient correction toward ``PBE = 0`` (Sutton & Barto 11.7).

    ``w += alpha rho (delta x - gamma x' (x^T v))``, ``v += beta rho (delta - v^T x) x``: ``v``
    tracks the least-squares solution of ``x^T v ~ delta``; on Baird's counterexample the
    PBE falls towards zero where semi-gradient TD diverges.

    Args:
        w: ``[K, F]`` primary weights.
        v: ``[K, F]`` secondary weights.
        x: ``[K, M, F]`` features of ``S_t``.
        reward: ``[K, M]``.
        next_x: ``[K, M, F]`` features of ``S_{t+1}``.
        gamma: Discount.
        alpha: Step size of ``w``.
        beta: Step size of ``v``.
        rho: ``[K, M]`` importance ratios (None: on-policy).
        continues: ``[K, M]`` 0 where ``S_{t+1}`` is terminal.

    Returns:
        ``(w', v', delta)``.
    """
    _check(x, reward.shape, "x")
    boot = next_x if continues is None else next_x * continues.unsqueeze(-1)
    delta = reward + gamma * linear_value(w, boot) - linear_value(w, x)
    xv = linear_value(v, x)
    w_part = delta.unsqueeze(-1) * x - (gamma * xv).unsqueeze(-1) * boot
    v_part = (delta - xv).unsqueeze(-1) * x
    if rho is not None:
        w_part, v_part = rho.unsqueeze(-1) * w_part, rho.unsqueeze(-1) * v_part
    new_w = w + _per_member(alpha, w) * _mean_transitions(w_part)
    new_v = v + _per_member(beta, v) * _mean_transitions(v_part)
    return new_w, new_v, delta


def gtd2(
    w: torch.Tensor,
    v: torch.Tensor,
    x: torch.Tensor,
    reward: torch.Tensor,
    next_x: torch.Tensor,
    gamma: float,
    alpha: Step,
    beta: Step,
    rho: torch.Tensor | None = None,
    continues: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """GTD2, linear: ``w += alpha rho (x - gamma x') (x^T v)``, ``v`` as in TDC (11.7).

    Args:
        w: ``[K, F]`` primary weights.
        v: ``[K, F]`` secondary weights.
        x: ``[K, M, F]``.
        reward: ``[K, M]``.
        next_x: ``[K, M, F]``.
        gamma: Discount.
        alpha: Step size of ``w``.
        beta: Step size of ``v``.
        rho: ``[K, M]`` importance ratios (None: on-policy).
        continues: ``[K, M]`` 0 where ``S_{t+1}`` is terminal.

    Returns:
        ``(w', v', delta)``.
    """
    _check(x, reward.shape, "x")
    boot = next_x if continues is None else next_x * continues.unsqueeze(-1)
    delta = reward + gamma * linear_value(w, boot) - linear_value(w, x)
    xv = linear_value(v, x)
    w_part = xv.unsqueeze(-1) * (x - gamma * boot)
    v_part = (delta - xv).unsqueeze(-1) * x
    if rho is not None:
        w_part, v_part = rho.unsqueeze(-1) * w_part, rho.unsqueeze(-1) * v_part
    new_w = w + _per_member(alpha, w) * _mean_transitions(w_part)
    new_v = v + _per_member(beta, v) * _mean_transitions(v_part)
    return new_w, new_v, delta


def emphatic_td(
    w: torch.Tensor,
    x: torch.Tensor,
    reward: torch.Tensor,
    next_value: torch.Tensor,
    rho: torch.Tensor,
    follow_on: torch.Tensor,
    gamma: float,
    alpha: Step,
    interest: torch.Tensor | float = 1.0,
    continues: torch.Tensor | None = None,
    value: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Emphatic TD(0): ``w += alpha M_t rho_t delta_t grad v_hat(S_t)`` (Sutton & Barto 11.8).

    The emphasis ``M_t = gamma rho_{t-1} M_{t-1} + I_t`` (with interest ``I_t``) re-weights the
    off-policy updates towards the on-policy distribution's.

    Args:
        w: ``[K, F]``.
        x: ``[K, M, F]``.
        reward: ``[K, M]``.
        next_value: ``[K, M]`` ``v_hat(S_{t+1})``.
        rho: ``[K, M]`` ``rho_t``.
        follow_on: ``[K, M]`` ``rho_{t-1} M_{t-1}`` of each stream, the carry this function
            returned for the stream's previous transition (0 at an episode's first step).
        gamma: Discount.
        alpha: Step size.
        interest: ``I_t`` (``[K, M]`` or a float; 1: every state of interest).
        continues: ``[K, M]`` 0 where ``S_{t+1}`` is terminal.
        value: ``[K, M]`` ``v_hat(S_t)`` (None: linear).

    Returns:
        ``(w', delta, carry)``: new weights, TD errors and ``rho_t M_t`` ``[K, M]``, the next
        call's ``follow_on`` (reset it to 0 where an episode starts).
    """
    _check(x, reward.shape, "x")
    value = linear_value(w, x) if value is None else value
    emphasis = gamma * follow_on + interest
    delta = td_error(reward, value, next_value, gamma, continues)
    new_w = semi_gradient_step(w, x, delta, alpha, weight=emphasis * rho)
    return new_w, delta, rho * emphasis


# ---------------------------------------------------------------------- control (ch. 10-11)
def semi_gradient_q_learning(
    w: torch.Tensor,
    x: torch.Tensor,
    action: torch.Tensor,
    reward: torch.Tensor,
    next_values: torch.Tensor,
    next_mask: torch.Tensor,
    gamma: float,
    alpha: Step,
    continues: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Semi-gradient Q-learning with linear features (11.1's off-policy control, 11.3's triad).

    ``delta = R + gamma max_{a' allowed} q(S', a') - q(S, A)``, ``w[A] += alpha delta x(S)``.

    Args:
        w: ``[K, A, F]`` weights.
        x: ``[K, M, F]`` features of ``S_t``.
        action: ``[K, M]`` int64 ``A_t``.
        reward: ``[K, M]``.
        next_values: ``[K, M, A]`` ``q(S_{t+1}, .)`` (``action_values(w, next_x)``).
        next_mask: ``[K, M, A]`` bool allowed actions at ``S_{t+1}`` (at least one a row,
            except where ``S_{t+1}`` is terminal).
        gamma: Discount.
        alpha: Step size.
        continues: ``[K, M]`` 0 where ``S_{t+1}`` is terminal.

    Returns:
        ``(w', delta)``.
    """
    _check(x, reward.shape, "x")
    best = _terminal_safe(next_values.masked_fill(~next_mask, float("-inf")).amax(-1), continues)
    delta = td_error(reward, _taken_value(w, x, action), best, gamma, continues)
    return _action_step(w, [(action, delta, x)], alpha), delta


def greedy_gq(
    w: torch.Tensor,
    u: torch.Tensor,
    x: torch.Tensor,
    action: torch.Tensor,
    reward: torch.Tensor,
    next_x: torch.Tensor,
    next_mask: torch.Tensor,
    gamma: float,
    alpha: Step,
    beta: Step,
    continues: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Greedy-GQ (Maei, Szepesvari, Bhatnagar & Sutton 2010), linear, lambda = 0.

    With ``phi = e_A (x) x(S)``, the greedy target action ``a* = argmax_{a' allowed}
    q(S', a')`` (ties: the lowest) and ``phi' = e_{a*} (x) x(S')``:

        delta = R + gamma q(S', a*) - q(S, A),
        w += alpha (delta phi - gamma (u^T phi) phi'),
        u += beta (delta - u^T phi) phi.

    Args:
        w: ``[K, A, F]`` action-value weights (``theta`` in the paper).
        u: ``[K, A, F]`` secondary weights (``w`` in the paper).
        x: ``[K, M, F]`` features of ``S_t``.
        action: ``[K, M]`` int64 ``A_t``.
        reward: ``[K, M]``.
        next_x: ``[K, M, F]`` features of ``S_{t+1}``.
        next_mask: ``[K, M, A]`` bool allowed actions at ``S_{t+1}``.
        gamma: Discount.
        alpha: Step size of ``w``.
        beta: Step size of ``u``.
        continues: ``[K, M]`` 0 where ``S_{t+1}`` is terminal.

    Returns:
        ``(w', u', delta)``.
    """
    _check(x, reward.shape, "x")
    q_next = action_values(w, next_x).masked_fill(~next_mask, float("-inf"))
    best_value, best = q_next.max(-1)
    best_value = _terminal_safe(best_value, continues)
    delta = td_error(reward, _taken_value(w, x, action), best_value, gamma, continues)
    u_phi = _taken_value(u, x, action)
    boot = next_x if continues is None else next_x * continues.unsqueeze(-1)
    new_w = _action_step(w, [(action, delta, x), (best, -gamma * u_phi, boot)], alpha)
    new_u = _action_step(u, [(action, delta - u_phi, x)], beta)
    return new_w, new_u, delta


def n_step_sarsa(
    w: torch.Tensor,
    x: torch.Tensor,
    action: torch.Tensor,
    rewards: torch.Tensor,
    next_values: torch.Tensor,
    gamma: float,
    alpha: Step,
    stops: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Episodic semi-gradient n-step Sarsa (Sutton & Barto 10.2, eqs. 10.4-10.5).

    ``w[A_t] += alpha (G_{t:t+n} - q(S_t, A_t)) x(S_t)`` with ``G`` bootstrapping from
    ``q(S_{t+n}, A_{t+n})`` (``n_step_return``). ``n = 1`` is episodic semi-gradient Sarsa
    (10.1).

    Args:
        w: ``[K, A, F]``.
        x: ``[K, M, F]`` features of ``S_t``.
        action: ``[K, M]`` int64 ``A_t``.
        rewards: ``[K, M, n]``.
        next_values: ``[K, M, n]`` ``q(S_{t+i}, A_{t+i})`` for ``i = 1 .. n`` (0 where
            terminal; an expectation over the policy where truncated, as the caller decides).
        gamma: Discount.
        alpha: Step size.
        stops: ``[K, M, n]`` window ends.

    Returns:
        ``(w', error)``: ``[K, A, F]`` and ``G - q(S_t, A_t)`` ``[K, M]``.
    """
    _check(x, rewards.shape[:2], "x")
    error = n_step_return(rewards, next_values, gamma, stops) - _taken_value(w, x, action)
    return _action_step(w, [(action, error, x)], alpha), error


def differential_n_step_sarsa(
    w: torch.Tensor,
    avg_reward: torch.Tensor,
    x: torch.Tensor,
    action: torch.Tensor,
    rewards: torch.Tensor,
    next_values: torch.Tensor,
    alpha: Step,
    beta: Step,
    stops: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Differential semi-gradient n-step Sarsa (Sutton & Barto 10.5), for continuing tasks.

    ``delta = sum_{i=1..h} (R_{t+i} - R_bar) + q(S_{t+h}, A_{t+h}) - q(S_t, A_t)`` (the
    differential n-step return, eq. 10.14, cut at a stop), ``R_bar += beta delta``, ``w[A_t] +=
    alpha delta x(S_t)``. ``n = 1`` is differential semi-gradient Sarsa (10.3).

    Args:
        w: ``[K, A, F]``.
        avg_reward: ``[K]`` ``R_bar``.
        x: ``[K, M, F]``.
        action: ``[K, M]`` int64.
        rewards: ``[K, M, n]``.
        next_values: ``[K, M, n]`` ``q(S_{t+i}, A_{t+i})``, ``i = 1 .. n``.
        alpha: Step size of ``w``.
        beta: Step size of ``R_bar``.
        stops: ``[K, M, n]`` window ends.

    Returns:
        ``(w', avg_reward', delta)``: ``R_bar`` moves by ``beta`` times the mean of the ``M``
        errors.
    """
    _check(x, rewards.shape[:2], "x")
    excess = rewards - avg_reward.view(-1, 1, 1)
    delta = n_step_return(excess, next_values, 1.0, stops) - _taken_value(w, x, action)
    new_avg = avg_reward + _per_member(beta, avg_reward) * _mean_transitions(delta)
    return _action_step(w, [(action, delta, x)], alpha), new_avg, delta
