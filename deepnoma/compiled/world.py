"""One env copy's slot and random start, compiled: ``NomaSimulator`` at ``B = 1``, per copy.

The arrays a ``World`` holds are the simulator's own tables (``world_arrays``); the functions
follow ``NomaSimulator.step`` and ``reset`` under ``seeding="per_copy"`` operation for
operation, and ``deepnoma.physics.evaluate`` for the rewards: the association by the smallest
key (eq. 9), each UAV's served gain summed over the users in index order (what
``scatter_add_`` does), ``log2(1 + P/sigma^2 * g)`` in float32, the collision rules of eqs. (7)
and (20).
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np
import torch
from numba import njit

from deepnoma import grid as G
from deepnoma.compiled.streams import counter_word, user_word
from deepnoma.scenario.base import presence_thresholds

__all__ = [
    "World",
    "new_episode",
    "one_copy_reset",
    "one_copy_slot",
    "one_copy_tables",
    "random_start",
    "slot",
    "world_arrays",
]

_LOW63 = np.uint64(2**63 - 1)


class World(NamedTuple):
    """The tables of one scenario a compiled slot reads (numpy views of the simulator's).

    Attributes:
        next_cell: ``[G * A]`` int64 cell reached from cell g by move a (``g * A + a``).
        allowed: ``[G * A]`` bool whether move a stays on the grid at cell g.
        keys: ``[N * G, C]`` int64 association keys of UAV n at cell g (row ``n * G + g``).
        lut: ``[max_d2 + 2]`` float32 gain of a key's distance index.
        threshold: ``[C]`` int64 presence thresholds of the candidate user cells.
        bits: The UAV bits of a key (``physics._radix_bits``).
        snr: ``P / sigma^2`` as float32 (what torch multiplies float32 gains by).
        penalty: Eq. (7)'s collision reward (float32).
        local_penalty: Eq. (20)'s (float32).
        episode_length: Slots of an episode.
        fixed_start: ``[N]`` int64 start cells, or ``[0]`` for random distinct starts.
    """

    next_cell: np.ndarray
    allowed: np.ndarray
    keys: np.ndarray
    lut: np.ndarray
    threshold: np.ndarray
    bits: int
    snr: np.float32
    penalty: np.float32
    local_penalty: np.float32
    episode_length: int
    fixed_start: np.ndarray


def world_arrays(sim: object) -> World:
    """The ``World`` of a ``NomaSimulator`` (its tables, as numpy arrays)."""
    from deepnoma import physics

    s: Any = sim  # a NomaSimulator: its tables are what its own step gathers from
    start = s.start_index
    fixed = np.zeros(0, dtype=np.int64) if start is None else start.cpu().numpy().astype(np.int64)
    params = s.params
    moves, allowed = G.move_tables(s.nx, s.ny, s.n_actions, "cpu")
    pmap = s.scenario.probability_map(torch.float64).reshape(-1)
    threshold = presence_thresholds(pmap[s.user_index.cpu()])
    return World(
        next_cell=moves.reshape(-1).numpy().astype(np.int64),
        allowed=allowed.reshape(-1).numpy().astype(np.bool_),
        keys=s.path.key_table.cpu().numpy().astype(np.int64),
        lut=s.path.lut.cpu().numpy().astype(np.float32),
        threshold=threshold.numpy().astype(np.int64),
        bits=physics._radix_bits(s.n_uavs),
        snr=np.float32(params.snr_scale),
        penalty=np.float32(params.collision_penalty),
        local_penalty=np.float32(params.local_collision_penalty),
        episode_length=int(s.episode_length),
        fixed_start=fixed,
    )


@njit(cache=True)
def _any_shared(cells: np.ndarray) -> bool:
    n = cells.shape[0]
    for i in range(n):
        for j in range(i + 1, n):
            if cells[i] == cells[j]:
                return True
    return False


@njit(cache=True)
def random_start(key: np.uint64, draw: np.int64, n: int, g: int, out: np.ndarray) -> None:
    """Random distinct start cells of one copy's draw ``draw`` (``_random_distinct_per_copy``).

    Args:
        key: The copy's stream key (``mix64`` of its seed).
        draw: The draw's counter value (the copy's draws made so far).
        n: N.
        g: G, the grid's cells.
        out: ``[N]`` int64, filled with the cells.
    """
    if 4 * n * n > g:
        # The first N cells of a random permutation: the stable order of g random 64-bit keys.
        words = np.empty(g, dtype=np.int64)
        for lane in range(g):
            words[lane] = np.int64(counter_word(key, draw, lane))
        order = np.argsort(words, kind="mergesort")
        for i in range(n):
            out[i] = order[i]
        return
    attempt = 0
    while True:
        for i in range(n):
            word = counter_word(key, draw, attempt * n + i)
            out[i] = np.int64((word & _LOW63) % np.uint64(g))
        if not _any_shared(out):
            return
        attempt += 1


@njit(cache=True)
def new_episode(
    start: np.ndarray,
    g: int,
    keys: np.ndarray,
    draws: np.ndarray,
    slots: np.ndarray,
    cells: np.ndarray,
    k: int,
) -> None:
    """Copy ``k`` starts an episode, in place: ``NomaSimulator.reset`` of that row, per copy.

    Args:
        start: ``[N]`` int64 the fixed start cells, or ``[0]`` for random distinct cells from
            the copy's next draw (``random_start``, which counts the draw).
        g: G, the grid's cells.
        keys: ``[K]`` the copies' stream keys (their bits, int64 or uint64).
        draws: ``[K]`` int64 their draws made.
        slots: ``[K]`` int64 their slots played, set to 0 for copy ``k``.
        cells: ``[K, N]`` int64 their cells, set for copy ``k``.
        k: The copy.
    """
    n = cells.shape[1]
    if start.shape[0] > 0:
        for i in range(n):
            cells[k, i] = start[i]
    else:
        random_start(np.uint64(keys[k]), draws[k], n, g, cells[k])
        draws[k] += 1
    slots[k] = 0


@njit(cache=True)
def slot(
    world: World,
    cells: np.ndarray,
    moves: np.ndarray,
    key: np.uint64,
    draw: np.int64,
    rate: np.ndarray,
    per_uav: np.ndarray,
    users: np.ndarray,
    assoc: np.ndarray,
) -> tuple[np.float32, np.float32, bool]:
    """One slot of one copy: move, draw the users, reward the new cells (``NomaSimulator.step``).

    Args:
        world: The scenario's tables.
        cells: ``[N]`` int64 cells, moved in place.
        moves: ``[N]`` int64 moves (a masked move leaves the UAV in place).
        key: The copy's stream key.
        draw: The counter value of this slot's draw.
        rate: ``[N]`` float32, filled with each UAV's rate.
        per_uav: ``[N]`` float32, filled with eq. (20)'s rewards.
        users: ``[C]`` bool, filled with the slot's users.
        assoc: ``[C]`` int64, filled with each user cell's serving UAV (-1 without a user).

    Returns:
        ``(central, sum_rate, collision)``: eq. (7)'s reward, the summed rates (float32) and
        whether two UAVs share a cell.
    """
    n = cells.shape[0]
    g = world.keys.shape[0] // n
    a = world.next_cell.shape[0] // g
    threshold, keys, lut, bits = world.threshold, world.keys, world.lut, world.bits
    for i in range(n):
        cells[i] = world.next_cell[cells[i] * a + moves[i]]
    total = np.zeros(n, dtype=np.float32)
    mask = (1 << bits) - 1
    for user in range(threshold.shape[0]):
        present = user_word(counter_word(key, draw, user)) <= threshold[user]
        best = keys[cells[0], user]
        for i in range(1, n):
            k = keys[i * g + cells[i], user]
            if k < best:
                best = k
        users[user] = present
        assoc[user] = (best & mask) if present else -1
        if present:  # an absent user adds +0.0: nothing
            total[best & mask] += lut[best >> bits]
    for i in range(n):
        # torch's float32 log2 is the double-precision log2, rounded (tests/test_compiled.py)
        x = np.float32(np.float32(1.0) + world.snr * total[i])
        rate[i] = np.float32(math.log2(np.float64(x)))
    sum_rate = rate[0]  # the UAVs' rates added left to right, as physics adds them
    for i in range(1, n):
        sum_rate += rate[i]
    collision = False
    for i in range(n):
        shared = False
        for j in range(n):
            if j != i and cells[j] == cells[i]:
                shared = True
        per_uav[i] = world.local_penalty if shared else rate[i]
        collision = collision or shared
    central = world.penalty if collision else sum_rate
    return central, sum_rate, collision


def one_copy_tables(
    world: World,
    mask_table: np.ndarray,
    position_table: np.ndarray,
    normalized: np.ndarray,
    layout: np.ndarray,
) -> tuple:
    """``one_copy_slot``'s ``tables``: the ``World``'s fields and the faces' tables, flat.

    A plain tuple of arrays and Python numbers, for a call cheap to dispatch (numba types a
    plain tuple's arrays in C, a named tuple's fields and numpy scalars in Python); the
    float32 constants travel as the Python floats they equal exactly.

    Args:
        world: The scenario's tables.
        mask_table: ``[G, A]`` int8 the moves allowed at each cell.
        position_table: ``[G, 2]`` int64 each cell's 1-based ``(x, y)``.
        normalized: ``[G, 2]`` float32 each cell mapped to [0, 1]
            (``Observations.normalized_cells``).
        layout: ``[N, 2 + 3N]`` int64 the observation's sources
            (``deepnoma.envs.observations.observation_layout``).
    """
    return (
        world.next_cell,
        world.allowed,
        world.keys,
        world.lut,
        world.threshold,
        int(world.bits),
        float(world.snr),
        float(world.penalty),
        float(world.local_penalty),
        int(world.episode_length),
        world.fixed_start,
        mask_table,
        position_table,
        normalized,
        layout,
    )


@njit(cache=True)
def _observe(tables: tuple, cells: np.ndarray, out: tuple[np.ndarray, ...]) -> None:
    """Fill ``out``'s masks, positions and per-UAV observations for UAVs at ``cells``.

    The rows of the faces' per-cell tables, and ``NomaSimulator.agent_observations`` gathered
    by its layout (``observation_layout``: a source below 2N is a coordinate of a UAV's
    normalized cell, 2N and 2N + 1 are the values 0 and 1).
    """
    mask_table, position_table, normalized, layout = tables[11], tables[12], tables[13], tables[14]
    masks, positions, observations = out[5], out[6], out[7]
    n = cells.shape[0]
    for i in range(n):  # element by element: cheaper than numba's slices of a few entries
        for j in range(mask_table.shape[1]):
            masks[i, j] = mask_table[cells[i], j]
        for k in range(2):
            positions[i, k] = position_table[cells[i], k]
        for k in range(layout.shape[1]):
            s = layout[i, k]
            if s < 2 * n:
                observations[i, k] = normalized[cells[s // 2], s % 2]
            else:
                observations[i, k] = np.float32(s - 2 * n)


@njit(cache=True)
def one_copy_reset(
    tables: tuple,
    state: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    start: np.ndarray,
    out: tuple[np.ndarray, ...],
) -> bool:
    """``NomaSimulator.reset()`` of a one-copy simulator, in place (``deepnoma.envs.one_copy``).

    Args:
        tables: ``one_copy_tables``.
        state: ``NomaSimulator.host_state()``: ``cells [1, N]``, ``keys [1]``, ``draws [1]``
            and ``slots [1]``, int64; the cells are set to the start, the slot count to 0 and,
            for a random start, the draw count one on.
        start: ``[N]`` int64 the configured fixed start cells, or ``[0]`` for random distinct
            cells from the copy's next draw (``random_start``).
        out: As for ``one_copy_slot``, filled as a reset reports it: no rewards, no users, no
            masked move, and the start's masks, positions and observations.

    Returns:
        Whether two UAVs share a start cell.
    """
    index, keys, draws, slots = state
    g = tables[11].shape[0]  # the mask table's rows: one a cell
    new_episode(start, g, keys, draws, slots, index, 0)
    cells = index[0]
    rate, per_uav, users, assoc, invalid = out[0], out[1], out[2], out[3], out[4]
    rate[:] = 0.0
    per_uav[:] = 0.0
    users[:] = False
    assoc[:] = -1
    invalid[:] = False
    _observe(tables, cells, out)
    return _any_shared(cells)


@njit(cache=True)
def one_copy_slot(
    tables: tuple,
    state: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    moves: np.ndarray,
    strict: bool,
    out: tuple[np.ndarray, ...],
) -> tuple[np.float32, np.float32, bool, int, bool]:
    """``slot`` with what a one-copy face reports, in one call (``deepnoma.envs.one_copy``).

    Args:
        tables: ``one_copy_tables``: the ``World``'s fields, then ``mask_table [G, A]`` int8,
            ``position_table [G, 2]`` int64, ``normalized [G, 2]`` float32 and the
            observation's ``layout [N, 2 + 3N]`` int64.
        state: ``NomaSimulator.host_state()`` of a one-copy simulator: ``cells [1, N]``,
            ``keys [1]`` (the stream key's bits), ``draws [1]`` and ``slots [1]``, int64; the
            cells move in place (unless strict mode refuses a move), the draw and slot counts
            one on, when the slot is played.
        moves: ``[N]`` int64 moves.
        strict: Refuse a masked move: nothing moves, and the UAV is returned.
        out: ``(rate [N] f32, per_uav [N] f32, users [C] bool, assoc [C] int64, invalid [N]
            bool, masks [N, A] int8, positions [N, 2] int64, observations [N, 2 + 3N] f32)``,
            filled (the last three for the new cells).

    Returns:
        ``(central, sum_rate, collision, refused, truncated)``: eq. (7)'s reward, the summed
        rates (float32), the collision flag, the first UAV whose masked move strict mode
        refused (-1: none; then nothing moved), and whether the slot ended the episode.
    """
    (next_cell, allowed, keys, lut, threshold, bits, snr, penalty, local_penalty, length,
     fixed_start) = tables[:11]  # fmt: skip
    world = World(
        next_cell,
        allowed,
        keys,
        lut,
        threshold,
        bits,
        np.float32(snr),
        np.float32(penalty),
        np.float32(local_penalty),
        length,
        fixed_start,
    )
    rate, per_uav, users, assoc, invalid = out[0], out[1], out[2], out[3], out[4]
    index, stream_keys, draws, slots = state
    cells = index[0]
    n = cells.shape[0]
    a = next_cell.shape[0] // (keys.shape[0] // n)
    for i in range(n):
        invalid[i] = not allowed[cells[i] * a + moves[i]]
        if strict and invalid[i]:
            return np.float32(0.0), np.float32(0.0), False, i, False
    key = np.uint64(stream_keys[0])
    central, sum_rate, collision = slot(
        world, cells, moves, key, draws[0], rate, per_uav, users, assoc
    )
    draws[0] += 1
    slots[0] += 1
    _observe(tables, cells, out)
    return central, sum_rate, collision, -1, slots[0] >= length
