"""The exact objectives of Sutton & Barto's chapters 9 and 11, computed from the model.

Given a fixed (target) policy's Markov chain ``P [S, S]`` and expected rewards, a discount, a
state weighting ``mu [S]`` (the on-policy distribution, or in the off-policy case the behaviour
policy's) and an approximate value function (a value vector ``v_hat [S]``, or features
``X [S, F]`` and weights ``w [F]`` with ``v_hat = X w``):

* ``value_error``: ``VE(w) = sum_s mu(s) (v_pi(s) - v_hat(s))^2`` (eq. 9.1).
* ``bellman_error_vector`` ``delta_bar = B_pi v_hat - v_hat``, ``(B_pi v)(s) = r_pi(s) +
  gamma sum_s' P(s, s') v(s')`` (eqs. 11.17-11.20), and ``bellman_error``, ``BE =
  ||delta_bar||^2_mu`` (11.21).
* ``projected_bellman_error``: ``PBE = ||Pi delta_bar||^2_mu`` (11.22), with the exact
  mu-weighted projection ``Pi = X (X^T D X)^+ X^T D`` onto the span of the features (11.14),
  computed as a weighted least-squares fit (``projection_weights``), so that rank-deficient
  features (Baird's 8 features on 7 states) are handled.
* ``td_error_objective``: ``TDE = sum_s mu(s) E_pi[delta_t^2 | S_t = s]`` (11.24), the mean
  squared TD error, reward noise included when its variance is given.
* ``best_approximation``: the minimizer of VE, ``Pi v_pi`` (the weights of the mu-weighted
  projection of ``v_pi``), where gradient Monte Carlo converges (9.3).
* ``td_fixed_point``: ``w_TD = A^-1 b``, ``A = X^T D (I - gamma P) X``, ``b = X^T D r_pi``
  (eqs. 9.11-9.12), where linear semi-gradient TD(0) converges on-policy; the minimum-norm
  least-squares solution when ``A`` is singular.
* ``episodic_fixed_point`` and ``episodic_emphasis``: the same fixed points for data that come
  in episodes of a fixed length cut by truncation (the NOMA world's training episodes): the
  expected update summed over the steps ``t`` of an episode, each weighted by its own state
  distribution ``d_t``, with the n-step windows (and Monte Carlo returns) cut where the episode
  is, bootstrapping there or not; and the expected emphasis of emphatic TD whose follow-on
  trace restarts with each episode.
* ``expected_td_update`` (semi-gradient DP, 11.9 weighted by ``mu``) and
  ``expected_tdc_update``: the expected updates of semi-gradient TD(0) and of TDC, one
  synchronous sweep over all states (the right panels of the book's Figures 11.2 and 11.5).

``P`` may be a dense or sparse ``torch`` tensor or a ``scipy.sparse`` matrix (the joint MDP's
``PolicyEvaluation.transition``). The reward enters in one of two forms: ``reward`` ``[S]``, the
expected reward of the step from each state (``r_pi``), for VE, BE, PBE, the fixed point and the
expected updates; and for TDE, whose second moment needs the reward of each transition,
``transition_reward``: ``[S]`` (the reward of the state reached, the NOMA world's and Baird's
convention) or ``[S, S]`` (dense, of each ``(s, s')``). All results are float64.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp
import torch

from deepnoma.oracles.markov_chain import as_csr, discounted_visits

__all__ = [
    "PredictionProblem",
    "bellman_error",
    "bellman_error_vector",
    "best_approximation",
    "emphasis",
    "emphatic_td_fixed_point",
    "episodic_emphasis",
    "episodic_fixed_point",
    "expected_reward",
    "expected_td_update",
    "expected_tdc_update",
    "linear_values",
    "n_step_td_fixed_point",
    "projected_bellman_error",
    "projection_weights",
    "td_error_objective",
    "td_fixed_point",
    "td_system",
    "value_error",
]


def _f64(x: Any) -> torch.Tensor:
    return torch.as_tensor(x).detach().to("cpu", torch.float64)


def _mu(mu: Any, n: int) -> torch.Tensor:
    m = _f64(mu)
    if m.shape != (n,) or bool((m < 0).any()) or not bool(torch.isfinite(m).all()):
        raise ValueError(f"mu must be [{n}] non-negative weights, got {list(m.shape)}")
    return m


def _apply(transition: Any, values: torch.Tensor) -> torch.Tensor:
    """``P @ values`` for ``[S]`` or ``[S, F]`` values (float64)."""
    p = as_csr(transition, substochastic=True)
    if p.shape[1] != values.shape[0]:
        raise ValueError(f"P is {list(p.shape)} but the values have {values.shape[0]} rows")
    return torch.from_numpy(np.asarray(p @ values.numpy()))


def linear_values(features: Any, w: Any) -> torch.Tensor:
    """``v_hat = X w``: features ``[S, F]``, ``[F]`` (``[K, F]``) weights: ``[S]`` (``[K, S]``)."""
    x, w = _f64(features), _f64(w)
    return w @ x.T


def expected_reward(transition: Any, transition_reward: Any) -> torch.Tensor:
    """``r_pi(s) = sum_s' P(s, s') R(s, s')`` from a next-state ``[S]`` or ``[S, S]`` reward."""
    r = _f64(transition_reward)
    p = as_csr(transition, substochastic=True)
    if r.dim() == 1:
        return _apply(p, r)
    if r.shape != tuple(p.shape):
        raise ValueError(f"transition_reward must be [S] or {list(p.shape)}, got {list(r.shape)}")
    return torch.from_numpy(np.asarray(p.multiply(r.numpy()).sum(axis=1)).ravel())


def value_error(v_hat: Any, v_pi: Any, mu: Any) -> float:
    """``VE = sum_s mu(s) (v_pi(s) - v_hat(s))^2`` (eq. 9.1).

    Args:
        v_hat: ``[S]`` approximate values.
        v_pi: ``[S]`` true values.
        mu: ``[S]`` state weighting (a distribution).
    """
    v, t = _f64(v_hat), _f64(v_pi)
    m = _mu(mu, t.shape[0])
    return float((m * (t - v).square()).sum())


def bellman_error_vector(v_hat: Any, transition: Any, reward: Any, gamma: float) -> torch.Tensor:
    """``delta_bar = r_pi + gamma P v_hat - v_hat``: ``[S]`` (eqs. 11.17-11.20).

    Args:
        v_hat: ``[S]`` approximate values.
        transition: ``[S, S]`` ``P_pi`` of the target policy.
        reward: ``[S]`` ``r_pi``, the expected reward of a step.
        gamma: Discount.
    """
    v, r = _f64(v_hat), _f64(reward)
    return r + gamma * _apply(transition, v) - v


def bellman_error(v_hat: Any, transition: Any, reward: Any, gamma: float, mu: Any) -> float:
    """``BE = ||delta_bar||^2_mu = sum_s mu(s) delta_bar(s)^2`` (eq. 11.21)."""
    d = bellman_error_vector(v_hat, transition, reward, gamma)
    return float((_mu(mu, d.shape[0]) * d.square()).sum())


def projection_weights(features: Any, mu: Any, target: Any) -> torch.Tensor:
    """Weights of the mu-weighted projection of ``target`` on the features' span.

    ``argmin_w sum_s mu(s) (target(s) - x(s)^T w)^2``, i.e. ``Pi target = X w`` with ``Pi = X
    (X^T D X)^+ X^T D`` (eq. 11.14): a least-squares fit of ``sqrt(mu) X`` to ``sqrt(mu)
    target`` (LAPACK ``gelsd``). When the features are linearly dependent on the weighted
    states the minimum-norm weights are returned; their projection ``X w`` is unique either way.

    Args:
        features: ``[S, F]`` feature matrix ``X``.
        mu: ``[S]`` state weighting.
        target: ``[S]`` (or ``[S, T]``) values to project.

    Returns:
        ``[F]`` (``[F, T]``) float64 weights.
    """
    x, y = _f64(features), _f64(target)
    if x.dim() != 2 or y.shape[0] != x.shape[0]:
        raise ValueError(f"features must be [S, F] and target [S], got {x.shape} and {y.shape}")
    root = _mu(mu, x.shape[0]).sqrt()
    lhs = root.unsqueeze(-1) * x
    rhs = root * y if y.dim() == 1 else root.unsqueeze(-1) * y
    col = rhs.unsqueeze(-1) if rhs.dim() == 1 else rhs
    w = torch.linalg.lstsq(lhs, col, driver="gelsd").solution
    return w.squeeze(-1) if y.dim() == 1 else w


def projected_bellman_error(
    w: Any, features: Any, transition: Any, reward: Any, gamma: float, mu: Any
) -> float:
    """``PBE = ||Pi delta_bar_w||^2_mu`` (eq. 11.22), with the exact projection.

    Args:
        w: ``[F]`` weights (``v_hat = X w``).
        features: ``[S, F]`` feature matrix ``X`` (for a nonlinear ``v_hat``, the gradient
            matrix at ``w``: the projection on the tangent space).
        transition: ``[S, S]`` ``P_pi`` of the target policy.
        reward: ``[S]`` ``r_pi``.
        gamma: Discount.
        mu: ``[S]`` state weighting (the behaviour policy's distribution off-policy).
    """
    x = _f64(features)
    m = _mu(mu, x.shape[0])
    d = bellman_error_vector(linear_values(x, w), transition, reward, gamma)
    projected = x @ projection_weights(x, m, d)
    return float((m * projected.square()).sum())


def td_error_objective(
    v_hat: Any,
    transition: Any,
    transition_reward: Any,
    gamma: float,
    mu: Any,
    reward_variance: Any = None,
) -> float:
    """``TDE = sum_s mu(s) E_pi[delta_t^2 | S_t = s]`` (eq. 11.24), exactly.

    ``delta_t = R_{t+1} + gamma v_hat(S_{t+1}) - v_hat(S_t)``. With the transition reward given
    per next state (``[S]``): ``E[delta^2 | s] = sum_s' P(s, s') ((R(s') + gamma v_hat(s') -
    v_hat(s))^2 + Var R(s'))``; per ``(s, s')`` pair (``[S, S]``, dense) likewise.

    Args:
        v_hat: ``[S]`` approximate values.
        transition: ``[S, S]`` ``P_pi`` of the target policy.
        transition_reward: ``[S]`` expected reward of reaching each state, or ``[S, S]``
            expected reward of each transition.
        gamma: Discount.
        mu: ``[S]`` state weighting.
        reward_variance: Variance of the reward, shaped as ``transition_reward`` (e.g.
            ``JointMDP.reward_variance``); None counts the reward as deterministic.
    """
    v = _f64(v_hat)
    p = as_csr(transition, substochastic=True)
    m = _mu(mu, v.shape[0])
    r = _f64(transition_reward)
    var = None if reward_variance is None else _f64(reward_variance)
    if r.dim() == 1:
        u = r + gamma * v  # [S'] what reaching s' contributes
        # sum_s' P (u - v(s))^2 = P u^2 - 2 v(s) P u + v(s)^2 (P 1)
        pu, pu2 = _apply(p, u), _apply(p, u.square())
        mass = _apply(p, torch.ones_like(v))
        second = pu2 - 2.0 * v * pu + v.square() * mass
        if var is not None:
            second = second + _apply(p, var)
    else:
        dense = torch.from_numpy(p.toarray())
        if r.shape != dense.shape:
            raise ValueError(f"transition_reward must be [S] or {list(dense.shape)}")
        delta = r + gamma * v.unsqueeze(0) - v.unsqueeze(-1)
        total = delta.square() + (0.0 if var is None else var)
        second = (dense * total).sum(-1)
    return float((m * second).sum())


def best_approximation(features: Any, v_pi: Any, mu: Any) -> torch.Tensor:
    """The weights minimizing ``VE``: the mu-weighted projection of ``v_pi``, ``[F]``.

    Where gradient Monte Carlo converges with decreasing step sizes (9.3); ``X w`` is the best
    linear approximation ``Pi v_pi``.
    """
    return projection_weights(features, mu, v_pi)


def td_fixed_point(
    features: Any, transition: Any, reward: Any, gamma: float, mu: Any
) -> torch.Tensor:
    """The TD fixed point ``w_TD = A^-1 b`` (eqs. 9.11-9.12), ``[F]``.

    ``A = X^T D (I - gamma P) X`` and ``b = X^T D r_pi`` with ``D = diag(mu)``: where linear
    semi-gradient TD(0) converges when ``mu`` is the on-policy distribution (``A`` is then
    positive definite), and where ``PBE = 0`` in general. Solved by least squares (``gelsd``):
    the exact solution when ``A`` is nonsingular, the minimum-norm least-squares one otherwise.

    Args:
        features: ``[S, F]`` feature matrix.
        transition: ``[S, S]`` ``P_pi``.
        reward: ``[S]`` ``r_pi``.
        gamma: Discount.
        mu: ``[S]`` state weighting.
    """
    a, b = td_system(features, transition, reward, gamma, mu)
    return torch.linalg.lstsq(a, b.unsqueeze(-1), driver="gelsd").solution.squeeze(-1)


def td_system(
    features: Any, transition: Any, reward: Any, gamma: float, mu: Any
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(A [F, F], b [F])`` of the TD fixed point (eq. 9.11), ``A = X^T D (X - gamma P X)``."""
    x = _f64(features)
    m = _mu(mu, x.shape[0])
    r = _f64(reward)
    dx = m.unsqueeze(-1) * x  # D X
    a = dx.T @ (x - gamma * _apply(transition, x))
    return a, dx.T @ r


def n_step_td_fixed_point(
    features: Any, transition: Any, reward: Any, gamma: float, mu: Any, n: int
) -> torch.Tensor:
    """The fixed point of linear n-step semi-gradient TD, ``[F]``.

    The expected n-step update (windows cut only by termination) is zero where ``X^T D (G_n -
    X w) = 0`` with ``G_n = sum_{i<n} (gamma P)^i r_pi + (gamma P)^n X w``:

        A_n = X^T D (X - (gamma P)^n X),      b_n = X^T D sum_{i<n} (gamma P)^i r_pi.

    ``n = 1`` is ``td_fixed_point``; as ``n`` grows (``gamma P`` of spectral radius below 1)
    it tends to ``best_approximation``, the Monte Carlo solution.

    Args:
        features: ``[S, F]``.
        transition: ``[S, S]`` ``P_pi`` (substochastic where episodes terminate).
        reward: ``[S]`` ``r_pi``.
        gamma: Discount.
        mu: ``[S]`` state weighting.
        n: Steps ``>= 1``.
    """
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    x = _f64(features)
    m = _mu(mu, x.shape[0])
    ret = _f64(reward).clone()
    term = _f64(reward)
    boot = x
    for i in range(n):
        boot = gamma * _apply(transition, boot)  # (gamma P)^(i+1) X
        if i < n - 1:
            term = gamma * _apply(transition, term)  # (gamma P)^(i+1) r
            ret = ret + term
    dx = m.unsqueeze(-1) * x
    a, b = dx.T @ (x - boot), dx.T @ ret
    return torch.linalg.lstsq(a, b.unsqueeze(-1), driver="gelsd").solution.squeeze(-1)


def emphasis(transition: Any, gamma: float, mu: Any, interest: Any = None) -> torch.Tensor:
    """The expected emphasis ``m [S]`` of emphatic TD(0) under the behaviour distribution.

    ``M_t = gamma rho_{t-1} M_{t-1} + I_t`` (Sutton & Barto 11.8) has the stationary weighting
    ``m = mu * i + gamma P_pi^T m`` (the behaviour's ``mu``, the target's ``P_pi``): ``m =
    (I - gamma P_pi^T)^-1 (mu * i)``.

    Args:
        transition: ``[S, S]`` ``P_pi`` of the target policy.
        gamma: Discount (< 1, or a terminating ``P_pi``).
        mu: ``[S]`` behaviour state distribution.
        interest: ``[S]`` interest ``i(s)`` (None: 1 everywhere).
    """
    p = as_csr(transition, substochastic=True)
    m = _mu(mu, p.shape[0])
    i = torch.ones_like(m) if interest is None else _mu(interest, p.shape[0])
    return discounted_visits(p, m * i, gamma)


def emphatic_td_fixed_point(
    features: Any, transition: Any, reward: Any, gamma: float, mu: Any, interest: Any = None
) -> torch.Tensor:
    """Where emphatic TD(0) converges: the TD fixed point weighted by the emphasis, ``[F]``.

    ``X^T M (I - gamma P_pi) X w = X^T M r_pi`` with ``M = diag(emphasis(...))`` (Sutton &
    Barto 11.8; ``A`` is positive definite for any behaviour policy, which is why ETD is
    stable off-policy).
    """
    weights = emphasis(transition, gamma, mu, interest)
    return td_fixed_point(features, transition, reward, gamma, weights)


def _visits(visits: Any, n: int) -> torch.Tensor:
    d = _f64(visits)
    if d.dim() != 2 or d.shape[1] != n or d.shape[0] < 1:
        raise ValueError(f"visits must be [L, {n}] (one row per step of an episode)")
    if bool((d < 0).any()) or not bool(torch.isfinite(d).all()):
        raise ValueError("visits must be finite and non-negative")
    return d


def episodic_fixed_point(
    features: Any,
    transition: Any,
    reward: Any,
    gamma: float,
    visits: Any,
    n: int | None = 1,
    bootstrap_at_end: bool = True,
) -> torch.Tensor:
    """Where linear n-step TD (or gradient Monte Carlo) settles on truncated episodes, ``[F]``.

    Episodes of ``L`` steps, step ``t`` in state ``S_t ~ d_t`` (``visits[t]``; e.g.
    ``markov_chain.visits_by_step`` of the behaviour policy). The window of ``S_t`` holds
    ``h_t = min(n, L - t)`` steps, cut at the episode's end, and bootstraps from ``v_hat(S_{t +
    h_t})`` unless it reached the end and ``bootstrap_at_end`` is False. The expected update
    summed over the steps of an episode is zero where ``A w = b``:

        A = sum_t X^T D_t (X - c_t (gamma P)^{h_t} X),
        b = sum_t X^T D_t sum_{i<h_t} (gamma P)^i r,

    with ``D_t = diag(d_t)`` and ``c_t`` 0 or 1 as the window bootstraps. Off-policy with
    per-decision importance sampling (eq. 7.13) the expected return is the target policy's,
    so ``P`` and ``r`` are the target's and ``d_t`` the behaviour's. Special cases: ``n = 1``
    is ``td_fixed_point`` with ``mu = sum_t d_t`` (TD(0) bootstraps through the truncation);
    ``n = None`` (windows to the end) without ``bootstrap_at_end`` is gradient Monte Carlo on
    the returns to the end of each episode, whose fixed point is the weighted projection of
    the truncated returns (it is ``best_approximation`` of ``v_pi`` only as ``gamma^L`` tends to
    0). Solved by least squares (``gelsd``), as ``td_fixed_point``.

    Args:
        features: ``[S, F]``.
        transition: ``[S, S]`` ``P_pi`` of the target policy.
        reward: ``[S]`` ``r_pi``.
        gamma: Discount.
        visits: ``[L, S]`` the state distribution of each step of an episode.
        n: Steps of a window (``>= 1``), or None for windows to the episode's end.
        bootstrap_at_end: Whether a window cut by the episode's end bootstraps there (TD
            through a truncation) or not (a Monte Carlo return; a terminal end).

    Returns:
        ``[F]`` float64 weights.
    """
    x = _f64(features)
    d = _visits(visits, x.shape[0])
    length = d.shape[0]
    if n is not None and n < 1:
        raise ValueError(f"n must be >= 1 or None, got {n}")
    horizon = length if n is None else min(n, length)
    r = _f64(reward)
    # (gamma P)^h X and sum_{i<h} (gamma P)^i r for h = 1 .. horizon.
    boot, ret = [], []
    power_x, power_r, total = x, r, torch.zeros_like(r)
    for _ in range(horizon):
        total = total + power_r
        power_x = gamma * _apply(transition, power_x)
        power_r = gamma * _apply(transition, power_r)
        boot.append(power_x)
        ret.append(total)
    f = x.shape[1]
    a = torch.zeros(f, f, dtype=torch.float64)
    b = torch.zeros(f, dtype=torch.float64)
    for t in range(length):
        h = min(horizon, length - t)
        bootstraps = bootstrap_at_end or t + h < length
        dx = d[t].unsqueeze(-1) * x
        a = a + dx.T @ (x - boot[h - 1] if bootstraps else x)
        b = b + dx.T @ ret[h - 1]
    return torch.linalg.lstsq(a, b.unsqueeze(-1), driver="gelsd").solution.squeeze(-1)


def episodic_emphasis(
    transition: Any, gamma: float, visits: Any, interest: Any = None
) -> torch.Tensor:
    """The expected emphasis of emphatic TD(0) summed over a truncated episode, ``[S]``.

    The follow-on trace restarts at each episode's first step (``M_0 = I_0``); step ``t``'s
    expected emphasis weighted by its visits, ``f_t(s) = E[M_t 1{S_t = s}]``, follows ``f_0 =
    d_0 i``, ``f_t = d_t i + gamma P_pi^T f_{t-1}`` (the ``rho_{t-1}`` of the trace turns the
    behaviour's step into the target's). Emphatic TD(0) settles at ``td_fixed_point`` weighted
    by ``m = sum_t f_t``; ``emphasis`` is the continuing task's limit.

    Args:
        transition: ``[S, S]`` ``P_pi`` of the target policy.
        gamma: Discount.
        visits: ``[L, S]`` the behaviour's state distribution of each step of an episode.
        interest: ``[S]`` interest ``i(s)`` (None: 1 everywhere).
    """
    p = as_csr(transition, substochastic=True)
    d = _visits(visits, p.shape[0])
    i = torch.ones(d.shape[1], dtype=torch.float64) if interest is None else _f64(interest)
    pt = sp.csr_array(p.T)
    f = torch.zeros(d.shape[1], dtype=torch.float64)
    total = torch.zeros_like(f)
    for t in range(d.shape[0]):
        f = d[t] * i + gamma * torch.from_numpy(np.asarray(pt @ f.numpy()))
        total = total + f
    return total


def expected_td_update(
    w: Any, features: Any, transition: Any, reward: Any, gamma: float, mu: Any, alpha: float
) -> torch.Tensor:
    """One expected semi-gradient TD(0) update, all states at once ("semi-gradient DP").

    ``w + alpha sum_s mu(s) (E_pi[R + gamma v_hat(S') | s] - v_hat(s)) x(s) = w + alpha X^T D
    delta_bar_w``: eq. 11.9 with the uniform ``1 / |S|`` replaced by ``mu`` (Baird's behaviour
    distribution is uniform, so there they coincide). Off-policy, ``mu`` is the behaviour's
    distribution and ``P`` the target policy's: the expectation of the importance-sampled
    update ``rho_t delta_t x_t`` under the behaviour policy.

    Args:
        w: ``[F]`` weights.
        features: ``[S, F]``.
        transition: ``[S, S]`` ``P_pi``.
        reward: ``[S]`` ``r_pi``.
        gamma: Discount.
        mu: ``[S]`` state weighting.
        alpha: Step size.

    Returns:
        ``[F]`` float64 new weights.
    """
    x, w = _f64(features), _f64(w)
    m = _mu(mu, x.shape[0])
    d = bellman_error_vector(x @ w, transition, reward, gamma)
    return w + alpha * (x.T @ (m * d))


def expected_tdc_update(
    w: Any,
    v: Any,
    features: Any,
    transition: Any,
    reward: Any,
    gamma: float,
    mu: Any,
    alpha: float,
    beta: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """One expected TDC update of both weight vectors, all states at once.

    The expectations under the behaviour distribution ``mu`` of the TDC updates (Sutton &
    Barto 11.7): ``E[rho delta x] = X^T D delta_bar_w`` and ``E[rho x' x^T] = (P X)^T D X``, so

        w' = w + alpha (X^T D delta_bar_w - gamma (P X)^T D X v),
        v' = v + beta (X^T D delta_bar_w - X^T D X v).

    Args:
        w: ``[F]`` primary weights.
        v: ``[F]`` secondary weights.
        features: ``[S, F]``.
        transition: ``[S, S]`` ``P_pi`` of the target policy.
        reward: ``[S]`` ``r_pi``.
        gamma: Discount.
        mu: ``[S]`` behaviour state distribution.
        alpha: Step size of ``w``.
        beta: Step size of ``v``.

    Returns:
        ``(w', v')``, both ``[F]`` float64.
    """
    x, w, v = _f64(features), _f64(w), _f64(v)
    m = _mu(mu, x.shape[0])
    d = bellman_error_vector(x @ w, transition, reward, gamma)
    xd = x.T @ (m * d)
    dxv = m * (x @ v)  # D X v
    px = _apply(transition, x)
    return w + alpha * (xd - gamma * (px.T @ dxv)), v + beta * (xd - x.T @ dxv)


@dataclass(frozen=True)
class PredictionProblem:
    """Everything the exact objectives need for one target policy and one state weighting.

    Attributes:
        transition: ``[S, S]`` ``P_pi`` of the target policy (dense, torch sparse or
            ``scipy.sparse``).
        reward: ``[S]`` ``r_pi``, the expected reward of a step.
        transition_reward: ``[S]`` (reward of the state reached) or ``[S, S]``, for the TDE.
        reward_variance: Its variance, shaped alike, or None (deterministic rewards).
        gamma: Discount.
        mu: ``[S]`` state weighting: the on-policy distribution, or the behaviour policy's
            off-policy.
        v_pi: ``[S]`` the target policy's true values.
    """

    transition: Any
    reward: torch.Tensor
    transition_reward: torch.Tensor
    reward_variance: torch.Tensor | None
    gamma: float
    mu: torch.Tensor
    v_pi: torch.Tensor

    def objectives(
        self, v_hat: torch.Tensor, features: torch.Tensor | None = None
    ) -> dict[str, float]:
        """VE, BE and TDE of ``v_hat [S]``, and PBE when the features (``[S, F]``) are given.

        For a linear ``v_hat = X w`` the PBE projects on the span of ``X``; for a network pass
        its gradient matrix at the current parameters (the projection on the tangent space,
        Sutton & Barto 11.7).
        """
        v = _f64(v_hat)
        out = {
            "VE": value_error(v, self.v_pi, self.mu),
            "BE": bellman_error(v, self.transition, self.reward, self.gamma, self.mu),
            "TDE": td_error_objective(
                v,
                self.transition,
                self.transition_reward,
                self.gamma,
                self.mu,
                self.reward_variance,
            ),
        }
        if features is not None:
            x = _f64(features)
            m = _mu(self.mu, x.shape[0])
            d = bellman_error_vector(v, self.transition, self.reward, self.gamma)
            projected = x @ projection_weights(x, m, d)
            out["PBE"] = float((m * projected.square()).sum())
        return out

    def best_approximation(self, features: torch.Tensor) -> torch.Tensor:
        """``[F]`` weights of the best linear approximation (``best_approximation``)."""
        return best_approximation(features, self.v_pi, self.mu)

    def td_fixed_point(self, features: torch.Tensor) -> torch.Tensor:
        """``[F]`` weights of the TD fixed point under ``mu`` (``td_fixed_point``)."""
        return td_fixed_point(features, self.transition, self.reward, self.gamma, self.mu)
