"""One env copy at a plain loop's cost: the simulator's step through the compiled slot.

The Gymnasium and PettingZoo faces step one copy of the simulator at a time, for which torch's
per-operation dispatch costs far more than a slot's arithmetic. ``OneCopy`` steps such a
simulator (``batch_size=1``, per-copy streams) with ``deepnoma.compiled.world.slot``, which is
``NomaSimulator.step`` bit for bit (``tests/test_compiled.py``), and fills numpy buffers, the
faces' own currency, with the outcome and the next masks, positions and per-UAV observations.
The simulator stays the state's owner: its cells, slot and stream counts are the ones
``OneCopy`` moves on, in place through ``NomaSimulator.host_state`` (so saving, restoring,
resetting and rendering the simulator see every step), and anything ``OneCopy`` does not cover
(``problems``) keeps the torch step.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np
import torch

if TYPE_CHECKING:
    from deepnoma.envs.simulator import SlotOutcome

__all__ = ["OneCopy", "OneCopyBuffers"]


class OneCopyBuffers(NamedTuple):
    """What ``OneCopy.step`` fills for a slot, as numpy arrays (overwritten by the next slot).

    Attributes:
        rate: ``[N]`` float32 UAV rates.
        per_uav: ``[N]`` float32 eq. (20)'s rewards.
        users: ``[C]`` bool users of the slot.
        assoc: ``[C]`` int64 serving UAV of each user cell, -1 without a user.
        invalid: ``[N]`` bool masked moves (the UAV stayed).
        masks: ``[N, A]`` int8 the moves allowed at the new cells.
        positions: ``[N, 2]`` int64 their 1-based ``(x, y)``.
        observations: ``[N, 2 + 3N]`` float32 per-UAV observations there
            (``NomaSimulator.agent_observations``).
    """

    rate: np.ndarray
    per_uav: np.ndarray
    users: np.ndarray
    assoc: np.ndarray
    invalid: np.ndarray
    masks: np.ndarray
    positions: np.ndarray
    observations: np.ndarray


class OneCopy:
    """Steps a one-copy, per-copy-stream ``NomaSimulator`` through the compiled slot.

    Args:
        sim: The simulator (``batch_size=1``, ``seeding="per_copy"``, covered: ``problems``).
    """

    def __init__(self, sim: Any) -> None:
        from deepnoma.compiled.world import (
            one_copy_reset,
            one_copy_slot,
            one_copy_tables,
            world_arrays,
        )

        self.sim = sim
        self.world = world_arrays(sim)
        n, c = sim.n_uavs, sim.user_cells.shape[0]
        self.allowed = self.world.allowed.reshape(sim.n_cells, sim.n_actions)
        self.mask_table = self.allowed.astype(np.int8)  # [G, A]
        self.position_table = sim.cells.cpu().numpy().astype(np.int64)  # [G, 2] 1-based
        self.normalized_table = sim.observations.normalized_cells.cpu().numpy()  # [G, 2]
        self.buffers = OneCopyBuffers(
            rate=np.empty(n, dtype=np.float32),
            per_uav=np.empty(n, dtype=np.float32),
            users=np.empty(c, dtype=np.bool_),
            assoc=np.empty(c, dtype=np.int64),
            invalid=np.empty(n, dtype=np.bool_),
            masks=np.empty((n, sim.n_actions), dtype=np.int8),
            positions=np.empty((n, 2), dtype=np.int64),
            observations=np.empty((n, sim.observation_dim), dtype=np.float32),
        )
        # The compiled slot's arguments as plain tuples (cheap for numba to dispatch).
        self._out = tuple(self.buffers)
        self._tables = one_copy_tables(
            self.world,
            self.mask_table,
            self.position_table,
            self.normalized_table,
            sim.observations.layout.cpu().numpy(),
        )
        self._slot: Callable[..., tuple[Any, Any, bool, int, bool]] = one_copy_slot
        self._reset: Callable[..., bool] = one_copy_reset
        self._random = np.zeros(0, dtype=np.int64)  # one_copy_reset's "random start"

    @staticmethod
    def problems(sim: Any) -> list[str]:
        """Why ``sim`` cannot be stepped by ``OneCopy`` (empty: it can)."""
        from deepnoma import compiled

        problems = []
        if sim.batch_size != 1:
            problems.append(f"{sim.batch_size} copies (OneCopy steps one)")
        if not compiled.available():
            problems.append("numba is not installed")
        if sim.dtype != torch.float32:
            problems.append(f"the rewards are {sim.dtype} (the compiled slot's are float32)")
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

    def reset(self) -> bool:
        """A new episode from the configured start (``NomaSimulator.reset()``, compiled).

        The start cells, the slot count and (for a random start) the stream's draw count are
        written in the simulator's own tensors, in place, as for a slot, and ``buffers`` are
        filled as a reset reports them (no rewards, no users, the start's masks, positions and
        observations); ``NomaSimulator.restart`` records it.

        Returns:
            Whether two UAVs share a start cell.
        """
        sim = self.sim
        start = self._random if sim.start_index is None else sim.start_index.numpy()
        collision = self._reset(self._tables, sim.host_state(), start, self._out)
        sim.restart()
        return collision

    def step(self, moves: np.ndarray, strict: bool, what: str) -> tuple[float, float, bool, bool]:
        """One slot with ``[N]`` int64 moves (already checked by the action rule).

        The cells, the slot count and the stream's draw count move on in the simulator's own
        tensors, in place (through ``NomaSimulator.host_state``), as the compiled slot plays
        it; ``NomaSimulator.advance`` then records that they did. The slot's arrays are in
        ``buffers``.

        Returns:
            ``(central, sum_rate, collision, truncated)``: eq. (7)'s reward, the summed rates
            (float32 values), whether two UAVs share a cell, and whether the episode reached
            its length.

        Raises:
            ActionError: In strict mode, for a masked move (nothing moves), naming the UAV.
        """
        sim = self.sim
        central, sum_rate, collision, refused, truncated = self._slot(
            self._tables, sim.host_state(), moves, strict, self._out
        )
        if refused >= 0:
            raise sim.masked_move_error(0, int(refused), int(moves[refused]), what)
        sim.advance()
        return float(central), float(sum_rate), collision, truncated

    def slot_outcome(
        self, central: float, sum_rate: float, collision: bool, truncated: bool
    ) -> SlotOutcome:
        """The slot ``step`` just played as the simulator's ``SlotOutcome`` (new tensors).

        For a face that speaks torch (the TorchRL env at ``batch_size=1``): ``step``'s
        results and ``buffers`` as ``[1, ...]`` tensors of ``NomaSimulator.step``'s dtypes,
        and the shared cells by ``physics.shared_cells``, the rule ``step`` applies.

        Args:
            central: ``step``'s eq. (7) reward.
            sum_rate: Its summed rates.
            collision: Its collision flag.
            truncated: Whether it ended the episode.
        """
        from deepnoma import physics
        from deepnoma.envs.simulator import SlotOutcome

        out = self.buffers

        def row(values: np.ndarray) -> torch.Tensor:
            return torch.from_numpy(values.copy()).unsqueeze(0)

        def one(value: float | bool, dtype: type) -> torch.Tensor:
            return torch.from_numpy(np.array([value], dtype=dtype))  # cheaper than torch.tensor

        rewards = physics.RewardBreakdown(
            central=one(central, np.float32),
            per_uav=row(out.per_uav),
            rate=row(out.rate),
            assoc=row(out.assoc.astype(np.int8)),
            shared=physics.shared_cells(self.sim.index),
            sum_rate=one(sum_rate, np.float32),
            collision=one(collision, np.bool_),
        )
        return SlotOutcome(rewards, row(out.users), row(out.invalid), one(truncated, np.bool_))
