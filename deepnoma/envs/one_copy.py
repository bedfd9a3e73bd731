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

from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["OneCopy", "OneCopyOutcome"]


@dataclass(frozen=True)
class OneCopyOutcome:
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
    """

    central: float
    per_uav: np.ndarray
    rate: np.ndarray
    users: np.ndarray
    assoc: np.ndarray
    collision: bool
    invalid: np.ndarray
    truncated: bool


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
        self._key = np.uint64(int(sim.streams.stream_keys[0]) % 2**64)
        self._rate = np.empty(n, dtype=np.float32)
        self._per_uav = np.empty(n, dtype=np.float32)
        self._users = np.empty(c, dtype=np.bool_)
        self._assoc = np.empty(c, dtype=np.int64)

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
        return problems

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

    def step(self, moves: np.ndarray, strict: bool, what: str) -> OneCopyOutcome:
        """One slot with ``[N]`` int64 moves (already checked by the action rule).

        Raises:
            ActionError: In strict mode, for a masked move (nothing moves), naming the UAV.
        """
        from deepnoma.compiled.world import slot

        sim = self.sim
        cells = self.cells()
        invalid = ~self.allowed[cells, moves]
        if strict and invalid.any():
            uav = int(np.flatnonzero(invalid)[0])
            raise sim.masked_move_error(0, uav, int(moves[uav]), what)
        draw = int(sim.streams.draws[0])
        central, _, collision = slot(
            self.world,
            cells,
            moves,
            self._key,
            np.int64(draw),
            self._rate,
            self._per_uav,
            self._users,
            self._assoc,
        )
        sim.streams.set_draws(sim.streams.draws + 1)
        sim.index = sim.index.new_tensor(cells).unsqueeze(0)
        sim.slot = sim.slot + 1
        truncated = int(sim.slot[0]) >= sim.episode_length
        return OneCopyOutcome(
            float(central),
            self._per_uav,
            self._rate,
            self._users,
            self._assoc,
            bool(collision),
            invalid,
            truncated,
        )
