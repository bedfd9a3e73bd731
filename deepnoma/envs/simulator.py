"""The batched multi-UAV NOMA simulator that every env face (TorchRL, Gymnasium, PettingZoo) wraps.

Pure torch, ``B`` independent copies stepped together on CPU or CUDA. The simulator owns its
random generator and never touches the global ones; all rewards come from ``deepnoma.physics``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch

from deepnoma import grid as G
from deepnoma import physics
from deepnoma.config.loader import load_config
from deepnoma.config.schema import ScenarioConfig

__all__ = ["NomaSimulator", "SlotOutcome", "draw_user_sequence", "resolve_scenario"]

# A joint index over G^N cells must fit int64 with room for the action digits.
_MAX_JOINT = 2**62


def presence_thresholds(prob: torch.Tensor) -> torch.Tensor:
    """int32 thresholds ``t`` with ``P(w <= t) = ceil(p * 2^32) / 2^32`` for uniform int32 words.

    That is ``p`` to within 2^-32 (``torch.rand`` in float32 resolves only 2^-24), for ``p`` in
    (0, 1]; ``p = 1`` gives a user every slot.
    """
    t = torch.ceil(prob.to(torch.float64) * 2.0**32) - 2.0**31 - 1
    return t.clamp(-(2.0**31), 2.0**31 - 1).to(torch.int32)


def bernoulli_words(
    thresholds: torch.Tensor, rows: int, generator: torch.Generator
) -> torch.Tensor:
    """``[rows, C]`` bool draws, True with the probabilities encoded by ``presence_thresholds``.

    One 64-bit random word gives two 32-bit uniforms: half the generator calls of ``rand``.
    """
    c = thresholds.shape[0]
    n = rows * c
    words = torch.randint(
        -(2**63), 2**63 - 1, ((n + 1) // 2,), generator=generator, device=thresholds.device
    )
    return words.view(torch.int32)[:n].view(rows, c) <= thresholds


def resolve_scenario(scenario: ScenarioConfig | str) -> ScenarioConfig:
    """A scenario given as a config or as a preset name (``configs/<name>.yaml``)."""
    if isinstance(scenario, str):
        return load_config(scenario).scenario
    return scenario


@dataclass(frozen=True)
class SlotOutcome:
    """What happened in one slot of every copy.

    Attributes:
        rewards: The physics breakdown (``central [B]``, ``per_uav [B, N]``, ``rate [B, N]``,
            ``assoc [B, C]`` int8, ``shared [B, N]``).
        users: ``[B, C]`` bool users present in the candidate cells.
        invalid: ``[B, N]`` bool, True where a masked (off-grid) move was chosen; the UAV stayed.
        truncated: ``[B]`` bool, True where the episode reached its length.
    """

    rewards: physics.RewardBreakdown
    users: torch.Tensor
    invalid: torch.Tensor
    truncated: torch.Tensor


class NomaSimulator:
    """``B`` copies of one scenario: UAV cells, the slot counter and the user draws.

    State is the 0-based flat cell index of every UAV (``index [B, N]``) and the slot within the
    episode (``slot [B]``). Users may appear only in the candidate cells (probability > 0), of
    which there are ``C``; ``user_cells [C, 2]`` lists them in flat-index order.

    Args:
        scenario: The scenario config.
        batch_size: Number of copies B.
        device: torch device.
        dtype: Floating dtype of gains and rewards.
        seed: Seed of the simulator's own generator (None: a fixed default, 0).
        strict: Raise on a masked move instead of leaving the UAV in place.
        start_cells: ``[N, 2]`` fixed 1-based start cells overriding ``scenario.start``.
    """

    def __init__(
        self,
        scenario: ScenarioConfig,
        batch_size: int,
        device: torch.device | str = "cpu",
        dtype: torch.dtype = torch.float32,
        seed: int | None = None,
        strict: bool = False,
        start_cells: Any = None,
    ) -> None:
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        self.scenario = scenario
        self.params = scenario.channel
        self.batch_size = batch_size
        self.device = torch.device(device)
        self.dtype = dtype
        self.strict = strict
        self.nx, self.ny = scenario.grid.nx, scenario.grid.ny
        self.n_uavs = scenario.n_uavs
        self.n_actions = scenario.n_actions
        self.n_cells = self.nx * self.ny
        self.episode_length = scenario.episode_length

        dev = self.device
        next_index, allowed = G.move_tables(self.nx, self.ny, self.n_actions, dev)
        self._next_flat = next_index.reshape(-1)
        self._allowed_flat = allowed.reshape(-1)
        self.allowed = allowed
        self.cells = G.grid_cells(self.nx, self.ny, dev)
        scale = torch.tensor([self.nx, self.ny], device=dev, dtype=torch.float32)
        # Cell (1, 1) maps to 0 and (Nx, Ny) to 1 (a 1-wide axis maps to 0).
        self.normalized_cells = (self.cells - 1).float() / (scale - 1).clamp(min=1)

        pmap = scenario.probability_map(torch.float64).reshape(-1).to(dev)
        candidate = torch.nonzero(pmap > 0).squeeze(-1)
        self.user_index = candidate
        self.user_cells = self.cells[candidate]
        self.user_prob = pmap[candidate].to(dtype)
        self._user_threshold = presence_thresholds(pmap[candidate])
        # The agent-id part of every observation, filled in once.
        self._obs_template = torch.zeros(self.n_uavs, 2 + 3 * self.n_uavs, device=dev)
        self._obs_template[:, 2 + 2 * self.n_uavs :] = torch.eye(self.n_uavs, device=dev)
        # Association keys of every (UAV slot n, cell g) against every candidate user cell, laid
        # out [N * G, C] so one index_select per step gathers all UAVs' keys ([N, B, C]).
        d2 = physics.squared_cell_distance(self.cells, self.user_cells)  # [G, C]
        keys = physics.association_keys(d2.unsqueeze(-2).expand(-1, self.n_uavs, -1))
        self._key_table = keys.transpose(0, 1).reshape(self.n_uavs * self.n_cells, -1).contiguous()
        self._key_offset = torch.arange(self.n_uavs, device=dev) * self.n_cells
        max_d2 = (self.nx - 1) ** 2 + (self.ny - 1) ** 2
        self.gain_lut = physics.gain_lut(max_d2, self.params, dtype).to(dev)

        self.joint_fits = self.n_cells**self.n_uavs <= _MAX_JOINT
        self._joint_radix = (
            torch.tensor(
                [self.n_cells ** (self.n_uavs - 1 - i) for i in range(self.n_uavs)], device=dev
            )
            if self.joint_fits
            else None
        )
        self.start_index: torch.Tensor | None = None
        self.set_start_cells(start_cells if start_cells is not None else scenario.start)

        self.generator = torch.Generator(device=dev)
        self.generator.manual_seed(0 if seed is None else seed)
        self.index = torch.zeros(batch_size, self.n_uavs, dtype=torch.long, device=dev)
        self.slot = torch.zeros(batch_size, dtype=torch.long, device=dev)
        self.replay: torch.Tensor | None = None
        self.reset()

    # ------------------------------------------------------------------ seeding and state
    def seed(self, seed: int) -> None:
        """Reseed the simulator's own generator."""
        self.generator.manual_seed(int(seed))

    def get_state(self) -> dict[str, Any]:
        """Everything needed to continue bit-identically: cells, slots, generator, replay."""
        return {
            "index": self.index.clone(),
            "slot": self.slot.clone(),
            "generator": self.generator.get_state(),
            "replay": None if self.replay is None else self.replay.clone(),
        }

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore a state returned by ``get_state``."""
        index = state["index"].to(self.device)
        if index.shape != self.index.shape:
            raise ValueError(
                f"state holds cells of shape {list(index.shape)}, expected {list(self.index.shape)}"
            )
        self.index = index.clone()
        self.slot = state["slot"].to(self.device).clone()
        self.generator.set_state(state["generator"])
        replay = state.get("replay")
        self.replay = None if replay is None else replay.to(self.device).clone()

    def replay_users(self, draws: torch.Tensor | None) -> None:
        """Evaluation mode: replay given user draws instead of sampling them.

        Slot ``t`` of every episode (``t = 0`` being the first step after a reset) uses
        ``draws[t]``, so methods evaluated from the same start see identical users (common
        random numbers). ``None`` returns to sampling.

        Args:
            draws: ``[T, C]`` or ``[T, B, C]`` bool, ``T >= episode_length``; see
                ``draw_user_sequence``.
        """
        if draws is None:
            self.replay = None
            return
        draws = draws.to(device=self.device, dtype=torch.bool)
        if draws.dim() == 2:
            draws = draws.unsqueeze(1).expand(-1, self.batch_size, -1)
        c = self.user_cells.shape[0]
        if draws.dim() != 3 or draws.shape[1:] != (self.batch_size, c):
            raise ValueError(
                f"user draws must be [T, {c}] or [T, {self.batch_size}, {c}], "
                f"got {list(draws.shape)}"
            )
        if draws.shape[0] < self.episode_length:
            raise ValueError(
                f"user draws cover {draws.shape[0]} slots, fewer than episode_length="
                f"{self.episode_length}"
            )
        self.replay = draws.contiguous()

    # ------------------------------------------------------------------ dynamics
    def start_cells_index(self, cells: Any) -> torch.Tensor:
        """Validate 1-based start cells and turn them into 0-based flat indices.

        Args:
            cells: ``[N, 2]`` 1-based ``(x, y)`` cells (list, array or tensor), one per UAV.

        Returns:
            ``[N]`` int64 flat indices on the simulator's device.

        Raises:
            ValueError: If the shape is not ``[N, 2]``, a cell is off the grid or two coincide.
        """
        t = torch.as_tensor(cells, dtype=torch.long).cpu()
        if t.shape != (self.n_uavs, 2):
            raise ValueError(f"start_cells must be [{self.n_uavs}, 2], got shape {list(t.shape)}")
        off = (t < 1).any(-1) | (t[:, 0] > self.nx) | (t[:, 1] > self.ny)
        if off.any():
            j = int(torch.nonzero(off)[0])
            raise ValueError(
                f"start_cells[{j}]={t[j].tolist()} is off the 1-based {self.nx}x{self.ny} grid"
            )
        index = G.index_of_cell(t, self.ny)
        if physics.shared_cells(index).any():
            raise ValueError(f"start_cells={t.tolist()} puts two UAVs in one cell")
        return index.to(self.device)

    def set_start_cells(self, cells: Any) -> None:
        """Start every later episode from ``cells`` (``[N, 2]``, 1-based), or at random if None."""
        self.start_index = None if cells is None else self.start_cells_index(cells)

    def reset(self, rows: torch.Tensor | None = None, start_cells: Any = None) -> None:
        """Start new episodes in ``rows`` (``[B]`` bool; all rows when None).

        Args:
            rows: Rows to reset.
            start_cells: ``[N, 2]`` 1-based cells for these episodes only; the configured
                start (fixed or random) when None.
        """
        if rows is None:
            rows = torch.ones(self.batch_size, dtype=torch.bool, device=self.device)
        n_rows = int(rows.sum())
        if n_rows == 0:
            return
        fixed = self.start_index if start_cells is None else self.start_cells_index(start_cells)
        if fixed is not None:
            start = fixed.expand(n_rows, -1)
        else:
            start = self._random_distinct(n_rows)
        # New tensors, not in-place writes: the previous step's outputs still hold the old ones
        # (a collector keeps them as the "next" observation of the truncated step).
        index, slot = self.index.clone(), self.slot.clone()
        index[rows] = start
        slot[rows] = 0
        self.index, self.slot = index, slot

    def _random_distinct(self, n_rows: int) -> torch.Tensor:
        """``[n_rows, N]`` uniformly random distinct cells, from the simulator's generator."""
        g, n, dev = self.generator, self.n_uavs, self.device
        if 4 * n * n > self.n_cells:
            keys = torch.rand(n_rows, self.n_cells, generator=g, device=dev)
            return keys.argsort(-1)[:, :n]
        cells = torch.randint(self.n_cells, (n_rows, n), generator=g, device=dev)
        # Rejection sampling: redraw rows with a repeat until all are distinct (uniform over
        # ordered distinct tuples, and cheap when N^2 << cells).
        while True:
            bad = physics.shared_cells(cells).any(-1)
            if not bad.any():
                return cells
            redraw = torch.randint(self.n_cells, (int(bad.sum()), n), generator=g, device=dev)
            cells[bad] = redraw

    def _per_cell(self, table: torch.Tensor) -> torch.Tensor:
        """Rows of a per-cell ``[G, ...]`` table for every UAV: ``[B, N, ...]``."""
        rows = table.index_select(0, self.index.reshape(-1))
        return rows.view(self.batch_size, self.n_uavs, *table.shape[1:])

    def action_mask(self) -> torch.Tensor:
        """``[B, N, A]`` bool: the moves that stay on the grid from each UAV's cell."""
        return self._per_cell(self.allowed)

    def draw_users(self) -> torch.Tensor:
        """``[B, C]`` bool users of the coming slot (sampled, or replayed in evaluation mode)."""
        if self.replay is not None:
            if (self.slot >= self.replay.shape[0]).any():
                raise RuntimeError(
                    "replayed user draws exhausted: give at least episode_length slots"
                )
            rows = torch.arange(self.batch_size, device=self.device)
            return self.replay[self.slot, rows]
        return bernoulli_words(self._user_threshold, self.batch_size, self.generator)

    def step(self, action: torch.Tensor) -> SlotOutcome:
        """Move every UAV, draw the slot's users and compute the rewards at the new cells.

        Args:
            action: ``[B, N]`` integer actions in ``0..A-1`` (see ``deepnoma.grid``).

        Returns:
            The slot's ``SlotOutcome``.

        Raises:
            ValueError: In strict mode, if a masked move is chosen (naming row and UAV), or if an
                action is out of range.
        """
        action = action.to(device=self.device, dtype=torch.long)
        if action.shape != self.index.shape:
            raise ValueError(
                f"actions must be [{self.batch_size}, {self.n_uavs}], got {list(action.shape)}"
            )
        flat = self.index * self.n_actions + action
        if ((action < 0) | (action >= self.n_actions)).any():
            raise ValueError(f"actions must be in 0..{self.n_actions - 1}, got {action.tolist()}")
        invalid = ~self._allowed_flat[flat]
        if self.strict and invalid.any():
            row, uav = (int(v) for v in torch.nonzero(invalid)[0])
            x, y = (int(v) for v in self.cells[self.index[row, uav]])
            raise ValueError(
                f"masked move in strict mode: batch row {row}, UAV {uav} at cell ({x}, {y}) chose "
                f"action {int(action[row, uav])} ({G.ACTION_NAMES[int(action[row, uav])]}), "
                "which leaves the grid"
            )
        users = self.draw_users()
        self.index = self._next_flat[flat]
        self.slot = self.slot + 1
        outcome = physics.evaluate(
            self.keys_at(self.index), users, self.index, self.gain_lut, self.params, torch.int8
        )
        return SlotOutcome(outcome, users, invalid, self.slot >= self.episode_length)

    def keys_at(self, index: torch.Tensor) -> torch.Tensor:
        """Association keys (``physics.association_keys``) of UAVs at given cells.

        Args:
            index: ``[..., N]`` 0-based flat cells.

        Returns:
            ``[..., N, C]`` keys against the candidate user cells, gathered from a table (the
            memory layout puts the UAV axis outermost, which makes the min over UAVs fast).
        """
        n = self.n_uavs
        lead = index.shape[:-1]
        rows = (index.reshape(-1, n) + self._key_offset).t().reshape(-1)
        keys = self._key_table.index_select(0, rows).view(n, -1, self._key_table.shape[-1])
        return keys.permute(1, 0, 2).view(*lead, n, -1)

    # ------------------------------------------------------------------ views of the state
    def positions(self) -> torch.Tensor:
        """``[B, N, 2]`` int64 1-based UAV cells."""
        return self._per_cell(self.cells)

    def global_state(self) -> torch.Tensor:
        """``[B, 2N]`` normalized UAV positions ``(x_1, y_1, ..., x_N, y_N)`` in [0, 1]."""
        return self._per_cell(self.normalized_cells).view(self.batch_size, -1)

    @property
    def observation_dim(self) -> int:
        """Size of one UAV's observation: own position, all positions, one-hot id."""
        return 2 + 3 * self.n_uavs

    def agent_observations(self) -> torch.Tensor:
        """``[B, N, 2 + 3N]`` per-UAV observation in [0, 1].

        Own normalized position (2), every UAV's normalized position in index order (2N) and
        a one-hot agent id (N). Decentralized UAVs know all positions (paper, section III).
        """
        b, n = self.batch_size, self.n_uavs
        own = self._per_cell(self.normalized_cells)
        obs = self._obs_template.expand(b, n, -1).clone()
        obs[..., :2] = own
        obs[..., 2 : 2 + 2 * n] = own.view(b, 1, 2 * n)
        return obs

    def joint_index(self) -> torch.Tensor:
        """``[B]`` joint tabular state ``sum_i index_i * G^(N-1-i)`` (``G = Nx * Ny``).

        Raises:
            ValueError: If ``G^N`` does not fit in int64 (use per-UAV cells instead).
        """
        if self._joint_radix is None:
            raise ValueError(f"{self.n_cells}^{self.n_uavs} joint states do not fit in int64")
        return (self.index * self._joint_radix).sum(-1)


def draw_user_sequence(
    scenario: ScenarioConfig,
    n_slots: int,
    batch_size: int | None = None,
    seed: int = 0,
    device: torch.device | str = "cpu",
) -> torch.Tensor:
    """A reproducible user-draw sequence for ``NomaSimulator.replay_users``.

    Args:
        scenario: The scenario.
        n_slots: Number of slots T.
        batch_size: Copies B; None gives ``[T, C]`` shared by all copies.
        seed: Seed of a dedicated generator.
        device: torch device.

    Returns:
        ``[T, C]`` or ``[T, B, C]`` bool.
    """
    pmap = scenario.probability_map(torch.float64).reshape(-1)
    thresholds = presence_thresholds(pmap[pmap > 0]).to(device)
    g = torch.Generator(device=device)
    g.manual_seed(seed)
    draws = bernoulli_words(thresholds, n_slots * (batch_size or 1), g)
    return draws.view(n_slots, -1) if batch_size is None else draws.view(n_slots, batch_size, -1)
