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

__all__ = ["World", "one_copy_slot", "random_start", "slot", "world_arrays"]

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


@njit(cache=True)
def one_copy_slot(
    world: World,
    cells: np.ndarray,
    moves: np.ndarray,
    counters: tuple[np.ndarray, np.ndarray, np.ndarray],
    strict: bool,
    out: tuple[np.ndarray, ...],
    tables: tuple[np.ndarray, np.ndarray],
) -> tuple[np.float32, bool, int]:
    """``slot`` with what a one-copy face reports, in one call (``deepnoma.envs.one_copy``).

    Args:
        world: The scenario's tables.
        cells: ``[N]`` int64 cells, moved in place (unless strict mode refuses a move).
        moves: ``[N]`` int64 moves.
        counters: ``(key [1], draws [1], slots [1])`` int64: the copy's stream key (its bits
            as uint64), the counter value of this slot's draw and the slots played, the last
            two moved on by one in place when the slot is played.
        strict: Refuse a masked move: nothing moves, and the UAV is returned.
        out: ``(rate [N] f32, per_uav [N] f32, users [C] bool, assoc [C] int64, invalid [N]
            bool, masks [N, A] int8, positions [N, 2] int64)``, filled (the last two for the
            new cells).
        tables: ``(mask_table [G, A] int8, position_table [G, 2] int64)``.

    Returns:
        ``(central, collision, refused)``: eq. (7)'s reward, the collision flag, and the
        first UAV whose masked move strict mode refused (-1: none; then nothing moved).
    """
    rate, per_uav, users, assoc, invalid, masks, positions = out
    mask_table, position_table = tables
    n = cells.shape[0]
    a = mask_table.shape[1]
    for i in range(n):
        invalid[i] = not world.allowed[cells[i] * a + moves[i]]
        if strict and invalid[i]:
            return np.float32(0.0), False, i
    keys, draws, slots = counters
    key = np.uint64(keys[0])
    central, _, collision = slot(world, cells, moves, key, draws[0], rate, per_uav, users, assoc)
    draws[0] += 1
    slots[0] += 1
    for i in range(n):
        for j in range(a):
            masks[i, j] = mask_table[cells[i], j]
        positions[i, 0] = position_table[cells[i], 0]
        positions[i, 1] = position_table[cells[i], 1]
    return central, collision, -1
