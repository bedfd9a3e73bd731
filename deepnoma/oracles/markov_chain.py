"""Exact quantities of a finite Markov chain with rewards: values, visits, stationary weights.

A fixed policy turns an MDP into a Markov chain with transition matrix ``P [S, S]`` (row ``s``:
the distribution of the next state) and an expected reward per step ``r [S]``. This module
computes, exactly up to a stated solver tolerance, what Sutton & Barto's chapters 9-11 measure
an approximation against:

* ``discounted_values``: ``v = r + gamma P v`` (the Bellman equation of a fixed policy, 3.14),
  ``gamma = 1`` included for an episodic chain whose rows lose mass to termination.
* ``expected_visits`` / ``episodic_distribution``: the expected number of visits ``eta`` of
  eqs. 9.2-9.3 (``eta = h + eta P``), to termination or over a fixed number of steps, and its
  normalized form, the on-policy distribution of an episodic task; ``visits_by_step`` gives
  the distribution of each step of a fixed-length episode, ``d_t = d_0 P^t``, whose sum
  ``eta`` is.
* ``recurrent_classes`` and ``stationary_distribution``: the closed communicating classes, their
  periods, and the Cesaro limit ``lim_T (1/T) sum_{t<T} d_0 P^t`` from a start distribution
  ``d_0``: the on-policy distribution of a continuing task (9.2's continuing case). The limit
  exists for every finite chain, periodic or not, with one closed class or several: it is the
  stationary distribution of each closed class, weighted by the probability of ending up in it.

``P`` may be a dense ``torch`` tensor, a ``torch`` sparse (COO or CSR) tensor or a
``scipy.sparse`` matrix; the linear systems are sparse (``scipy.sparse``): a direct LU
factorization up to a few thousand states, BiCGSTAB (then LU) above, every solution checked by
its residual.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, cast

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
import torch
from scipy.sparse import csgraph

__all__ = [
    "RecurrentClasses",
    "as_csr",
    "discounted_values",
    "discounted_visits",
    "episodic_distribution",
    "expected_visits",
    "recurrent_classes",
    "stationary_distribution",
    "visits_by_step",
]

_DIRECT_MAX = 5_000  # systems solved by sparse LU at most this size; Krylov above
_KRYLOV_RESTARTS = 4  # BiCGSTAB runs (each from the last iterate) before the LU fallback
_KRYLOV_ITER = 4_000  # iterations per run
_ROW_TOL = 1e-9  # |row sum - 1| (or excess over 1) accepted as rounding


def as_csr(matrix: Any, substochastic: bool = False) -> sp.csr_array:
    """A transition matrix as a checked ``scipy.sparse`` CSR array (float64).

    Args:
        matrix: ``[S, S]``: a dense or sparse ``torch`` tensor, a numpy array or a
            ``scipy.sparse`` matrix.
        substochastic: Accept rows summing to less than 1 (mass lost to termination).

    Returns:
        The ``[S, S]`` CSR array, duplicates summed.

    Raises:
        ValueError: If it is not square, has a negative or non-finite entry, or a row sum is
            not 1 (above 1 when ``substochastic``).
    """
    if isinstance(matrix, torch.Tensor):
        m = matrix.detach().to("cpu", torch.float64)
        if m.layout == torch.sparse_csr:
            csr = sp.csr_array(
                (m.values().numpy(), m.col_indices().numpy(), m.crow_indices().numpy()),
                shape=_matrix_shape(m),
            )
        elif m.layout == torch.sparse_coo:
            m = m.coalesce()
            i = m.indices().numpy()
            csr = sp.csr_array((m.values().numpy(), (i[0], i[1])), shape=_matrix_shape(m))
        else:
            csr = sp.csr_array(m.numpy())
    elif sp.issparse(matrix):
        # scipy-stubs has no overload for a sparse argument with a dtype (scipy takes it).
        csr = sp.csr_array(matrix, dtype=np.float64)  # type: ignore[call-overload]
    else:
        csr = sp.csr_array(np.asarray(matrix, dtype=np.float64))
    csr.sum_duplicates()
    if csr.ndim != 2 or csr.shape[0] != csr.shape[1]:
        raise ValueError(f"a transition matrix must be square [S, S], got {list(csr.shape)}")
    if not np.isfinite(csr.data).all() or (csr.data < 0).any():
        raise ValueError("a transition matrix needs finite, non-negative entries")
    rows = np.asarray(csr.sum(axis=1)).ravel()
    bad = rows > 1 + _ROW_TOL if substochastic else np.abs(rows - 1) > _ROW_TOL
    if bad.any():
        s = int(np.nonzero(bad)[0][0])
        want = "at most 1" if substochastic else "1"
        raise ValueError(
            f"row {s} of the transition matrix sums to {rows[s]!r}, not {want}: give the "
            "probabilities of the next state (rows over the allowed moves)"
        )
    return csr


def _matrix_shape(m: torch.Tensor) -> tuple[int, int]:
    """The shape of a sparse torch matrix, typed as scipy's ``(M, N)``.

    Not checked here: scipy's constructor rejects a shape of any other length (ValueError).
    """
    return cast("tuple[int, int]", tuple(m.shape))


def _vector(x: Any, n: int, what: str) -> np.ndarray:
    v = (
        x.detach().to("cpu", torch.float64).numpy()
        if isinstance(x, torch.Tensor)
        else np.asarray(x, dtype=np.float64)
    )
    if v.shape != (n,):
        raise ValueError(f"{what} must be [{n}], got {list(v.shape)}")
    if not np.isfinite(v).all():
        raise ValueError(f"{what} has a non-finite entry")
    return v


def _distribution(x: Any, n: int, what: str) -> np.ndarray:
    d = _vector(x, n, what)
    if (d < 0).any() or abs(d.sum() - 1.0) > 1e-9:
        raise ValueError(f"{what} must be a probability vector (>= 0, summing to 1)")
    return d


def _solve(matrix: sp.sparray | sp.spmatrix, rhs: np.ndarray, what: str, tol: float) -> np.ndarray:
    """``matrix @ x = rhs`` for a nonsingular sparse system, checked by its residual.

    Sparse LU up to ``_DIRECT_MAX`` unknowns. Above, BiCGSTAB (restarted from its last iterate
    after a breakdown, a few times), then sparse LU if that fails: slower (tens of seconds at
    40,000 unknowns), but it does not break down. The accepted solution has a small backward
    error: ``max|matrix @ x - rhs| <= tol * (max|rhs| + ||matrix||_inf max|x|)``.

    Raises:
        RuntimeError: If no method reaches the tolerance (a singular or ill-posed system).
    """
    a = sp.csc_array(matrix)
    n = a.shape[0]
    if n == 0:
        return np.zeros(0)
    norm = float(abs(a).sum(axis=1).max())  # abs: elementwise on the stored entries
    scale = float(np.abs(rhs).max())

    def excess(x: np.ndarray) -> float:
        """Residual over its allowed size (accepted when at most 1)."""
        if not np.isfinite(x).all():
            return math.inf
        allowed = tol * (scale + norm * float(np.abs(x).max()))
        return float(np.abs(a @ x - rhs).max()) / max(allowed, 1e-300)

    best = math.inf
    if n > _DIRECT_MAX:
        x = None
        for _ in range(_KRYLOV_RESTARTS):
            # The 2-norm residual relative to the right-hand side's, well inside the bound.
            x, _info = spla.bicgstab(a, rhs, x0=x, rtol=0.1 * tol, atol=0.0, maxiter=_KRYLOV_ITER)
            best = min(best, excess(x))
            if best <= 1.0:
                return x
            if not np.isfinite(x).all():
                x = None
    try:
        x = spla.splu(a).solve(rhs)
        best = min(best, excess(x))
        if best <= 1.0:
            return x
    except RuntimeError:  # an exactly singular factor
        pass
    raise RuntimeError(
        f"{what}: the linear system of {n} unknowns could not be solved to a relative "
        f"residual of {tol:.2g} (best {best * tol:.2g}); is the chain's matrix singular "
        "(gamma = 1 on a chain that never terminates)?"
    )


def discounted_values(
    transition: Any, reward: Any, gamma: float, tol: float = 1e-11
) -> torch.Tensor:
    """The values ``v = r + gamma P v`` of a Markov reward process, ``v = (I - gamma P)^-1 r``.

    Args:
        transition: ``[S, S]`` next-state probabilities (rows may sum to less than 1 where an
            episode can terminate; the lost mass is the termination probability).
        reward: ``[S]`` expected reward of the step taken from each state.
        gamma: Discount in ``[0, 1]``; 1 needs a chain that terminates from every state.
        tol: Relative residual of the solve: ``max|v - r - gamma P v| <= tol (max|r| + (1 +
            gamma) max|v|)``; with ``gamma < 1`` the error in ``v`` is at most that residual
            over ``1 - gamma`` in the sup norm.

    Returns:
        ``[S]`` float64 values.

    Raises:
        ValueError: On a bad matrix, a wrong-length reward or ``gamma`` outside ``[0, 1]``.
        RuntimeError: If ``I - gamma P`` is singular (``gamma = 1`` without termination).
    """
    if not 0.0 <= gamma <= 1.0:
        raise ValueError(f"gamma must be in [0, 1], got {gamma}")
    p = as_csr(transition, substochastic=True)
    n = p.shape[0]
    r = _vector(reward, n, "reward")
    system = sp.identity(n, format="csr") - gamma * p
    return torch.from_numpy(_solve(system, r, "discounted_values", tol))


def discounted_visits(
    transition: Any, weights: Any, gamma: float = 1.0, tol: float = 1e-11
) -> torch.Tensor:
    """Discounted visits ``eta = sum_t gamma^t h P^t``, i.e. ``eta = h + gamma eta P``.

    With ``gamma = 1`` and a start distribution ``h`` these are the expected visits of an
    episode to termination (eq. 9.2); with ``h = mu * i`` the expected emphasis of emphatic TD
    (11.8).

    Args:
        transition: ``[S, S]`` next-state probabilities (substochastic: termination).
        weights: ``[S]`` non-negative start weights ``h``.
        gamma: Discount in ``[0, 1]`` (1 needs termination from every state ``h`` reaches).
        tol: Relative residual of the linear solve.

    Returns:
        ``[S]`` float64.

    Raises:
        ValueError: On bad inputs.
        RuntimeError: If the visits are infinite (``gamma = 1`` without termination).
    """
    if not 0.0 <= gamma <= 1.0:
        raise ValueError(f"gamma must be in [0, 1], got {gamma}")
    p = as_csr(transition, substochastic=True)
    n = p.shape[0]
    h = _vector(weights, n, "weights")
    if (h < 0).any():
        raise ValueError("weights must be non-negative")
    system = sp.identity(n, format="csr") - gamma * sp.csr_array(p.T)
    return torch.from_numpy(_solve(system, h, "discounted_visits", tol))


def expected_visits(
    transition: Any, start: Any, n_steps: int | None = None, tol: float = 1e-11
) -> torch.Tensor:
    """Expected visits ``eta(s)`` of every state in an episode from ``start`` (eq. 9.2).

    ``eta = sum_{t < n_steps} d_0 P^t``: the visits at times ``0 .. n_steps - 1`` (the states in
    which an action is taken). With ``n_steps=None`` the episode runs to termination:
    ``eta = h + eta P`` solved exactly, ``h = start`` (eq. 9.2).

    Args:
        transition: ``[S, S]`` next-state probabilities (substochastic: termination).
        start: ``[S]`` start distribution ``h``.
        n_steps: Steps per episode (truncation), or None for episodes that terminate.
        tol: Relative residual of the linear solve (``n_steps=None``; see ``_solve``).

    Returns:
        ``[S]`` float64 expected visits per episode.

    Raises:
        ValueError: On bad inputs or ``n_steps < 1``.
        RuntimeError: With ``n_steps=None``, if some episode never terminates.
    """
    p = as_csr(transition, substochastic=True)
    n = p.shape[0]
    d = _distribution(start, n, "start")
    if n_steps is None:
        return discounted_visits(p, d, 1.0, tol)
    eta = np.zeros(n)
    for d_t in visits_by_step(p, d, n_steps).numpy():
        eta += d_t
    return torch.from_numpy(eta)


def visits_by_step(transition: Any, start: Any, n_steps: int) -> torch.Tensor:
    """The state distribution of each step of an episode: ``d_t = d_0 P^t``, ``t < n_steps``.

    Row ``t`` is the probability of being in each state at step ``t`` (where the ``t``-th
    action is taken); their sum is ``expected_visits(transition, start, n_steps)``. With a
    substochastic ``P`` the rows lose the mass that terminated.

    Args:
        transition: ``[S, S]`` next-state probabilities (substochastic: termination).
        start: ``[S]`` start distribution ``d_0``.
        n_steps: Steps per episode (``>= 1``).

    Returns:
        ``[n_steps, S]`` float64.

    Raises:
        ValueError: On bad inputs or ``n_steps < 1``.
    """
    p = as_csr(transition, substochastic=True)
    n = p.shape[0]
    d = _distribution(start, n, "start")
    if n_steps < 1:
        raise ValueError(f"n_steps must be >= 1, got {n_steps}")
    pt = sp.csr_array(p.T)
    out = np.zeros((n_steps, n))
    for t in range(n_steps):
        out[t] = d
        d = pt @ d
    return torch.from_numpy(out)


def episodic_distribution(
    transition: Any, start: Any, n_steps: int | None = None, tol: float = 1e-11
) -> torch.Tensor:
    """The on-policy distribution of an episodic task, ``mu = eta / sum(eta)`` (eq. 9.3).

    Args:
        transition: ``[S, S]`` next-state probabilities.
        start: ``[S]`` start distribution.
        n_steps: Steps per episode, or None for episodes that terminate (``expected_visits``).
        tol: Relative residual of the linear solve.

    Returns:
        ``[S]`` float64 probabilities: the share of an episode's time steps spent in each state.
    """
    eta = expected_visits(transition, start, n_steps, tol)
    return eta / eta.sum()


@dataclass(frozen=True)
class RecurrentClasses:
    """The closed communicating classes of a chain (``recurrent_classes``).

    Attributes:
        labels: ``[S]`` int64 class of each state, ``0 .. n_classes - 1`` in the order of each
            class's lowest state, and ``-1`` for the transient states.
        periods: ``[n_classes]`` int64 period of each class (1: aperiodic).
        n_classes: Number of closed classes.
    """

    labels: torch.Tensor
    periods: torch.Tensor
    n_classes: int


def _closed_classes(p: sp.csr_array) -> tuple[np.ndarray, int]:
    """Labels ``[S]`` (``-1`` transient) and the number of closed classes of ``p``'s graph."""
    n = p.shape[0]
    graph = sp.csr_array((p.data > 0, p.indices, p.indptr), shape=p.shape)
    graph.eliminate_zeros()
    # scipy-stubs wants integer or float entries of a sparse graph; scipy takes bool too
    # (validate_graph converts it to float64).
    n_comp, comp = csgraph.connected_components(
        graph,  # type: ignore[arg-type]
        directed=True,
        connection="strong",
    )
    coo = graph.tocoo()
    leaves = np.zeros(n_comp, dtype=bool)
    crossing = comp[coo.row] != comp[coo.col]
    leaves[comp[coo.row[crossing]]] = True
    # A row that loses mass (termination) is not closed either.
    lost = np.asarray(p.sum(axis=1)).ravel() < 1 - _ROW_TOL
    leaves[comp[lost]] = True
    closed = ~leaves
    # Renumber the closed classes by their lowest state.
    first = np.full(n_comp, n, dtype=np.int64)
    np.minimum.at(first, comp, np.arange(n))
    order = np.argsort(np.where(closed, first, n + first), kind="stable")
    rank = np.empty(n_comp, dtype=np.int64)
    rank[order] = np.arange(n_comp)
    n_closed = int(closed.sum())
    labels = np.where(closed[comp], rank[comp], -1)
    return labels, n_closed


def recurrent_classes(transition: Any) -> RecurrentClasses:
    """The closed communicating classes of a chain and their periods.

    A state is recurrent when its strongly connected component has no edge leaving it (and
    loses no mass to termination). The period of a class is the gcd of ``level(i) + 1 -
    level(j)`` over its edges ``i -> j``, with ``level`` the breadth-first distance from the
    class's lowest state.

    Args:
        transition: ``[S, S]`` next-state probabilities (substochastic accepted).

    Returns:
        The ``RecurrentClasses``.
    """
    p = as_csr(transition, substochastic=True)
    labels, n_closed = _closed_classes(p)
    periods = np.zeros(n_closed, dtype=np.int64)
    if n_closed:
        roots = np.array([int(np.nonzero(labels == c)[0][0]) for c in range(n_closed)])
        graph = sp.csr_array((np.ones_like(p.data), p.indices, p.indptr), shape=p.shape)
        level = csgraph.dijkstra(
            graph, directed=True, indices=roots, unweighted=True, min_only=True
        )
        coo = p.tocoo()
        inside = (labels[coo.row] >= 0) & (coo.data > 0)
        i, j = coo.row[inside], coo.col[inside]
        diff = np.abs(level[i] + 1 - level[j]).astype(np.int64)
        for c in range(n_closed):
            periods[c] = int(np.gcd.reduce(diff[labels[i] == c]))
    return RecurrentClasses(torch.from_numpy(labels), torch.from_numpy(periods), n_closed)


def stationary_distribution(transition: Any, start: Any, tol: float = 1e-11) -> torch.Tensor:
    """The Cesaro limit ``mu = lim_T (1/T) sum_{t<T} d_0 P^t``: long-run share of time per state.

    Computed exactly: the chain's closed classes (``recurrent_classes``); the stationary
    distribution of each (unique, periodic or not: ``pi_c = pi_c P_c`` with one reference
    state's equation replaced by ``pi_c(ref) = 1``, then normalized); and the probability
    ``a_c`` that the chain from ``start`` ends in class ``c`` (``start`` restricted to the
    transient states, pushed through ``(I - P_TT)^-1``). Then ``mu = sum_c a_c pi_c``. With one
    aperiodic class this is the usual stationary distribution, whatever the start; with several
    classes (or a periodic one) it is the on-policy distribution the chain from ``start``
    actually averages to.

    Args:
        transition: ``[S, S]`` row-stochastic next-state probabilities (no termination).
        start: ``[S]`` start distribution ``d_0``.
        tol: Relative residual of the linear solves.

    Returns:
        ``[S]`` float64 probabilities, zero on the transient states.

    Raises:
        ValueError: On a bad matrix (rows must sum to 1) or start distribution.
    """
    p = as_csr(transition)
    n = p.shape[0]
    d0 = _distribution(start, n, "start")
    labels, n_closed = _closed_classes(p)
    rec = np.nonzero(labels >= 0)[0]
    trans = np.nonzero(labels < 0)[0]
    # Stationary distribution of every closed class at once: the classes' blocks are
    # independent, each with its lowest state as the reference (value 1).
    lab = labels[rec]
    ref = np.zeros(rec.size, dtype=bool)
    ref[np.unique(lab, return_index=True)[1]] = True
    free = np.nonzero(~ref)[0]
    p_rec = p[rec][:, rec]
    system = sp.identity(free.size, format="csr") - sp.csr_array(p_rec[free][:, free].T)
    rhs = np.asarray(p_rec[ref][:, free].sum(axis=0)).ravel() if free.size else np.zeros(0)
    # Each free state's equation receives flow only from its own class's reference: the
    # reference rows belong to different classes, whose blocks never mix.
    x = np.ones(rec.size)
    x[free] = _solve(system, rhs, "stationary_distribution", tol)
    totals = np.bincount(lab, weights=x, minlength=n_closed)
    pi = x / totals[lab]
    # Probability of ending in each class.
    mass = np.bincount(lab, weights=d0[rec], minlength=n_closed)
    if trans.size:
        p_tt = p[trans][:, trans]
        h = _solve(
            sp.identity(trans.size, format="csr") - sp.csr_array(p_tt.T),
            d0[trans],
            "stationary_distribution (absorption)",
            tol,
        )
        into = sp.csr_array(p[trans][:, rec]).T @ h  # [R] flow from the transient part
        mass += np.bincount(lab, weights=into, minlength=n_closed)
    mu = np.zeros(n)
    mu[rec] = mass[lab] * pi
    return torch.from_numpy(mu / mu.sum())
