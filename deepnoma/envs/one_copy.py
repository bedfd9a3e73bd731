"""One env copy at a plain loop's cost: the simulator's step through the compiled slot.

The Gymnasium and PettingZoo faces step one copy of the simulator at a time, for which torch's
per-operation dispatch costs far more than a slot's arithmetic. ``OneCopy`` steps such a
simulator (``batch_size=1``, per-copy streams) with ``deepnoma.compiled.world.slot``, which is
``NomaSimulator.step`` bit for bit (``tests/test_compiled.py``), and gives the outcome and the
next masks as numpy arrays, the faces' own currency. The simulator stays the state's owner:
its cells, slot and stream counts are the ones ``OneCopy`` moves on (so saving, restoring,
resetting and rendering the simulator see every step), and anything ``OneCopy`` does not cover
(``problems``) keeps the torch step.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
import torch

__all__ = ["OneCopy", "OneCopyOutcome"]


class OneCopyOutcome(NamedTuple):
    """One slot of one copy, as numpy arrays (views of ``OneCopy``'s buffers: copy to keep).

    Attributes:
        central: Eq. (7)'s reward.
        per_uav: ``[N]`` float32 eq. (20)'s rewards.
        rate: ``[N]`` float32 UAV rates.
        users: ``[C]`` bool users of the slot.
        assoc: ``[C]`` int64 serving UAV of each user cell, -1 without a user.
        collision: Whether two UAVs share a cell.
        invalid: ``[N]`` bool masked moves (the UAV stayed).
        truncated: Whether the episode reached its length.
        cells: ``[N]`` int64 the UAVs' cells after the slot.
        masks: ``[N, A]`` int8 the moves allowed at those cells.
        positions: ``[N, 2]`` int64 their 1-based ``(x, y)``.
    """

    central: float
    per_uav: np.ndarray
    rate: np.ndarray
    users: np.ndarray
    assoc: np.ndarray
    collision: bool
    invalid: np.ndarray
    truncated: bool
    cells: np.ndarray
    masks: np.ndarray
    positions: np.ndarray


class OneCopy:
    """Steps a one-copy, per-copy-stream ``NomaSimulator`` through the compiled slot.

    Args:
        sim: The simulator (``batch_size=1``, ``seeding="per_copy"``, covered: ``problems``).
    """

    def __init__(self, sim: Any) -> None:
        from deepnoma.compiled.world import world_arrays

        self.sim = sim
        self.world = world_arrays(sim)
        n, c = sim.n_uavs, sim.user_cells.shape[0]
        self.allowed = self.world.allowed.reshape(sim.n_cells, sim.n_actions)
        self.mask_table = self.allowed.astype(np.int8)  # [G, A]
        self.position_table = sim.cells.cpu().numpy().astype(np.int64)  # [G, 2] 1-based
        self.normalized_table = sim.observations.normalized_cells.cpu().numpy()  # [G, 2]
        self._ids = np.eye(n, dtype=np.float32)
        self._rate = np.empty(n, dtype=np.float32)
        self._per_uav = np.empty(n, dtype=np.float32)
        self._users = np.empty(c, dtype=np.bool_)
        self._assoc = np.empty(c, dtype=np.int64)
        self._invalid = np.empty(n, dtype=np.bool_)
        self._masks = np.empty((n, sim.n_actions), dtype=np.int8)
        self._positions = np.empty((n, 2), dtype=np.int64)
        self._out = (
            self._rate,
            self._per_uav,
            self._users,
            self._assoc,
            self._invalid,
            self._masks,
            self._positions,
        )
        self._tables = (self.mask_table, self.position_table)

    @staticmethod
    def problems(sim: Any) -> list[str]:
        """Why ``sim`` cannot be stepped by ``OneCopy`` (empty: it can)."""
        from deepnoma import compiled

        problems = []
        if not compiled.available():
            problems.append("numba is not installed")
        if sim.batch_size != 1:
            problems.append(f"{sim.batch_size} copies (OneCopy steps one)")
        if sim.device.type != "cpu":
            problems.append(f"the simulator is on {sim.device}")
        if sim.seeding != "per_copy":
            problems.append("shared seeding (OneCopy draws the copy's per-copy stream)")
        if not sim.users_part.static or sim.extra_words:
            problems.append("the user model is dynamic or the channel fades")
        if sim.general_gains:
            problems.append("the gains are not a falling function of distance alone")
        if sim.scenario.observation.demand != "none":
            problems.append("the faces' info carries a demand map (scenario.observation.demand)")
        return problems

    def reset(self) -> np.ndarray:
        """A new episode from the configured start (``NomaSimulator.reset()``, compiled).

        Returns:
            ``[N]`` int64 the start cells.
        """
        from deepnoma.compiled.world import random_start

        sim = self.sim
        if sim.start_index is not None:
            cells = sim.start_index.cpu().numpy().astype(np.int64)
        else:
            cells = np.empty(sim.n_uavs, dtype=np.int64)
            key = np.uint64(int(sim.streams.stream_keys) % 2**64)
            random_start(key, np.int64(int(sim.streams.draws)), sim.n_uavs, sim.n_cells, cells)
        sim.restart(torch.from_numpy(cells.copy()).unsqueeze(0), sim.start_index is None)
        return cells

    def collision(self, cells: np.ndarray) -> bool:
        """Whether two UAVs at ``cells`` share a cell."""
        return len(set(cells.tolist())) < cells.shape[0]

    def covers(self) -> bool:
        """Whether the simulator's current state is one ``OneCopy`` steps (no replay)."""
        return self.sim.replay is None

    def cells(self) -> np.ndarray:
        """``[N]`` int64 the UAVs' 0-based flat cells (a copy)."""
        return self.sim.index[0].numpy().astype(np.int64)

    def masks(self, cells: np.ndarray) -> np.ndarray:
        """``[N, A]`` int8 the moves allowed at ``cells`` (a new array)."""
        return self.mask_table[cells]

    def positions(self, cells: np.ndarray) -> np.ndarray:
        """``[N, 2]`` int64 1-based ``(x, y)`` of ``cells`` (a new array)."""
        return self.position_table[cells]

    def agent_observations(self, cells: np.ndarray) -> np.ndarray:
        """``[N, 2 + 3N]`` float32 per-UAV observations (``NomaSimulator.agent_observations``), new.

        Own normalized position, every UAV's in index order and a one-hot id: the same
        values, copied from the same table.
        """
        own = self.normalized_table[cells]  # [N, 2]
        n = own.shape[0]
        out = np.empty((n, 2 + 3 * n), dtype=own.dtype)
        out[:, :2] = own
        out[:, 2 : 2 + 2 * n] = own.reshape(1, -1)
        out[:, 2 + 2 * n :] = self._ids
        return out

    def step(self, moves: np.ndarray, strict: bool, what: str) -> OneCopyOutcome:
        """One slot with ``[N]`` int64 moves (already checked by the action rule).

        The cells move in the simulator's own cell tensor, and the slot count and the stream's
        draw count in its own counters, all in place as the compiled slot plays it;
        ``NomaSimulator.advance`` then records the new cells as the slot's (dropping what it
        derived from the old ones).

        Raises:
            ActionError: In strict mode, for a masked move (nothing moves), naming the UAV.
        """
        from deepnoma.compiled.world import one_copy_slot

        sim = self.sim
        index = sim.index
        cells = index.numpy()[0]
        streams = sim.streams
        slots = sim.slot.numpy()
        counters = (streams.stream_keys.numpy(), streams.draws.numpy(), slots)
        central, collision, refused = one_copy_slot(
            self.world, cells, moves, counters, strict, self._out, self._tables
        )
        if refused >= 0:
            raise sim.masked_move_error(0, int(refused), int(moves[refused]), what)
        sim.advance(index)
        return OneCopyOutcome(
            float(central),
            self._per_uav,
            self._rate,
            self._users,
            self._assoc,
            bool(collision),
            self._invalid,
            int(slots[0]) >= sim.episode_length,
            cells.copy(),
            self._masks,
            self._positions,
        )
