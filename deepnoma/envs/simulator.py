"""The batched multi-UAV NOMA simulator that every env face (TorchRL, Gymnasium, PettingZoo) wraps.

Pure torch, ``B`` independent copies stepped together on CPU or CUDA. ``NomaSimulator`` is the
stepping state: the UAV cells, the slot counters and the user model's state, and the step that
moves them. Its other jobs are parts of their own, each with one job:

* ``deepnoma.actions``: the action rule of every face (``check_actions``) and the joint
  numbering of actions and states (``joint_index``, ``joint_states``).
* ``deepnoma.envs.streams``: the random streams and their layouts (``RandomStreams``: shared,
  blocks of rows, per copy); the simulator never touches the global generators.
* ``deepnoma.envs.replay``: replayed user draws (``draw_user_sequence``, ``UserReplay``).
* ``deepnoma.envs.observations``: what the faces observe (``Observations``).
* ``deepnoma.physics.GainPath``: which rule gives eq. (9) and the served gains, and the tables
  it reads; every reward comes from ``deepnoma.physics``.
* The user model's ``UserPart`` (``deepnoma.scenario``): candidate cells and presence.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from deepnoma import actions as J
from deepnoma import grid as G
from deepnoma import physics
from deepnoma.actions import _holds_bool, _short, check_actions  # the action rule's checks
from deepnoma.config.loader import load_config
from deepnoma.config.schema import ScenarioConfig
from deepnoma.envs.observations import Observations
from deepnoma.envs.replay import UserReplay
from deepnoma.envs.rules import check_seed
from deepnoma.envs.streams import (  # copy_seeds: re-exported
    RandomStreams,
    Seeding,
    copy_seeds,
    host_view,
)
from deepnoma.errors import ActionError, ConfigError
from deepnoma.runtime import TimedCompile
from deepnoma.scenario.base import UserPart, presence_thresholds

__all__ = [
    "NomaSimulator",
    "Seeding",
    "SlotOutcome",
    "copy_seeds",
    "resolve_scenario",
]

# Association tables of every placement (G^N rows of C user cells, int8 + float each): up to
# 4M entries (20 MiB in float32), for batches where one gather per slot pays for the table.
_TABLE_MAX_ENTRIES = 2**22
_TABLE_MIN_BATCH = 64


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

    Seeding: the users of every slot and the random start cells come from the simulator's own
    random state (``streams``, a ``streams.RandomStreams``), in one of two layouts.
    ``"shared"`` (the default): one generator serves all B copies in turn, so what a copy draws
    depends on B; ``set_block_seeds`` splits the copies into K blocks of rows, block k drawing
    exactly what a simulator of B / K copies seeded with the k-th seed draws
    (``deepnoma.training.stacked`` trains K seeds so). ``"per_copy"``: copy b has its own
    counter-based stream seeded ``copy_seeds[b]``, so copy b of any simulator equals a B = 1
    simulator seeded ``copy_seeds[b]``, bit for bit, whatever B. Both put their whole random
    state in ``get_state``, so a restored simulator goes on bit for bit.

    Parts: the user model (``scenario.users``, its batched ``UserPart`` in ``users_part``) gives
    the candidate cells and each slot's presence probabilities; the channel model
    (``scenario.channel``) the mean gain of a distance, and its gain path (``path``, a
    ``physics.GainPath``) which rule applies: without fading and with a mean gain that falls
    with distance, the integer-key path (for large batches through the tables of every
    placement); otherwise the float-gain path (``physics.evaluate_gains``). Beyond the users, a
    slot may draw more random words per copy from the same stream (the user model's, e.g.
    waypoints, and the fading of every (UAV, user) pair: ``extra_words``); the paper's scenario
    draws none, so its streams are what they always were. Moving users' state is in
    ``get_state`` too. What the faces observe is built by ``observations``.

    Args:
        scenario: The scenario config.
        batch_size: Number of copies B.
        device: torch device.
        dtype: Floating dtype of gains and rewards.
        seed: Seed of the simulator's random state (None: a fixed default, 0): a whole number
            in ``0 .. 2^63 - 1`` (the seed rule of every face, ``deepnoma.envs.rules``).
        strict: Raise on a masked move instead of leaving the UAV in place.
        start_cells: ``[N, 2]`` fixed 1-based start cells overriding ``scenario.start``.
        seeding: ``"shared"`` or ``"per_copy"``, see above.

    Raises:
        ConfigError: If ``seeding`` is unknown or the seed breaks the seed rule.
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
        seeding: Seeding = "shared",
    ) -> None:
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        # The random state of the copies, in the layout ``seeding`` (``streams.RandomStreams``).
        self.streams = RandomStreams(
            seeding, batch_size, torch.device(device), 0 if seed is None else seed
        )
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
        self._masked_flat = ~self._allowed_flat  # one gather per step finds the masked moves
        self.allowed = allowed
        self.cells = G.grid_cells(self.nx, self.ny, dev)

        # The user model's batched part: candidate cells, per-slot probabilities, its state.
        self.users_part: UserPart = scenario.users.build(self.nx, self.ny, batch_size, dev)
        candidate = self.users_part.candidate_index
        self.user_index = candidate
        self.user_cells = self.cells[candidate]
        pmap = scenario.probability_map(torch.float64).reshape(-1).to(dev)
        self.user_prob = pmap[candidate].to(dtype)  # slot 0's, for dynamic user models
        self._user_threshold = presence_thresholds(pmap[candidate])
        # The gain and association path (``physics.GainPath``): which rule gives eq. (9) and
        # the served gains (keyed on integer keys, or float gains under fading or a mean gain
        # that does not fall with distance), and the tables it reads.
        self.path = physics.GainPath(
            self.params, self.nx, self.ny, self.user_cells, self.n_uavs, dtype
        )
        self.gain_lut = self.path.lut  # views of the path, named as before it existed
        self.fading = self.params.fading
        self.monotone = self.path.rule.monotone
        self.general_gains = not self.path.rule.keyed  # the float path

        self.joint_fits = J.joint_fits(self.n_cells, self.n_uavs)
        # Eq. (9)'s serving UAV and gain of every user cell for every placement
        # (``path.placement_tables``), made at the first step of a large batch: one gather per
        # slot then (the tabulated schedule of the keyed path).
        self._placed: tuple[torch.Tensor, torch.Tensor] | None = None
        self._tabulate = (
            not self.general_gains
            and self.joint_fits
            and batch_size >= _TABLE_MIN_BATCH
            and self.n_cells**self.n_uavs * candidate.shape[0] <= _TABLE_MAX_ENTRIES
        )
        # What the faces observe (``observations.Observations``). Every UAV's observation is a
        # function of the joint state too: for a large batch and few enough joint states, one
        # gather per slot from a table of them all (made at first use) replaces the per-cell
        # gathers and copies.
        obs_dim = 2 + 3 * self.n_uavs
        self.observations = Observations(
            self.cells,
            self.nx,
            self.ny,
            self.n_uavs,
            tabulate=self.joint_fits
            and batch_size >= _TABLE_MIN_BATCH
            and self.n_cells**self.n_uavs * self.n_uavs * obs_dim <= _TABLE_MAX_ENTRIES,
        )
        # The joint index of the current cells (``joint_index``), made at the first ask after
        # the cells change and kept for all who ask until they change again: the ``index``
        # setter, the one place they change, drops it.
        self._joint: torch.Tensor | None = None
        # A slot's physics from the association on: physics' own functions, or their
        # torch.compile'd versions (compile_physics).
        self._served: Callable[..., physics.RewardBreakdown] = physics.evaluate_served
        self._gains: Callable[..., physics.RewardBreakdown] = physics.evaluate_gains
        self.compiled: list[TimedCompile] = []
        self.start_index: torch.Tensor | None = None
        self.set_start_cells(start_cells if start_cells is not None else scenario.start)

        self._replay: UserReplay | None = None  # replayed user draws (replay_users)
        # The cells and slots. numpy views of them on the CPU (host_state) are made at the first
        # ask after they change and dropped where they change (the index setter and _set_slot).
        self._index = torch.zeros(batch_size, self.n_uavs, dtype=torch.long, device=dev)
        self._host: tuple[np.ndarray, np.ndarray] | None = None
        self._slot_bound: int | None = None  # at least every copy's slot (None: unknown)
        self._set_slot(torch.zeros(batch_size, dtype=torch.long, device=dev), None)
        self.reset()

    # ------------------------------------------------------------------ the cells
    @property
    def index(self) -> torch.Tensor:
        """``[B, N]`` int64 0-based flat cell of every UAV (``grid.index_of_cell``).

        The simulator's own steps never write into this tensor (a step or a reset makes a new
        one, so what an earlier step handed out keeps its values); the one-copy faces'
        compiled step (``deepnoma.envs.one_copy``) is the exception: it moves a one-copy
        simulator's cells in place (through ``host_state``), then records that it did
        (``advance``). To place UAVs, assign a
        new tensor (``sim.index = cells``): assignment is where the cells change, and where
        what is derived from them (the joint index) is dropped. Writing into the tensor in
        place is not seen by what was derived from the cells before.
        """
        return self._index

    @index.setter
    def index(self, cells: torch.Tensor) -> None:
        self._index = cells
        self._host = None
        self._joint = None

    # ------------------------------------------------------------------ slots
    @property
    def slot(self) -> torch.Tensor:
        """``[B]`` int64 slots played in every copy's episode (``episode_length``: ended)."""
        return self._slot

    @slot.setter
    def slot(self, value: torch.Tensor) -> None:
        self._set_slot(value, None)  # set from outside: the bound is read when it matters

    def _set_slot(self, value: torch.Tensor, bound: int | None) -> None:
        self._slot = value
        self._host = None
        self._slot_bound = bound

    def host_state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(cells [B, N], keys [B], draws [B], slots [B])``: numpy views of the live state.

        ``index``, ``streams.stream_keys``, ``streams.draws`` and ``slot``, sharing their
        memory: what a compiled step reads and moves on in place (``deepnoma.envs.one_copy``),
        handed out without a ``Tensor.numpy()`` per call: the views are made at the first ask
        after the tensors were assigned and kept until they are assigned again. Call it again
        after anything that assigns them (a step of the simulator's own, a reset, a seed, a
        restore); a compiled step that wrote through the views records it with ``advance``.

        Raises:
            ValueError: Unless the simulator is on the CPU with per-copy streams.
        """
        if self._host is None:
            cells, slots = host_view(self._index), host_view(self._slot)
            if cells is not None and slots is not None:
                self._host = (cells, slots)
        counters = self.streams.host_counters
        if counters is None or self._host is None:
            raise ValueError("host_state needs a CPU simulator with seeding='per_copy'")
        return self._host[0], counters[0], counters[1], self._host[1]

    def ended(self, active: torch.Tensor | None = None) -> torch.Tensor | None:
        """``[B]`` bool copies (of ``active``) whose episode has ended, or None when none has.

        The simulator keeps a host-side upper bound of the copies' slots (0 after a reset of
        every copy, one more per step), so that while it is below ``episode_length`` this reads
        nothing from the device; a training loop resets every copy at once when their episodes
        end, so it never reads. Otherwise one read (two when the bound was unknown).

        Args:
            active: ``[B]`` bool copies to consider (None: all).
        """
        if self._slot_bound is None:
            self._slot_bound = int(self._slot.max())
        if self._slot_bound < self.episode_length:
            return None
        over = self._slot >= self.episode_length
        if active is not None:
            over = over & active.to(device=self.device, dtype=torch.bool).reshape(-1)
        return over if bool(over.any()) else None

    # ------------------------------------------------------------------ seeding and state
    @property
    def seeding(self) -> Seeding:
        """The random-stream layout, ``"shared"`` or ``"per_copy"``."""
        return self.streams.seeding

    @property
    def generator(self) -> torch.Generator:
        """The shared layout's generator (per copy: seeded, but never drawn from)."""
        return self.streams.generator

    @property
    def block_generators(self) -> list[torch.Generator] | None:
        """The generators of the blocks of rows (``set_block_seeds``), or None."""
        return self.streams.block_generators

    @property
    def copy_seeds(self) -> torch.Tensor | None:
        """``[B]`` int64 seeds of the per-copy streams (``per_copy`` only, else None)."""
        return self.streams.copy_seeds

    def seed(self, seed: int) -> None:
        """Reseed the simulator's random state (per copy: new copy seeds, counters at zero).

        Shared blocks (``set_block_seeds``) end: every copy draws from the one generator again.

        Raises:
            ConfigError: If the seed breaks the seed rule of every face (``check_seed``: a
                whole number in ``0 .. 2^63 - 1``).
        """
        checked = check_seed(seed, "NomaSimulator.seed")
        if checked is None:
            raise ConfigError("NomaSimulator.seed: seed=None is not a seed: give a whole number")
        self.streams.seed(checked)

    def set_copy_seeds(self, seeds: torch.Tensor) -> None:
        """Give the B per-copy streams these seeds and start anew (``per_copy`` only).

        The draw counters go back to zero and every copy starts a new episode, as in a
        simulator built with these seeds, so copy b then goes on exactly as a one-copy
        simulator seeded ``seeds[b]`` would from its construction; the concatenation of
        several simulators' ``copy_seeds`` makes one simulator whose slices are those
        simulators, bit for bit (``deepnoma.training.stacked`` trains several seeds so).

        Args:
            seeds: ``[B]`` int64 seeds in ``0 .. 2^63 - 1``.

        Raises:
            ConfigError: Under ``seeding="shared"``.
            ValueError: If ``seeds`` is not ``[B]`` or holds a seed out of range.
        """
        self.streams.set_copy_seeds(seeds)
        self.reset()

    def set_block_seeds(self, seeds: Sequence[int]) -> None:
        """Split the copies into ``len(seeds)`` blocks of rows, each with its own generator.

        Block k (rows ``k B / K .. (k + 1) B / K - 1``) then draws its users, its other random
        words and its random starts from a generator seeded ``seeds[k]``, in the order and
        shapes a simulator of ``B / K`` copies seeded ``seeds[k]`` draws them, so every block
        goes on exactly as that simulator would from its construction (every copy starts a new
        episode now, as there). ``shared`` seeding only: per copy, ``set_copy_seeds`` does it.

        Args:
            seeds: K seeds, K dividing B.

        Raises:
            ConfigError: Under ``seeding="per_copy"``.
            ValueError: If K does not divide B.
        """
        self.streams.set_block_seeds(seeds)
        self.reset()

    def get_state(self) -> dict[str, Any]:
        """Everything needed to continue bit-identically: cells, slots, random state, replay."""
        state: dict[str, Any] = {"index": self.index.clone(), "slot": self.slot.clone()}
        state.update(self.streams.get_state())
        replay = self._replay
        state["replay"] = None if replay is None else replay.draws.clone()
        if replay is not None and replay.probability is not None:
            state["replay_probability"] = replay.probability.clone()
        users = self.users_part.get_state()
        if users:  # only dynamic user models have a state; static states stay as they were
            state["users"] = users
        return state

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore a state returned by ``get_state``.

        Raises:
            ValueError: If the state holds another number of copies or UAVs.
            CheckpointError: If it was saved with the other seeding layout.
        """
        index = state["index"].to(self.device)
        if index.shape != self.index.shape:
            raise ValueError(
                f"state holds cells of shape {list(index.shape)}, expected {list(self.index.shape)}"
            )
        self.streams.set_state(state)
        self.index = index.clone()
        self.slot = state["slot"].to(self.device).clone()
        replay = state.get("replay")
        self._replay = None
        if replay is not None:
            self.replay_users(replay, state.get("replay_probability"))
        if "users" in state:
            self.users_part.set_state(state["users"])

    def replay_users(
        self, draws: torch.Tensor | None, probability: torch.Tensor | None = None
    ) -> None:
        """Evaluation mode: replay given user draws instead of sampling them.

        Slot ``t`` of every episode (``t = 0`` being the first step after a reset) uses
        ``draws[t]``, so methods evaluated from the same start see identical users (common
        random numbers). ``None`` returns to sampling.

        Args:
            draws: ``[T, C]`` or ``[T, B, C]`` bool, ``T >= episode_length``; see
                ``draw_user_sequence``.
            probability: ``[T + 1, C]`` or ``[T + 1, B, C]`` presence probabilities of the
                replayed slots (``draw_user_sequence(..., with_probability=True)``), for
                ``presence_probability`` (the ``probability`` demand map) of a dynamic user
                model; None: the simulator's own model state (exact for static users).
        """
        self._replay = None
        if draws is not None:
            c = self.user_cells.shape[0]
            self._replay = UserReplay(
                draws, probability, self.batch_size, c, self.episode_length, self.device
            )

    @property
    def replay(self) -> torch.Tensor | None:
        """``[T, B, C]`` bool replayed user draws (``replay_users``), or None when sampling."""
        return None if self._replay is None else self._replay.draws

    # ------------------------------------------------------------------ dynamics
    def start_cells_index(self, cells: Any) -> torch.Tensor:
        """Validate 1-based start cells and turn them into 0-based flat indices.

        Args:
            cells: ``[N, 2]`` 1-based ``(x, y)`` cells (list, array or tensor), one per UAV.

        Returns:
            ``[N]`` int64 flat indices on the simulator's device.

        Raises:
            ConfigError: A ``ValueError``: if the cells are not integers (a float such as 1.5
                is refused, never truncated), the shape is not ``[N, 2]``, a cell is off the
                grid or two coincide.
        """
        if isinstance(cells, torch.Tensor):
            integral = not (cells.dtype == torch.bool or cells.is_floating_point())
            integral = integral and not cells.is_complex()
        else:
            try:
                integral = not _holds_bool(cells) and np.asarray(cells).dtype.kind in "iu"
            except (ValueError, TypeError):  # ragged lists, objects numpy cannot hold
                integral = False
        if not integral:
            raise ConfigError(
                f"start_cells={_short(cells)} is not made of integers: give [N, 2] 1-based "
                "integer cells (x, y), one per UAV"
            )
        t = torch.as_tensor(cells, dtype=torch.long).cpu()
        if t.shape != (self.n_uavs, 2):
            raise ConfigError(f"start_cells must be [{self.n_uavs}, 2], got shape {list(t.shape)}")
        off = (t < 1).any(-1) | (t[:, 0] > self.nx) | (t[:, 1] > self.ny)
        if off.any():
            j = int(torch.nonzero(off)[0])
            raise ConfigError(
                f"start_cells[{j}]={t[j].tolist()} is off the 1-based {self.nx}x{self.ny} grid"
            )
        index = G.index_of_cell(t, self.ny)
        if physics.shared_cells(index).any():
            raise ConfigError(f"start_cells={t.tolist()} puts two UAVs in one cell")
        return index.to(self.device)

    def compile_physics(self) -> None:
        """Step through ``torch.compile``'d physics from now on (``runtime.compile``).

        From the association on (the served gains, rates, collisions and rewards:
        ``physics.evaluate_served``, or ``evaluate_gains`` with fading or a non-monotone
        gain) a slot runs as one inductor graph: generated C++ on CPU, Triton on CUDA. Moves,
        user draws and the association itself stay eager, so cells, users and who serves
        whom are eager's bits; the rates and rewards agree within float rounding (inductor
        schedules ``log2`` and the sums its own way). Inductor's on-disk cache
        (``deepnoma.runtime.compile_cache_dir``) makes the compile of a later run with the
        same shapes short.

        It compiles here, on a slot with no user present (a pure function of the state, which
        it does not change), so that a platform where inductor cannot compile fails before a
        run starts, and the first slot of training is not the one that pays; ``compiled``
        holds the timed functions (``compile_seconds``).

        Raises:
            ConfigError: If inductor fails to compile (no C++ compiler on CPU, no Triton on
                CUDA), naming ``runtime.compile``.
        """
        if self.compiled:
            return
        served, gains = TimedCompile(physics.evaluate_served), TimedCompile(physics.evaluate_gains)
        self.compiled = [served, gains]
        self._served, self._gains = served, gains
        nobody = torch.zeros(
            self.batch_size, self.user_cells.shape[0], dtype=torch.bool, device=self.device
        )
        try:
            if self.general_gains:
                self._evaluate_general(nobody, None)
            else:
                nearest, gain = self._association()
                self._served(nearest, gain, nobody, self._index, self.params, torch.int8)
        except Exception as exc:  # inductor's failures have no common type
            self.compiled = []
            self._served, self._gains = physics.evaluate_served, physics.evaluate_gains
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise ConfigError(
                f"runtime.compile=true: torch.compile could not compile the env's physics on "
                f"{self.device} ({type(exc).__name__}: {first}); set runtime.compile=false "
                "(eager, the default) or install what inductor needs (a C++ compiler on CPU, "
                "Triton on CUDA)"
            ) from exc

    @property
    def compile_seconds(self) -> float | None:
        """Seconds the compiled physics took to compile (None: not compiled, or not yet)."""
        times = [c.seconds for c in self.compiled if c.seconds is not None]
        return sum(times) if times else None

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
            start = self.streams.random_distinct(rows, self.n_uavs, self.n_cells)
        # New tensors, not in-place writes: the previous step's outputs still hold the old ones
        # (a collector keeps them as the "next" observation of the truncated step).
        index, slot = self.index.clone(), self._slot.clone()
        index[rows] = start
        slot[rows] = 0
        self.index = index
        # After a reset of every copy the bound is 0; else it still holds.
        self._set_slot(slot, 0 if n_rows == self.batch_size else self._slot_bound)
        self.users_part.reset(rows)

    def action_mask(self) -> torch.Tensor:
        """``[B, N, A]`` bool: the moves that stay on the grid from each UAV's cell."""
        return self.observations.per_cell(self.allowed, self._index)

    def presence_probability(self) -> torch.Tensor:
        """``[B, C]`` float64 presence probability of the coming slot of every copy.

        Under replay with probabilities (``replay_users``), those of the replayed sequence.
        """
        replayed = None if self._replay is None else self._replay.presence(self.slot)
        if replayed is not None:
            return replayed
        return self.users_part.probability(self.slot).to(torch.float64)

    def demand_map(self, users: torch.Tensor | None, kind: str) -> torch.Tensor:
        """``[B, Nx, Ny]`` float32 demand map on the grid, ``[b, x-1, y-1]`` for cell (x, y).

        Args:
            users: ``[B, C]`` bool users of the slot just played (None right after a reset:
                no users yet).
            kind: ``"presence"`` (those users, 0/1) or ``"probability"`` (the presence
                probability of the coming slot, ``presence_probability``).
        """
        values = self.presence_probability() if kind == "probability" else users
        return self.observations.demand_map(values, self.user_index, self.batch_size)

    def draw_users(self, active: torch.Tensor | None = None) -> torch.Tensor:
        """``[B, C]`` bool users of the coming slot (sampled, or replayed in evaluation mode).

        Args:
            active: ``[B]`` bool rows that take the slot (all when None). The other rows get
                users too (ignored by the caller) but, per copy, keep their draw counters, and
                with replayed draws they may stand past the end of the sequence.
        """
        users, _ = self._draw_slot(active)
        return users

    @property
    def extra_words(self) -> int:
        """Random int64 words per copy and slot besides the users: the user model's, fading's."""
        return self.users_part.n_words + self.path.fading_words

    def _draw_slot(self, active: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor | None]:
        """The users of the coming slot and the slot's other random words.

        Returns:
            ``users [B, C]`` bool and ``words [B, extra_words]`` int64 (None when there are
            none: the paper's scenario draws exactly what it always drew).
        """
        extra = self.extra_words
        replay = self._replay
        if replay is not None and not extra:
            return replay.users(self.slot, active), None  # no random state moves, as always
        part = self.users_part
        thresholds = self._user_threshold if part.static else part.thresholds(self.slot)
        # Under replay the slot's other words are still drawn (per copy the draw still counts,
        # its user lanes unused), so the random state moves as it does when sampling.
        users, rest = self.streams.draw_slot(thresholds, extra, active, replay is not None)
        if replay is not None:
            users = replay.users(self.slot, active)
        assert users is not None  # drawn, unless replayed
        if replay is None and not part.static:
            support = part.support(self.slot)
            if support is not None:  # probability 0 there, below what a threshold can say
                users = users & support
        return users, rest

    def step(
        self,
        action: Any,
        what: str = "NomaSimulator.step: action",
        active: torch.Tensor | None = None,
    ) -> SlotOutcome:
        """Move every UAV, draw the slot's users and compute the rewards at the new cells.

        Args:
            action: ``[B, N]`` integer actions in ``0..A-1`` (see ``deepnoma.grid`` and
                ``check_actions``, the rule every face applies through this call).
            what: The face and argument named by error messages.
            active: ``[B]`` bool rows that take the slot; None (the default) for all. The other
                rows stay where they are, at their slot, and keep their per-copy random streams
                (their actions are still checked for type and range, not for masks); their
                entries of the outcome are to be ignored. For a vector env whose finished rows
                reset instead of stepping (Gymnasium's next-step autoreset).

        Returns:
            The slot's ``SlotOutcome``.

        Raises:
            ActionError: If the actions are not integers, not ``[B, N]`` or out of range, or, in
                strict mode, if a masked move is chosen (naming row and UAV). Nothing moves.
        """
        index = self._index
        action = check_actions(action, tuple(index.shape), self.n_actions, what)
        action = action.to(self.device)
        flat = index * self.n_actions + action
        # 1-D gathers by index_select: the values of indexing, faster on CPU.
        invalid = self._masked_flat.index_select(0, flat.view(-1)).view(flat.shape)
        if active is not None:
            active = active.to(device=self.device, dtype=torch.bool).reshape(self.batch_size)
            invalid = invalid & active.unsqueeze(-1)
        if self.strict and invalid.any():
            row, uav = (int(v) for v in torch.nonzero(invalid)[0])
            raise self.masked_move_error(row, uav, int(action[row, uav]), what)
        users, words = self._draw_slot(active)
        moved = self._next_flat.index_select(0, flat.view(-1)).view(flat.shape)
        bound = None if self._slot_bound is None else self._slot_bound + 1
        if active is None:
            self.index = moved
            self._set_slot(self._slot + 1, bound)
        else:
            self.index = torch.where(active.unsqueeze(-1), moved, index)
            self._set_slot(self._slot + active.long(), bound)
        if self.general_gains:
            outcome = self._evaluate_general(users, words)
        else:
            nearest, gain = self._association()
            outcome = self._served(nearest, gain, users, self._index, self.params, torch.int8)
        part = self.users_part
        if not part.static:
            part.advance(None if words is None else words[:, : part.n_words], active)
        return SlotOutcome(outcome, users, invalid, self.slot >= self.episode_length)

    def restart(self) -> None:
        """Record a new episode that the compiled one-copy reset began in place.

        ``deepnoma.envs.one_copy`` starts an episode as ``reset()`` does, drawing a random
        start from the copy's per-copy stream (``deepnoma.compiled.world.one_copy_reset``) or
        taking the configured fixed start, and writes the cells, the slot count and the draw
        count through ``host_state``'s views; this records the rest: what was derived from the
        old cells is dropped, the slot bound is 0, and the user model starts again.
        """
        self._joint = None
        self._slot_bound = 0
        if not self.users_part.static:  # a static model has no state to start again
            self.users_part.reset(torch.ones(self.batch_size, dtype=torch.bool, device=self.device))

    def advance(self) -> None:
        """Record a slot played outside the simulator, by its compiled one-copy step.

        ``deepnoma.envs.one_copy`` plays a slot of a copy with the compiled slot (which is
        ``step`` bit for bit), moving the cells, the slot counts and the per-copy streams'
        draw counts on in place, through ``host_state``'s views; this records the rest as
        ``step`` would: it drops what was derived from the old cells (the joint index) and
        counts the slot in the slot bound.
        """
        self._joint = None
        if self._slot_bound is not None:
            self._slot_bound += 1

    def masked_move_error(self, row: int, uav: int, move: int, what: str) -> ActionError:
        """The strict mode's refusal of a masked move by UAV ``uav`` of copy ``row``."""
        x, y = (int(v) for v in self.cells[self._index[row, uav]])
        return ActionError(
            f"{what}: masked move in strict mode: batch row {row}, UAV {uav} at cell ({x}, "
            f"{y}) chose action {move} ({G.ACTION_NAMES[move]}), which leaves the grid; choose "
            "a move allowed by the action mask, or build the env with strict=False to leave "
            "the UAV in place"
        )

    def gains_at(self, index: torch.Tensor, words: torch.Tensor | None = None) -> torch.Tensor:
        """Gains of UAVs at ``index`` (``[B, N]``) to every candidate user: ``[B, N, C]``.

        ``physics.GainPath.gains_at``: the mean gains of the channel model, times the fading
        powers drawn from ``words`` (``[B, >= N * C * lanes]`` int64) when there is fading.
        """
        return self.path.gains_at(index, words)

    def _evaluate_general(
        self, users: torch.Tensor, words: torch.Tensor | None
    ) -> physics.RewardBreakdown:
        """The slot's rewards on the float path (fading, or a non-monotone mean gain)."""
        fading_words = None if words is None else words[:, self.users_part.n_words :]
        path, index = self.path, self._index
        gains = path.gains_at(index, fading_words)
        return self._gains(gains, users, index, self.params, torch.int8, path.serving_at(index))

    def _association(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Eq. (9) of the current cells on the keyed path: ``[B, C]`` serving UAVs and gains.

        Gathered by joint state from the path's tables of every placement when the simulator
        keeps them (the same function, evaluated ahead), else from the association keys.
        """
        if not self._tabulate:
            return self.path.association(self._index)
        if self._placed is None:
            self._placed = self.path.placement_tables(self.joint_states())
        nearest, gain = self._placed
        state = self.joint_index()
        return nearest.index_select(0, state), gain.index_select(0, state)

    def keys_at(self, index: torch.Tensor) -> torch.Tensor:
        """Association keys of UAVs at ``index`` ``[..., N]``: ``[..., N, C]``.

        ``physics.GainPath.keys_at`` (``physics.association_keys`` against the candidate
        user cells).
        """
        return self.path.keys_at(index)

    # ------------------------------------------------------------------ views of the state
    def positions(self) -> torch.Tensor:
        """``[B, N, 2]`` int64 1-based UAV cells."""
        return self.observations.positions(self._index)

    def normalized_positions(self) -> torch.Tensor:
        """``[B, N, 2]`` float32 UAV cells mapped to [0, 1] (cell (1, 1) to 0, (Nx, Ny) to 1)."""
        return self.observations.normalized_positions(self._index)

    def global_state(self, own: torch.Tensor | None = None) -> torch.Tensor:
        """``[B, 2N]`` normalized UAV positions ``(x_1, y_1, ..., x_N, y_N)`` in [0, 1].

        Args:
            own: ``normalized_positions()`` of the current cells when already at hand.
        """
        return self.observations.global_state(self._index, own)

    def state_of(self, observations: torch.Tensor) -> torch.Tensor:
        """``global_state()`` read off ``agent_observations()`` ``[B, N, 2 + 3N]``: ``[B, 2N]``."""
        return self.observations.state_of(observations)

    @property
    def observation_dim(self) -> int:
        """Size of one UAV's observation: own position, all positions, one-hot id."""
        return self.observations.dim

    def agent_observations(self, own: torch.Tensor | None = None) -> torch.Tensor:
        """``[B, N, 2 + 3N]`` per-UAV observation in [0, 1] (``Observations.agent_observations``).

        Own normalized position (2), every UAV's normalized position in index order (2N) and
        a one-hot agent id (N). Decentralized UAVs know all positions (paper, section III).

        Args:
            own: ``normalized_positions()`` of the current cells when already at hand.
        """
        return self.observations.agent_observations(self._index, self.joint_index, own)

    def joint_states(self) -> torch.Tensor:
        """Per-UAV flat cells of every joint state: ``[G^N, N]`` int64, row ``s`` for state ``s``.

        Undoes ``joint_index``: ``joint_states()[joint_index()]`` is ``index``
        (``deepnoma.actions.joint_states``).

        Raises:
            ValueError: If ``G^N`` does not fit in int64.
        """
        return J.joint_states(self.n_cells, self.n_uavs, self.device)

    def joint_index(self) -> torch.Tensor:
        """``[B]`` joint tabular state ``sum_i index_i * G^(N-1-i)`` (``G = Nx * Ny``).

        ``deepnoma.actions.joint_index`` of the current cells, made once after they change and
        shared by the step's association, the emitted key and the observation table.

        Raises:
            ValueError: If ``G^N`` does not fit in int64 (use per-UAV cells instead).
        """
        joint = self._joint
        if joint is None:
            if not self.joint_fits:
                raise ValueError(f"{self.n_cells}^{self.n_uavs} joint states do not fit in int64")
            joint = self._joint = J.joint_index(self._index, self.n_cells)
        return joint
