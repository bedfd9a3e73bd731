"""The tabular learners' sequential loops, compiled: the paper's steps 2.c.i-vii, slot by slot.

``central_loop`` is ``central_q`` and ``decentral_loop`` is ``decentral_q`` (with eq. (21)) and
``independent_q`` (without it), each in sequential mode: per slot, every member's
epsilon-greedy action from its ``CounterStream`` (``EpsilonGreedy`` with counter streams), one
env slot of its copy (``deepnoma.compiled.world``), the Q-learning update of that transition
(``deepnoma.agents.tabular_ops.apply_sequentially`` of one transition), the row tables patched
(``RowMaxTables.patch``), and a new episode where one ended. Every array is the learner's or
the simulator's own memory (numpy views of their tensors), updated in place, so that after a
call the learner and the env are exactly where their torch loop would have left them
(``deepnoma.training.sequential.SequentialLoop``; tested bit for bit).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from deepnoma.compiled.streams import counter_word, uniform24
from deepnoma.compiled.world import World, new_episode, slot

__all__ = ["Copies", "Counts", "Outputs", "QTables", "Steps", "central_loop", "decentral_loop"]

_CLAMP = 1.0 - 1e-15  # apply_sequentially's largest step inside a logarithm


class Copies(NamedTuple):
    """The K members' env copies (the simulator's state, in place).

    Attributes:
        cells: ``[K, N]`` int64 cells.
        slots: ``[K]`` int64 slots of the episodes.
        keys: ``[K]`` uint64 stream keys (``mix64`` of the copy seeds).
        draws: ``[K]`` int64 draws each stream has made.
    """

    cells: np.ndarray
    slots: np.ndarray
    keys: np.ndarray
    draws: np.ndarray


class QTables(NamedTuple):
    """The K members' tables, counters and exploration streams (the learner's, in place).

    Attributes:
        q: ``[K * R, W]`` tables (float32 or float64): rows ``k R + r`` of member k.
        forbidden: ``[R', W]`` bool entries no policy may choose, of a row's mask row
            (``central_q``: the joint state; the decentralized ones: the cell, ``r mod G``).
        row_max: ``[K * R]`` each row's masked max; ``row_arg``: its first arg-max (int64).
        row_arg: See ``row_max``.
        visits: ``[K * R * W]`` int64 update counts of the entries.
        updates: ``[K]`` int64 updates of each member.
        explore_keys: ``[K]`` uint64 exploration stream keys; ``explore_draws``: their counts.
        explore_draws: See ``explore_keys``.
    """

    q: np.ndarray
    forbidden: np.ndarray
    row_max: np.ndarray
    row_arg: np.ndarray
    visits: np.ndarray
    updates: np.ndarray
    explore_keys: np.ndarray
    explore_draws: np.ndarray


class Steps(NamedTuple):
    """The update's step sizes and discount.

    Attributes:
        schedule: 0 for a constant step size, 1 for the visit-count schedule.
        alpha: The (first) step size.
        power: The visit schedule's exponent.
        floor: The visit schedule's smallest step.
        gamma: ``[1]`` the discount in the tables' dtype (torch multiplies in it).
        keep: ``[N]`` float64 ``apply_sequentially``'s kept fraction of each of a slot's
            entries under the constant step (``deepnoma.agents.compiled_loop.keep_factors``).
    """

    schedule: int
    alpha: float
    power: float
    floor: float
    gamma: np.ndarray
    keep: np.ndarray


class Outputs(NamedTuple):
    """What each slot gives the trainer's bookkeeping, ``[K, T]`` each.

    Attributes:
        reward: float32 eq. (7) rewards.
        sum_rate: float32 sum-rates.
        collision: bool.
        done: bool episode ends.
        td: float64 mean ``|target - Q(s, a)|`` of the slot's updates.
        scaled: float64 mean (scaled) per-UAV reward (the decentralized learners).
        seen: float64 distinct joint states counted (``decentral_q``).
    """

    reward: np.ndarray
    sum_rate: np.ndarray
    collision: np.ndarray
    done: np.ndarray
    td: np.ndarray
    scaled: np.ndarray
    seen: np.ndarray


class Counts(NamedTuple):
    """Eq. (21)'s frequency tables (``decentral_q``'s, in place).

    Attributes:
        scale: Whether the rewards are scaled (False: ``independent_q``; the counts unused).
        joint: ``[K * G^N]`` int64 how often each joint state was the next one.
        marginal: ``[K * N * G]`` int64 how often UAV i was at each cell.
        seen: ``[K]`` int64 distinct joint states counted.
    """

    scale: bool
    joint: np.ndarray
    marginal: np.ndarray
    seen: np.ndarray


@njit(cache=True)
def _pick_allowed(allowed: np.ndarray, cell: np.int64, a: int, u: np.float32) -> np.int64:
    """``pick_masked``: the ``floor(u * count)``-th allowed move of a cell (float32 product)."""
    count = 0
    for move in range(a):
        if allowed[cell * a + move]:
            count += 1
    rank = np.int64(np.float32(u) * np.float32(count))
    seen = 0
    for move in range(a):
        if allowed[cell * a + move]:
            if seen == rank:
                return np.int64(move)
            seen += 1
    return np.int64(0)


@njit(cache=True)
def _patch_row(t: QTables, row: np.int64, mask_row: np.int64) -> None:
    """``RowMaxTables.patch`` of one row: its masked max and first arg-max."""
    top = -np.inf
    arg = 0
    for j in range(t.q.shape[1]):
        v = -np.inf if t.forbidden[mask_row, j] else t.q[row, j]
        if v > top:
            top = v
            arg = j
    t.row_max[row] = top
    t.row_arg[row] = arg


@njit(cache=True)
def _step_size(t: QTables, steps: Steps, entry: np.int64) -> float:
    """``step_sizes``: the step of one update of ``entry``; counts the update."""
    t.visits[entry] += 1
    if steps.schedule == 0:
        return steps.alpha
    n = np.float64(t.visits[entry])
    inverse = 1.0 / n if steps.power == 1.0 else n ** (-steps.power)  # torch's pow(-1) divides
    return max(steps.alpha * inverse, steps.floor)


@njit(cache=True)
def _joint(cells: np.ndarray, k: int, g: int) -> np.int64:
    s = np.int64(0)
    for i in range(cells.shape[1]):
        s = s * g + cells[k, i]
    return s


@njit(cache=True)
def _torch_mean(x: np.ndarray) -> float:
    """Torch's mean of a vector of up to 4 entries: its sum left to right over the length.

    In the vector's dtype (torch's float32 mean divides a float32 sum by a float32 count).
    """
    count = np.empty(1, dtype=x.dtype)
    count[0] = x.shape[0]
    acc = x[0]
    for i in range(1, x.shape[0]):
        acc += x[i]
    return acc / count[0]


@njit(cache=True)
def _slot_end(
    world: World,
    copies: Copies,
    out: Outputs,
    k: int,
    t: int,
    central: np.float32,
    s: np.float32,
    c: bool,
) -> None:
    """Record slot ``t`` of member ``k`` and start a new episode where one ended."""
    copies.slots[k] += 1
    out.reward[k, t] = central
    out.sum_rate[k, t] = s
    out.collision[k, t] = c
    done = copies.slots[k] >= world.episode_length
    out.done[k, t] = done
    if done:
        g = world.keys.shape[0] // copies.cells.shape[1]
        new_episode(world.fixed_start, g, copies.keys, copies.draws, copies.slots, copies.cells, k)


@njit(cache=True)
def central_loop(
    epsilon: np.ndarray,
    world: World,
    copies: Copies,
    tables: QTables,
    steps: Steps,
    out: Outputs,
) -> None:
    """``len(epsilon)`` slots of ``central_q`` in sequential mode for K members.

    Args:
        epsilon: ``[T]`` float64 epsilon of each slot (``epsilon_at`` of its env step).
        world: The scenario's tables.
        copies: The members' env copies (one each).
        tables: The members' joint tables ``[K * G^N, A^N]`` and what goes with them.
        steps: The step sizes and discount.
        out: Filled with each slot's outcome.
    """
    members, n = copies.cells.shape
    g = world.keys.shape[0] // n
    a = world.next_cell.shape[0] // g
    joint_actions = tables.q.shape[1]
    states = tables.forbidden.shape[0]
    rate = np.empty(n, dtype=np.float32)
    per_uav = np.empty(n, dtype=np.float32)
    users = np.empty(world.threshold.shape[0], dtype=np.bool_)
    assoc = np.empty(world.threshold.shape[0], dtype=np.int64)
    moves = np.empty(n, dtype=np.int64)
    value = np.empty(1, dtype=tables.q.dtype)  # a scalar in the tables' dtype (cast on store)
    gamma = steps.gamma[0]
    for t in range(epsilon.shape[0]):
        eps = np.float32(epsilon[t])
        for k in range(members):
            s = _joint(copies.cells, k, g)
            row = k * states + s
            # Exploration: N uniforms pick each UAV's random move, one coin the joint choice.
            key, draw = tables.explore_keys[k], tables.explore_draws[k]
            tables.explore_draws[k] += 1
            explore = uniform24(counter_word(key, draw, n)) < eps
            greedy = tables.row_arg[row]
            joint = np.int64(0)
            for i in range(n):
                if explore:
                    u = uniform24(counter_word(key, draw, i))
                    move = _pick_allowed(world.allowed, copies.cells[k, i], a, u)
                else:
                    move = (greedy // a ** (n - 1 - i)) % a
                moves[i] = move
                joint = joint * a + move
            draw_env = copies.draws[k]
            copies.draws[k] += 1
            central, sum_rate, collision = slot(
                world, copies.cells[k], moves, copies.keys[k], draw_env, rate, per_uav, users, assoc
            )
            s2 = _joint(copies.cells, k, g)
            # The update: apply_sequentially of one transition, in float64.
            value[0] = central
            target = value[0] + gamma * tables.row_max[k * states + s2]  # gamma * cont, cont=1
            old = tables.q[row, joint]
            out.td[k, t] = np.float64(abs(target - old))
            step = _step_size(tables, steps, np.int64(row * joint_actions + joint))
            if steps.schedule == 0:
                keep = steps.keep[0]
            else:
                keep = math.exp(math.log1p(-min(step, _CLAMP)))
            tables.q[row, joint] = keep * np.float64(old) + step * np.float64(target)
            tables.updates[k] += 1
            _patch_row(tables, row, s)
            _slot_end(world, copies, out, k, t, central, sum_rate, collision)


@njit(cache=True)
def decentral_loop(
    epsilon: np.ndarray,
    world: World,
    copies: Copies,
    tables: QTables,
    steps: Steps,
    counts: Counts,
    out: Outputs,
) -> None:
    """``len(epsilon)`` slots of ``decentral_q`` or ``independent_q`` for K members.

    Args:
        epsilon: ``[T]`` float64 epsilon of each slot.
        world: The scenario's tables.
        copies: The members' env copies.
        tables: The members' per-UAV tables ``[K * N * G, A]`` (rows: member, UAV, cell).
        steps: The step sizes and discount.
        counts: Eq. (21)'s frequency tables (used with ``counts.scale``).
        out: Filled with each slot's outcome.
    """
    members, n = copies.cells.shape
    g = world.keys.shape[0] // n
    a = world.next_cell.shape[0] // g
    per_member = n * g
    joint_states = g**n
    rate = np.empty(n, dtype=np.float32)
    per_uav = np.empty(n, dtype=np.float32)
    users = np.empty(world.threshold.shape[0], dtype=np.bool_)
    assoc = np.empty(world.threshold.shape[0], dtype=np.int64)
    moves = np.empty(n, dtype=np.int64)
    rows = np.empty(n, dtype=np.int64)
    dtype = tables.q.dtype
    reward = np.empty(n, dtype=dtype)
    target = np.empty(n, dtype=dtype)
    error = np.empty(n, dtype=dtype)
    value = np.empty(2, dtype=dtype)  # scalars in the tables' dtype (casts on store)
    gamma = steps.gamma[0]
    for t in range(epsilon.shape[0]):
        eps = np.float32(epsilon[t])
        for k in range(members):
            key, draw = tables.explore_keys[k], tables.explore_draws[k]
            tables.explore_draws[k] += 1
            for i in range(n):
                rows[i] = k * per_member + i * g + copies.cells[k, i]
                if uniform24(counter_word(key, draw, n + i)) < eps:  # UAV i's own coin
                    u = uniform24(counter_word(key, draw, i))
                    moves[i] = _pick_allowed(world.allowed, copies.cells[k, i], a, u)
                else:
                    moves[i] = tables.row_arg[rows[i]]
            draw_env = copies.draws[k]
            copies.draws[k] += 1
            central, sum_rate, collision = slot(
                world, copies.cells[k], moves, copies.keys[k], draw_env, rate, per_uav, users, assoc
            )
            for i in range(n):
                reward[i] = per_uav[i]
            if counts.scale:  # eq. (21): counts in order, then the reward times F / sum F
                s2 = _joint(copies.cells, k, g)
                counts.joint[k * joint_states + s2] += 1
                count = counts.joint[k * joint_states + s2]
                if count == 1:
                    counts.seen[k] += 1
                for i in range(n):
                    cell = k * per_member + i * g + copies.cells[k, i]
                    counts.marginal[cell] += 1
                    value[0] = count
                    value[1] = counts.marginal[cell]
                    reward[i] = reward[i] * (value[0] / value[1])
            out.scaled[k, t] = np.float64(_torch_mean(reward))
            out.seen[k, t] = np.float64(counts.seen[k]) if counts.scale else 0.0
            for i in range(n):
                best = tables.row_max[k * per_member + i * g + copies.cells[k, i]]
                target[i] = reward[i] + gamma * best  # gamma * cont with cont = 1
            # apply_sequentially of the N entries, in entry (UAV) order: each its own group,
            # its kept fraction from the running sum of the logarithms.
            running = 0.0
            for i in range(n):
                old = tables.q[rows[i], moves[i]]
                error[i] = abs(target[i] - old)
                step = _step_size(tables, steps, np.int64(rows[i] * a + moves[i]))
                if steps.schedule == 0:
                    keep = steps.keep[i]
                else:
                    before = running
                    running = running + math.log1p(-min(step, _CLAMP))
                    keep = math.exp(running - before)
                tables.q[rows[i], moves[i]] = keep * np.float64(old) + step * np.float64(target[i])
            for i in range(n):
                _patch_row(tables, rows[i], rows[i] % g)
            tables.updates[k] += n
            out.td[k, t] = np.float64(_torch_mean(error))
            _slot_end(world, copies, out, k, t, central, sum_rate, collision)
