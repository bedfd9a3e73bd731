"""The batched multi-UAV NOMA simulator that every env face (TorchRL, Gymnasium, PettingZoo) wraps.

Pure torch, ``B`` independent copies stepped together on CPU or CUDA. The simulator owns its
random state and never touches the global generators; all rewards come from ``deepnoma.physics``.
It also holds the one action rule of every face (``check_actions``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import torch

from deepnoma import grid as G
from deepnoma import physics
from deepnoma.config.loader import load_config
from deepnoma.config.schema import ScenarioConfig
from deepnoma.envs.rules import check_seed
from deepnoma.errors import ActionError, CheckpointError, ConfigError
from deepnoma.runtime import TimedCompile
from deepnoma.scenario.base import UserPart, presence_thresholds

__all__ = [
    "SEEDINGS",
    "ActionError",
    "NomaSimulator",
    "SlotOutcome",
    "check_actions",
    "check_joint_actions",
    "copy_seeds",
    "counter_words",
    "draw_user_sequence",
    "joint_action_mask",
    "joint_actions",
    "mix64",
    "resolve_scenario",
    "split_joint_actions",
]

# A joint index over G^N cells must fit int64 with room for the action digits.
_MAX_JOINT = 2**62
# Association tables of every placement (G^N rows of C user cells, int8 + float each): up to
# 4M entries (20 MiB in float32), for batches where one gather per slot pays for the table.
_TABLE_MAX_ENTRIES = 2**22
_TABLE_MIN_BATCH = 64

SEEDINGS = ("shared", "per_copy")
"""The random-stream layouts of ``NomaSimulator(seeding=...)``."""

Seeding = Literal["shared", "per_copy"]


# ---------------------------------------------------------------------- the action rule
def _holds_bool(value: Any) -> bool:
    """Whether a (nested) list or tuple holds a bool, which numpy would silently make an int."""
    if isinstance(value, (bool, np.bool_)):
        return True
    if isinstance(value, (list, tuple)):
        return any(_holds_bool(v) for v in value)
    return False


def _short(value: Any) -> str:
    """A one-line repr of a user's value, short enough for an error message."""
    text = " ".join(repr(value).split())
    return text if len(text) <= 200 else text[:197] + "..."


def check_actions(value: Any, shape: tuple[int, ...], n_actions: int, what: str) -> torch.Tensor:
    """The action rule of every face: integers of the expected shape, each a move in ``0..A-1``.

    Floating (even integral, such as ``2.0``), bool and complex values are refused in every form
    (tensor, array, scalar, list), so that no face rounds or casts an action. Masks are not
    checked here: a masked move is a legal action (the UAV stays in place, or strict mode
    refuses it in ``NomaSimulator.step``).

    A tensor is checked where it lives: dtype and shape from its metadata, the range with one
    ``aminmax`` and one host read of its two results. That read is the one the simulator's range
    check has always made per step (no new sync), and it must stay eager: an out-of-range move
    would otherwise index the move tables of another cell (on CUDA, past their end: a device-side
    assert instead of a message).

    Args:
        value: The actions: a tensor (any integer dtype, any device), a numpy array or scalar, a
            Python int, or a nested list or tuple of ints.
        shape: The expected shape: ``(B, N)`` for the batched simulator, ``(N,)`` for the
            Gymnasium face, ``()`` for one PettingZoo agent.
        n_actions: A, the number of moves.
        what: The face and argument, for messages (e.g. ``"UavNomaGymEnv.step: action"``).

    Returns:
        The actions as an int64 tensor of ``shape``, on the value's device (CPU for non-tensors).

    Raises:
        ActionError: If the values are not integers, the shape differs or a value is out of range.
    """
    return _check_integers(
        value,
        shape,
        n_actions,
        what,
        lambda: "(" + ", ".join(f"{i} {G.ACTION_NAMES[i]}" for i in range(n_actions)) + ")",
    )


def check_joint_actions(
    value: Any, shape: tuple[int, ...], n_uavs: int, n_actions: int, what: str
) -> torch.Tensor:
    """The action rule for joint actions: integers of ``shape``, each in ``0..A^N-1``.

    The rule of ``check_actions`` (no floats, bools or complex values, in any form) for the flat
    joint action of the Gymnasium face's ``joint_action="discrete"`` option, numbered as by
    ``joint_actions``.

    Args:
        value: The joint actions (tensor, array, scalar or nested list of ints).
        shape: The expected shape: ``()`` for one env, ``(B,)`` for a vector env.
        n_uavs: N.
        n_actions: A, the moves of one UAV.
        what: The face and argument, for messages.

    Returns:
        The joint actions as an int64 tensor of ``shape``.

    Raises:
        ActionError: If the values are not integers, the shape differs or a value is out of range.
    """
    code = f"(sum_i a_i * {n_actions}^(N-1-i) over the UAVs' moves a_i, UAV 0 first, N = {n_uavs})"
    return _check_integers(value, shape, n_actions**n_uavs, what, lambda: code)


def _check_integers(
    value: Any, shape: tuple[int, ...], n: int, what: str, meaning: Callable[[], str]
) -> torch.Tensor:
    """Integers of ``shape`` in ``0..n-1``, as an int64 tensor; see ``check_actions``.

    ``meaning`` gives the values' meaning for messages (made only when one is raised).
    """

    def expected() -> str:
        return (
            f"expected {'an integer' if shape == () else 'integers'} in 0..{n - 1} "
            f"{meaning()} of shape {list(shape)}"
        )

    shown: torch.Tensor | np.ndarray
    if isinstance(value, torch.Tensor):
        if value.dtype == torch.bool or value.is_floating_point() or value.is_complex():
            raise ActionError(
                f"{what} is a {value.dtype} tensor {_short(value)}: {expected()}, as an integer "
                "tensor (e.g. torch.long)"
            )
        t = shown = value
    else:
        try:
            arr = None if _holds_bool(value) else np.asarray(value)
        except (ValueError, TypeError):  # ragged lists, objects numpy cannot hold
            arr = None
        if arr is None or arr.dtype.kind not in "iu":
            raise ActionError(f"{what}={_short(value)} is not made of integers: {expected()}")
        shown = arr
        # A uint64 beyond int64 would wrap to a negative move: clip it, still out of range.
        clipped = np.minimum(arr, n) if arr.dtype.kind == "u" else arr
        t = torch.as_tensor(clipped.astype(np.int64))
    if tuple(t.shape) != tuple(shape):
        raise ActionError(f"{what} has shape {list(t.shape)}: {expected()}")
    lo, hi = torch.stack(torch.aminmax(t)).tolist()
    if lo < 0 or hi >= n:
        bad = tuple(torch.nonzero((t < 0) | (t >= n))[0].tolist())
        where = f"[{', '.join(str(i) for i in bad)}]" if bad else ""
        raise ActionError(f"{what}{where} = {int(shown[bad])} is not a move: {expected()}")
    return t.long()


# ---------------------------------------------------------------------- joint actions
def _action_radix(n_uavs: int, n_actions: int, device: torch.device) -> torch.Tensor:
    """``[N]`` place values ``A^(N-1-i)``: UAV 0 is the most significant digit."""
    return n_actions ** torch.arange(n_uavs - 1, -1, -1, device=device)


def joint_actions(moves: torch.Tensor, n_actions: int) -> torch.Tensor:
    """Joint action index ``sum_i a_i * A^(N-1-i)`` of per-UAV moves (eq. 4).

    The numbering of the joint Q-tables and the value-iteration oracle (UAV 0 most
    significant); ``split_joint_actions`` undoes it.

    Args:
        moves: ``[..., N]`` integer moves in ``0..A-1``.
        n_actions: A.

    Returns:
        ``[...]`` int64 joint actions in ``0..A^N-1``.
    """
    radix = _action_radix(moves.shape[-1], n_actions, moves.device)
    return (moves.long() * radix).sum(-1)


def split_joint_actions(joint: torch.Tensor, n_uavs: int, n_actions: int) -> torch.Tensor:
    """Per-UAV moves of joint action indices; undoes ``joint_actions``.

    Args:
        joint: ``[...]`` integer joint actions in ``0..A^N-1``.
        n_uavs: N.
        n_actions: A.

    Returns:
        ``[..., N]`` int64 moves.
    """
    radix = _action_radix(n_uavs, n_actions, joint.device)
    return (joint.long().unsqueeze(-1) // radix) % n_actions


def joint_action_mask(mask: torch.Tensor) -> torch.Tensor:
    """Allowed joint actions from per-UAV masks: a joint action is allowed when every move is.

    Args:
        mask: ``[..., N, A]`` bool per-UAV masks.

    Returns:
        ``[..., A^N]`` bool, indexed as by ``joint_actions`` (an outer product over the UAVs).
    """
    out = mask[..., 0, :]
    for i in range(1, mask.shape[-2]):
        out = (out.unsqueeze(-1) & mask[..., i, :].unsqueeze(-2)).flatten(-2)
    return out


# ---------------------------------------------------------------------- per-copy random streams
def _int64(x: int) -> int:
    """A 64-bit constant as the int64 value with the same bits."""
    return x - 2**64 if x >= 2**63 else x


_GOLDEN = _int64(0x9E3779B97F4A7C15)
_MIX1 = _int64(0xBF58476D1CE4E5B9)
_MIX2 = _int64(0x94D049BB133111EB)
_LOW63 = 2**63 - 1


def mix64(z: torch.Tensor) -> torch.Tensor:
    """The splitmix64 finalizer on int64 tensors: a bijective mix of the 64 bits of each entry.

    Integer ops only, wrapping modulo 2^64, so every device gives the same bits (not a
    cryptographic hash).

    Args:
        z: int64 tensor of any shape.

    Returns:
        int64 tensor of the same shape.
    """
    # (z ^ (z >>> 30)) * MIX1, (z ^ (z >>> 27)) * MIX2, z ^ (z >>> 31), with the logical
    # shift as an arithmetic one whose copied sign bits are cleared; in place on two buffers.
    out = torch.bitwise_right_shift(z, 30)
    out.bitwise_and_((1 << 34) - 1).bitwise_xor_(z).mul_(_MIX1)
    tmp = torch.bitwise_right_shift(out, 27)
    out.bitwise_xor_(tmp.bitwise_and_((1 << 37) - 1)).mul_(_MIX2)
    torch.bitwise_right_shift(out, 31, out=tmp)
    return out.bitwise_xor_(tmp.bitwise_and_((1 << 33) - 1))


def counter_words(
    stream: torch.Tensor, counter: torch.Tensor, lanes: int, first_lane: int = 0
) -> torch.Tensor:
    """Random 64-bit words of a counter-based generator: a pure function of its inputs.

    Word ``l`` of draw ``counter`` of a stream is ``mix64(mix64(stream + counter * c) + l * c)``
    (``c`` the splitmix64 increment): the ``counter``-th splitmix64 output of the stream seeds a
    splitmix64 sequence read at lane ``l``. Nothing is stateful, so a copy's words depend on its
    own stream and counter only, never on the other copies or on B.

    Args:
        stream: ``[R]`` int64 stream keys (``mix64`` of the copy seeds).
        counter: ``[R]`` int64 draws already made by each stream.
        lanes: Words per draw, L.
        first_lane: Index of the first lane returned.

    Returns:
        ``[R, L]`` int64 words.
    """
    base = mix64(stream + counter * _GOLDEN)
    lane = torch.arange(first_lane + 1, first_lane + lanes + 1, device=stream.device) * _GOLDEN
    return mix64(base.unsqueeze(-1) + lane)


def copy_seeds(seed: int, batch_size: int, device: torch.device | str = "cpu") -> torch.Tensor:
    """The seeds of the B per-copy streams of ``NomaSimulator(seed, seeding="per_copy")``.

    Copy 0 takes ``seed`` itself, so a one-copy simulator seeded ``s`` is row 0 of any simulator
    seeded ``s``; copy ``b >= 1`` takes a 63-bit hash of ``(seed, b)``, so copies never share a
    stream and simulators seeded ``s`` and ``s + 1`` share none either (unlike ``seed + b``).
    Copy b of any simulator equals a one-copy simulator seeded ``copy_seeds(seed, B)[b]``.

    Args:
        seed: The simulator's seed, ``0 <= seed < 2^63``.
        batch_size: B.
        device: torch device.

    Returns:
        ``[B]`` int64 seeds in ``0 .. 2^63 - 1``.
    """
    b = torch.arange(batch_size, device=device)
    root = mix64(torch.full((batch_size,), seed, dtype=torch.long, device=device))
    seeds = mix64(root ^ mix64(b * _GOLDEN + _MIX2)) & _LOW63
    seeds[0] = seed
    return seeds


def _uniform_cells(words: torch.Tensor, n_cells: int) -> torch.Tensor:
    """Cells ``0..G-1`` from int64 words (the modulo bias, G / 2^63, is negligible)."""
    return (words & _LOW63) % n_cells


# presence_thresholds lives with the user models (deepnoma.scenario.base), imported above.


def bernoulli_words(
    thresholds: torch.Tensor, rows: int, generator: torch.Generator
) -> torch.Tensor:
    """``[rows, C]`` bool draws, True with the probabilities encoded by ``presence_thresholds``.

    One 64-bit random word gives two 32-bit uniforms: half the generator calls of ``rand``.
    ``thresholds`` is ``[C]`` (the same for every row) or ``[rows, C]``.
    """
    c = thresholds.shape[-1]
    n = rows * c
    words = torch.randint(
        -(2**63), 2**63 - 1, ((n + 1) // 2,), generator=generator, device=thresholds.device
    )
    return at_most(words.view(torch.int32)[:n].view(rows, c), thresholds)


def at_most(words: torch.Tensor, thresholds: torch.Tensor) -> torch.Tensor:
    """``words <= thresholds`` (bool, the broadcast shape) of int32 words and thresholds.

    Compared into int32 0/1 and then narrowed to bool: on CPU a comparison that writes bool
    runs element by element, one that writes its inputs' dtype runs vectorized, and the
    narrowing is a vectorized copy (the same flags, in less time).
    """
    shape = torch.broadcast_shapes(words.shape, thresholds.shape)
    flags = torch.empty(shape, dtype=torch.int32, device=words.device)
    return torch.le(words, thresholds, out=flags).to(torch.bool)


def resolve_scenario(scenario: ScenarioConfig | str) -> ScenarioConfig:
    """A scenario given as a config or as a preset name (``deepnoma/configs/<name>.yaml``)."""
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

    Seeding: the simulator draws the users of every slot and the random start cells from its own
    random state, in one of two layouts.

    * ``"shared"`` (the default): one ``torch.Generator`` serves all B copies in turn, so what a
      copy draws depends on B (and on which rows reset together): row 0 of a B = 8 simulator is
      not a B = 1 simulator with the same seed. Runs are reproducible per ``(seed, B)``; it is
      the cheapest layout (one generator call per slot).
    * ``"per_copy"``: copy b has its own counter-based stream, seeded ``copy_seeds[b]``
      (``copy_seeds(seed, B)``: copy 0 the seed itself, the others a hash of ``(seed, b)``), and
      each of its draws is a stateless hash (``counter_words``) of that seed, its own draw
      counter and the cell. Copy b of any simulator therefore equals a B = 1 simulator seeded
      ``copy_seeds[b]``, bit for bit, users and random starts alike, whatever B; the hash uses
      integer ops only, so its bits do not depend on the device. It costs a few dozen
      elementwise integer ops per slot instead of one generator call.

    Under ``"shared"``, ``set_block_seeds`` splits the copies into K equal blocks of rows, each
    served by its own generator: block k then draws exactly what a simulator of B / K copies
    seeded with the k-th seed draws (``deepnoma.training.stacked`` trains K seeds of the
    default layout so, each bit-identical to its run alone).

    Both layouts put their whole random state in ``get_state``, so a restored simulator goes on
    bit for bit.

    Parts: the user model (``scenario.users``, its batched ``UserPart`` in ``users_part``) gives
    the candidate cells and each slot's presence probabilities; the channel model
    (``scenario.channel``) the mean gain of a distance. Beyond the users, a slot may draw more
    random words per copy from the same stream (the user model's, e.g. waypoints, and the
    fading of every (UAV, user) pair: ``extra_words``); the paper's scenario draws none, so its
    streams are what they always were. Moving users' state is in ``get_state`` too. Without
    fading and with a mean gain that falls with distance, rewards take the integer-key path
    (``physics.evaluate``); otherwise the float-gain path (``physics.evaluate_gains``).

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
        if seeding not in SEEDINGS:
            raise ConfigError(
                f"seeding={seeding!r} is not a seeding layout: use 'shared' (one stream for all "
                "copies, the default) or 'per_copy' (one stream per copy)"
            )
        self.seeding: Seeding = seeding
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
        scale = torch.tensor([self.nx, self.ny], device=dev, dtype=torch.float32)
        # Cell (1, 1) maps to 0 and (Nx, Ny) to 1 (a 1-wide axis maps to 0).
        self.normalized_cells = (self.cells - 1).float() / (scale - 1).clamp(min=1)

        # The user model's batched part: candidate cells, per-slot probabilities, its state.
        self.users_part: UserPart = scenario.users.build(self.nx, self.ny, batch_size, dev)
        candidate = self.users_part.candidate_index
        self.user_index = candidate
        self.user_cells = self.cells[candidate]
        pmap = scenario.probability_map(torch.float64).reshape(-1).to(dev)
        self.user_prob = pmap[candidate].to(dtype)  # slot 0's, for dynamic user models
        self._user_threshold = presence_thresholds(pmap[candidate])
        # The one-hot agent-id part of every observation, made once.
        self._agent_ids = torch.eye(self.n_uavs, device=dev)
        # Association keys of every (UAV slot n, cell g) against every candidate user cell, laid
        # out [N * G, C] so one index_select per step gathers all UAVs' keys ([N, B, C]).
        d2 = physics.squared_cell_distance(self.cells, self.user_cells)  # [G, C]
        keys = physics.association_keys(d2.unsqueeze(-2).expand(-1, self.n_uavs, -1))
        self._key_table = keys.transpose(0, 1).reshape(self.n_uavs * self.n_cells, -1).contiguous()
        self._key_offset = torch.arange(self.n_uavs, device=dev) * self.n_cells
        max_d2 = (self.nx - 1) ** 2 + (self.ny - 1) ** 2
        self.gain_lut = physics.gain_lut(max_d2, self.params, dtype).to(dev)
        # The key/LUT path computes eq. (9) exactly when the mean gain falls strictly with
        # distance and there is no fading; otherwise the general path on float gains.
        self.fading = self.params.fading
        self.monotone = physics.gain_falls_with_distance(self.params, max_d2)
        self.general_gains = self.fading != "none" or not self.monotone
        self._mean_gain_table = (
            self.gain_lut[d2 + 1] if self.general_gains else None
        )  # [G, C] mean gain of every (UAV cell, user cell)
        # Random words per copy and slot for the fading of every (UAV, user): Rician two.
        self._fading_lanes = {"none": 0, "rayleigh": 1, "rician": 2}[self.fading]
        self._fading_words = self.n_uavs * candidate.shape[0] * self._fading_lanes

        self.joint_fits = self.n_cells**self.n_uavs <= _MAX_JOINT
        self._joint_radix = (
            torch.tensor(
                [self.n_cells ** (self.n_uavs - 1 - i) for i in range(self.n_uavs)], device=dev
            )
            if self.joint_fits
            else None
        )
        # Eq. (9)'s serving UAV and gain of every user cell for every placement, made at the
        # first step of a large batch (``_association_tables``): one gather per slot then.
        self._placed: tuple[torch.Tensor, torch.Tensor] | None = None
        self._tabulate = (
            not self.general_gains
            and self.joint_fits
            and batch_size >= _TABLE_MIN_BATCH
            and self.n_cells**self.n_uavs * candidate.shape[0] <= _TABLE_MAX_ENTRIES
        )
        # Every UAV's observation is a function of the joint state too: for a large batch and
        # few enough joint states, one gather per slot from a table of them all
        # (``_observed``, made by ``agent_observations`` at first use) replaces the per-cell
        # gathers and copies.
        self._observed: torch.Tensor | None = None
        self._tabulate_observations = (
            self.joint_fits
            and batch_size >= _TABLE_MIN_BATCH
            and self.n_cells**self.n_uavs * self.n_uavs * self.observation_dim <= _TABLE_MAX_ENTRIES
        )
        # The joint index of the current cells, made once per slot for all who ask
        # (``joint_index``): (cells tensor, its version counter, joint index).
        self._joint: tuple[torch.Tensor, int, torch.Tensor] | None = None
        # A slot's physics from the association on: physics' own functions, or their
        # torch.compile'd versions (compile_physics).
        self._served: Callable[..., physics.RewardBreakdown] = physics.evaluate_served
        self._gains: Callable[..., physics.RewardBreakdown] = physics.evaluate_gains
        self.compiled: list[TimedCompile] = []
        self.start_index: torch.Tensor | None = None
        self.set_start_cells(start_cells if start_cells is not None else scenario.start)

        self.generator = torch.Generator(device=dev)
        # Shared seeding in K blocks of rows (set_block_seeds): one generator per block.
        self.block_generators: list[torch.Generator] | None = None
        self.copy_seeds: torch.Tensor | None = None  # [B] int64, per_copy only
        self._stream: torch.Tensor | None = None  # [B] mix64(copy_seeds), per_copy only
        self._draws: torch.Tensor | None = None  # [B] int64 draws made by each copy, per_copy
        self.seed(0 if seed is None else seed)
        self.index = torch.zeros(batch_size, self.n_uavs, dtype=torch.long, device=dev)
        self._slot_bound: int | None = None  # at least every copy's slot (None: unknown)
        self.slot = torch.zeros(batch_size, dtype=torch.long, device=dev)
        self.replay: torch.Tensor | None = None
        self.replay_probability: torch.Tensor | None = None  # [T + 1, B, C] float64, replay
        self.reset()

    # ------------------------------------------------------------------ slots
    @property
    def slot(self) -> torch.Tensor:
        """``[B]`` int64 slots played in every copy's episode (``episode_length``: ended)."""
        return self._slot

    @slot.setter
    def slot(self, value: torch.Tensor) -> None:
        self._slot = value
        self._slot_bound = None  # set from outside: read it when it matters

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
    def seed(self, seed: int) -> None:
        """Reseed the simulator's random state (per copy: new copy seeds, counters at zero).

        Shared blocks (``set_block_seeds``) end: every copy draws from the one generator again.

        Raises:
            ConfigError: If the seed breaks the seed rule of every face (``check_seed``: a
                whole number in ``0 .. 2^63 - 1``).
        """
        seed = check_seed(seed, "NomaSimulator.seed")
        if seed is None:
            raise ConfigError("NomaSimulator.seed: seed=None is not a seed: give a whole number")
        self.generator.manual_seed(seed)
        self.block_generators = None
        if self.seeding == "per_copy":
            self.copy_seeds = copy_seeds(seed, self.batch_size, self.device)
            self._stream = mix64(self.copy_seeds)
            self._draws = torch.zeros(self.batch_size, dtype=torch.long, device=self.device)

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
        if self.seeding != "per_copy":
            raise ConfigError("per-copy seeds need seeding='per_copy' (train.env_seeding=per_copy)")
        seeds = torch.as_tensor(seeds, dtype=torch.long, device=self.device)
        if seeds.shape != (self.batch_size,):
            raise ValueError(f"seeds must be [{self.batch_size}], got {list(seeds.shape)}")
        if bool((seeds < 0).any()):
            raise ValueError("copy seeds must be in 0..2^63-1")
        self.copy_seeds = seeds.clone()
        self._stream = mix64(self.copy_seeds)
        self._draws = torch.zeros(self.batch_size, dtype=torch.long, device=self.device)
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
        if self.seeding != "shared":
            raise ConfigError("block seeds are for seeding='shared'; per copy, use set_copy_seeds")
        k = len(seeds)
        if k < 1 or self.batch_size % k:
            raise ValueError(f"{k} blocks do not divide {self.batch_size} copies")
        generators = []
        for seed in seeds:
            generator = torch.Generator(device=self.device)
            generator.manual_seed(int(seed))
            generators.append(generator)
        self.block_generators = generators
        self.reset()

    def _streams(self) -> list[tuple[torch.Generator, slice]]:
        """The shared layout's generators and the rows each serves, in row order."""
        if self.block_generators is None:
            return [(self.generator, slice(0, self.batch_size))]
        b = self.batch_size // len(self.block_generators)
        return [(g, slice(k * b, (k + 1) * b)) for k, g in enumerate(self.block_generators)]

    def get_state(self) -> dict[str, Any]:
        """Everything needed to continue bit-identically: cells, slots, random state, replay."""
        state = {
            "index": self.index.clone(),
            "slot": self.slot.clone(),
            "generator": self.generator.get_state(),
            "replay": None if self.replay is None else self.replay.clone(),
            "seeding": self.seeding,
        }
        if self.block_generators is not None:
            state["block_generators"] = [g.get_state() for g in self.block_generators]
        users = self.users_part.get_state()
        if users:  # only dynamic user models have a state; static states stay as they were
            state["users"] = users
        if self.replay_probability is not None:
            state["replay_probability"] = self.replay_probability.clone()
        if self.copy_seeds is not None and self._draws is not None:
            state["copy_seeds"] = self.copy_seeds.clone()
            state["draws"] = self._draws.clone()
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
        saved = state.get("seeding", "shared")  # states saved before the option existed
        if saved != self.seeding:
            raise CheckpointError(
                f"the simulator state was saved with seeding={saved!r}, this simulator uses "
                f"seeding={self.seeding!r}: build it with seeding={saved!r} to restore it"
            )
        self.index = index.clone()
        self.slot = state["slot"].to(self.device).clone()
        self.generator.set_state(state["generator"])
        blocks = state.get("block_generators")
        if blocks is None:
            self.block_generators = None
        else:
            if self.batch_size % len(blocks):
                raise ValueError(f"{len(blocks)} blocks do not divide {self.batch_size} copies")
            self.block_generators = []
            for saved_block in blocks:
                generator = torch.Generator(device=self.device)
                generator.set_state(saved_block)
                self.block_generators.append(generator)
        if self.seeding == "per_copy":
            self.copy_seeds = state["copy_seeds"].to(self.device).clone()
            self._stream = mix64(self.copy_seeds)
            self._draws = state["draws"].to(self.device).clone()
        replay = state.get("replay")
        self.replay = None if replay is None else replay.to(self.device).clone()
        if "users" in state:
            self.users_part.set_state(state["users"])
        prob = state.get("replay_probability")
        self.replay_probability = None if prob is None else prob.to(self.device).clone()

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
        self.replay_probability = None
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
        if probability is not None:
            prob = probability.to(device=self.device, dtype=torch.float64)
            if prob.dim() == 2:
                prob = prob.unsqueeze(1).expand(-1, self.batch_size, -1)
            if prob.shape != (draws.shape[0] + 1, self.batch_size, c):
                raise ValueError(
                    f"replayed probabilities must be [{draws.shape[0] + 1}, {c}] or "
                    f"[{draws.shape[0] + 1}, {self.batch_size}, {c}] (one slot more than the "
                    f"draws), got {list(probability.shape)}"
                )
            self.replay_probability = prob.contiguous()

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
                nearest, gain = self._association(self.index)
                self._served(nearest, gain, nobody, self.index, self.params, torch.int8)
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
        elif self.seeding == "per_copy":
            start = self._random_distinct_per_copy(torch.nonzero(rows).squeeze(-1))
        elif self.block_generators is None:
            start = self._random_distinct(n_rows, self.generator)
        else:  # each block's rows from its own generator, as its own simulator draws them
            start = torch.cat(
                [self._random_distinct(int(rows[r].sum()), g) for g, r in self._streams()]
            )
        # New tensors, not in-place writes: the previous step's outputs still hold the old ones
        # (a collector keeps them as the "next" observation of the truncated step).
        index, slot = self.index.clone(), self._slot.clone()
        index[rows] = start
        slot[rows] = 0
        self.index, self._slot = index, slot
        if n_rows == self.batch_size:
            self._slot_bound = 0  # else the bound still holds
        self.users_part.reset(rows)

    def _random_distinct(self, n_rows: int, g: torch.Generator) -> torch.Tensor:
        """``[n_rows, N]`` uniformly random distinct cells, from the generator ``g``."""
        n, dev = self.n_uavs, self.device
        if n_rows == 0:  # a block none of whose rows resets draws nothing
            return torch.empty(0, n, dtype=torch.long, device=dev)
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

    def _random_distinct_per_copy(self, rows: torch.Tensor) -> torch.Tensor:
        """``[R, N]`` random distinct cells of copies ``rows`` (``[R]`` int64), uniformly.

        Each row makes one draw of its own stream, whatever the other rows do.
        """
        assert self._stream is not None and self._draws is not None
        n, g = self.n_uavs, self.n_cells
        stream, count = self._stream[rows], self._draws[rows]
        draws = self._draws.clone()
        draws[rows] += 1
        self._draws = draws
        if 4 * n * n > g:
            # A random permutation's first N cells (64-bit keys: ties are negligible, and a
            # stable sort settles them the same way for any B).
            keys = counter_words(stream, count, g)
            return torch.sort(keys, dim=-1, stable=True).indices[:, :n]
        # Rejection as in the shared layout, but a row's k-th attempt reads lanes k*N..k*N+N-1
        # of its own draw, so its result does not depend on which other rows redraw.
        cells = _uniform_cells(counter_words(stream, count, n), g)
        attempt = 1
        while True:
            bad = physics.shared_cells(cells).any(-1)
            if not bad.any():
                return cells
            words = counter_words(stream[bad], count[bad], n, first_lane=attempt * n)
            cells[bad] = _uniform_cells(words, g)
            attempt += 1

    def _per_cell(self, table: torch.Tensor) -> torch.Tensor:
        """Rows of a per-cell ``[G, ...]`` table for every UAV: ``[B, N, ...]``."""
        rows = table.index_select(0, self.index.reshape(-1))
        return rows.view(self.batch_size, self.n_uavs, *table.shape[1:])

    def action_mask(self) -> torch.Tensor:
        """``[B, N, A]`` bool: the moves that stay on the grid from each UAV's cell."""
        return self._per_cell(self.allowed)

    def presence_probability(self) -> torch.Tensor:
        """``[B, C]`` float64 presence probability of the coming slot of every copy.

        Under replay with probabilities (``replay_users``), those of the replayed sequence.
        """
        if self.replay_probability is not None:
            last = self.replay_probability.shape[0] - 1
            rows = torch.arange(self.batch_size, device=self.device)
            return self.replay_probability[self.slot.clamp(max=last), rows]
        return self.users_part.probability(self.slot).to(torch.float64)

    def demand_map(self, users: torch.Tensor | None, kind: str) -> torch.Tensor:
        """``[B, Nx, Ny]`` float32 demand map on the grid, ``[b, x-1, y-1]`` for cell (x, y).

        Args:
            users: ``[B, C]`` bool users of the slot just played (None right after a reset:
                no users yet).
            kind: ``"presence"`` (those users, 0/1) or ``"probability"`` (the presence
                probability of the coming slot, ``presence_probability``).
        """
        b = self.batch_size
        grid = torch.zeros(b, self.n_cells, dtype=torch.float32, device=self.device)
        if kind == "probability":
            values = self.presence_probability().to(torch.float32)
        elif users is None:
            return grid.view(b, self.nx, self.ny)
        else:
            values = users.to(torch.float32)
        grid[:, self.user_index] = values
        return grid.view(b, self.nx, self.ny)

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
        return self.users_part.n_words + self._fading_words

    def _draw_slot(self, active: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor | None]:
        """The users of the coming slot and the slot's other random words.

        Returns:
            ``users [B, C]`` bool and ``words [B, extra_words]`` int64 (None when there are
            none: the paper's scenario draws exactly what it always drew).
        """
        extra = self.extra_words
        if self.replay is not None and not extra:
            return self._replayed(active), None  # no random state moves, as always
        part = self.users_part
        thresholds = self._user_threshold if part.static else part.thresholds(self.slot)
        c = self.user_index.shape[0]
        if self._stream is not None and self._draws is not None:
            # Per copy: lanes 0..C-1 of the copy's draw are its users, the next ones the rest,
            # so a copy's words depend on its own stream and counter only. Under replay the
            # draw still counts (its user lanes unused), since the other words were taken.
            words = counter_words(self._stream, self._draws, c + extra)
            self._draws = self._draws + (1 if active is None else active.long())
            users = (words[:, :c] >> 32) <= thresholds
            rest = words[:, c:] if extra else None
        else:
            streams = self._streams()
            if len(streams) > 1 and (streams[0][1].stop * c) % 2 == 0:
                users, rest = self._draw_blocks(thresholds, streams, extra)
            else:
                drawn = [self._draw_shared(thresholds, g, rows, extra) for g, rows in streams]
                if len(drawn) == 1:
                    users, rest = drawn[0]
                else:  # blocks: each drew its rows as its own simulator would
                    users = None if self.replay is not None else torch.cat([u for u, _ in drawn])
                    rest = torch.cat([w for _, w in drawn]) if extra else None
        if self.replay is not None:
            users = self._replayed(active)
        elif not part.static:
            support = part.support(self.slot)
            if support is not None:  # probability 0 there, below what a threshold can say
                users = users & support
        assert users is not None
        return users, rest

    def _draw_shared(
        self, thresholds: torch.Tensor, g: torch.Generator, rows: slice, extra: int
    ) -> tuple[torch.Tensor | None, torch.Tensor | None]:
        """One shared stream's draws for its ``rows``: users (None under replay), then words."""
        n = rows.stop - rows.start
        if self.replay is not None:
            users = None
        else:
            own = thresholds if thresholds.dim() == 1 else thresholds[rows]
            users = bernoulli_words(own, n, g)
        rest = (
            torch.randint(-(2**63), 2**63 - 1, (n, extra), generator=g, device=self.device)
            if extra
            else None
        )
        return users, rest

    def _draw_blocks(
        self, thresholds: torch.Tensor, streams: list[tuple[torch.Generator, slice]], extra: int
    ) -> tuple[torch.Tensor | None, torch.Tensor | None]:
        """``_draw_shared`` of every block, each block's words drawn into its part of one buffer.

        The same words from each block's generator, in the same order (its users', then its
        other words): ``randint`` is ``random_`` on a new tensor, so ``random_`` on a block's
        slice draws what ``randint`` gives. The users of all blocks are then one comparison
        instead of one per block, and nothing is concatenated. For blocks of an even number
        of user lanes (rows x C), whose words hold their users' 32-bit halves exactly.
        """
        b, c = self.batch_size, self.user_index.shape[0]
        lo, hi = -(2**63), 2**63 - 1
        words = None
        if self.replay is None:
            words = torch.empty(b * c // 2, dtype=torch.long, device=self.device)
        rest = torch.empty(b, extra, dtype=torch.long, device=self.device) if extra else None
        for g, rows in streams:
            if words is not None:
                words[rows.start * c // 2 : rows.stop * c // 2].random_(lo, hi, generator=g)
            if rest is not None:
                rest[rows].random_(lo, hi, generator=g)
        users = None if words is None else at_most(words.view(torch.int32).view(b, c), thresholds)
        return users, rest

    def _replayed(self, active: torch.Tensor | None) -> torch.Tensor:
        """``[B, C]`` users of the coming slot from the replayed draws."""
        assert self.replay is not None
        slot = self.slot if active is None else torch.where(active, self.slot, 0)
        if (slot >= self.replay.shape[0]).any():
            raise RuntimeError("replayed user draws exhausted: give at least episode_length slots")
        rows = torch.arange(self.batch_size, device=self.device)
        return self.replay[slot, rows]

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
        action = check_actions(action, tuple(self.index.shape), self.n_actions, what)
        action = action.to(self.device)
        flat = self.index * self.n_actions + action
        # 1-D gathers by index_select: the values of indexing, faster on CPU.
        invalid = self._masked_flat.index_select(0, flat.view(-1)).view(flat.shape)
        if active is not None:
            active = active.to(device=self.device, dtype=torch.bool).reshape(self.batch_size)
            invalid = invalid & active.unsqueeze(-1)
        if self.strict and invalid.any():
            row, uav = (int(v) for v in torch.nonzero(invalid)[0])
            x, y = (int(v) for v in self.cells[self.index[row, uav]])
            raise ActionError(
                f"{what}: masked move in strict mode: batch row {row}, UAV {uav} at cell ({x}, "
                f"{y}) chose action {int(action[row, uav])} "
                f"({G.ACTION_NAMES[int(action[row, uav])]}), which leaves the grid; choose a "
                "move allowed by the action mask, or build the env with strict=False to leave "
                "the UAV in place"
            )
        users, words = self._draw_slot(active)
        moved = self._next_flat.index_select(0, flat.view(-1)).view(flat.shape)
        if active is None:
            self.index = moved
            self._slot = self._slot + 1
        else:
            self.index = torch.where(active.unsqueeze(-1), moved, self.index)
            self._slot = self._slot + active.long()
        if self._slot_bound is not None:
            self._slot_bound += 1
        if self.general_gains:
            outcome = self._evaluate_general(users, words)
        else:
            nearest, gain = self._association(self.index)
            outcome = self._served(nearest, gain, users, self.index, self.params, torch.int8)
        part = self.users_part
        if not part.static:
            part.advance(None if words is None else words[:, : part.n_words], active)
        return SlotOutcome(outcome, users, invalid, self.slot >= self.episode_length)

    def gains_at(self, index: torch.Tensor, words: torch.Tensor | None = None) -> torch.Tensor:
        """Gains of UAVs at ``index`` (``[B, N]``) to every candidate user: ``[B, N, C]``.

        The mean gains of the channel model, times the fading powers drawn from ``words``
        (``[B, >= N * C * lanes]`` int64, the slot's fading words) when there is fading.
        """
        assert self._mean_gain_table is not None
        b, n = index.shape
        mean = self._mean_gain_table.index_select(0, index.reshape(-1)).view(b, n, -1)
        if words is None or not self._fading_lanes:
            return mean
        c = mean.shape[-1]
        lanes = words[:, : n * c * self._fading_lanes].reshape(b, n, c, self._fading_lanes)
        k = self.params.rician_k or 0.0
        power = physics.fading_power(lanes, self.fading, k, mean.dtype)
        return mean * power

    def _evaluate_general(
        self, users: torch.Tensor, words: torch.Tensor | None
    ) -> physics.RewardBreakdown:
        """The slot's rewards on float gains (fading, or a non-monotone mean gain)."""
        fading_words = None if words is None else words[:, self.users_part.n_words :]
        gains = self.gains_at(self.index, fading_words)
        serving = None
        if self.params.association == "highest_mean_gain" and self.monotone:
            serving = physics.serving_uav(self.keys_at(self.index))
        elif self.params.association == "highest_mean_gain":
            serving = self.gains_at(self.index).argmax(-2)
        return self._gains(gains, users, self.index, self.params, torch.int8, serving)

    def _association(self, index: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``physics.association`` of UAVs at ``index`` ``[B, N]``: ``[B, C]`` each.

        Gathered by joint state from tables of every placement when the simulator keeps them
        (the same function, evaluated ahead), else from the association keys.
        """
        if self._tabulate and self._placed is None:
            self._placed = self._association_tables()
        if self._placed is None:
            return physics.association(self.keys_at(index), self.gain_lut)
        nearest, gain = self._placed
        state = self._joint_of(index)
        return nearest.index_select(0, state), gain.index_select(0, state)

    def _association_tables(self) -> tuple[torch.Tensor, torch.Tensor]:
        """``physics.association`` of every placement: ``[G^N, C]`` int8 UAVs and gains."""
        nearest, gain = physics.association(self.keys_at(self.joint_states()), self.gain_lut)
        small = torch.int8 if self.n_uavs < 128 else nearest.dtype
        return nearest.to(small).contiguous(), gain.contiguous()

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

    def normalized_positions(self) -> torch.Tensor:
        """``[B, N, 2]`` float32 UAV cells mapped to [0, 1] (cell (1, 1) to 0, (Nx, Ny) to 1)."""
        return self._per_cell(self.normalized_cells)

    def global_state(self, own: torch.Tensor | None = None) -> torch.Tensor:
        """``[B, 2N]`` normalized UAV positions ``(x_1, y_1, ..., x_N, y_N)`` in [0, 1].

        Args:
            own: ``normalized_positions()`` of the current cells when already at hand.
        """
        own = self.normalized_positions() if own is None else own
        return own.reshape(self.batch_size, -1)

    def state_of(self, observations: torch.Tensor) -> torch.Tensor:
        """``global_state()`` read off ``agent_observations()`` ``[B, N, 2 + 3N]``: ``[B, 2N]``.

        Every UAV's observation holds all positions in index order, so the state is a copy of
        the first UAV's: the same values without a second gather.
        """
        return observations[:, 0, 2 : 2 + 2 * self.n_uavs].contiguous()

    @property
    def observation_dim(self) -> int:
        """Size of one UAV's observation: own position, all positions, one-hot id."""
        return 2 + 3 * self.n_uavs

    def agent_observations(self, own: torch.Tensor | None = None) -> torch.Tensor:
        """``[B, N, 2 + 3N]`` per-UAV observation in [0, 1].

        Own normalized position (2), every UAV's normalized position in index order (2N) and
        a one-hot agent id (N). Decentralized UAVs know all positions (paper, section III).
        A large batch of a scenario with few joint states gathers them by joint state from a
        table of every state's observations (the same values: copies of the same cells').

        Args:
            own: ``normalized_positions()`` of the current cells when already at hand.
        """
        if own is None and self._tabulate_observations:
            if self._observed is None:
                self._observed = self._observations_of(self.joint_states())
            return self._observed.index_select(0, self.joint_index())
        return self._observations_of(self.index, own)

    def _observations_of(
        self, index: torch.Tensor, own: torch.Tensor | None = None
    ) -> torch.Tensor:
        """``agent_observations`` of UAVs at cells ``index`` ``[R, N]``: ``[R, N, 2 + 3N]``."""
        r, n = index.shape
        if own is None:
            own = self.normalized_cells.index_select(0, index.reshape(-1)).view(r, n, 2)
        # One concatenation writes the whole observation (copies only: the values are those
        # of the gathered cells and the identity).
        everyone = own.reshape(r, 1, 2 * n).expand(r, n, 2 * n)
        return torch.cat((own, everyone, self._agent_ids.expand(r, n, n)), dim=-1)

    def joint_states(self) -> torch.Tensor:
        """Per-UAV flat cells of every joint state: ``[G^N, N]`` int64, row ``s`` for state ``s``.

        Undoes ``joint_index``: ``joint_states()[joint_index()]`` is ``index``.

        Raises:
            ValueError: If ``G^N`` does not fit in int64.
        """
        if self._joint_radix is None:
            raise ValueError(f"{self.n_cells}^{self.n_uavs} joint states do not fit in int64")
        state = torch.arange(self.n_cells**self.n_uavs, device=self.device)
        return (state.unsqueeze(-1) // self._joint_radix) % self.n_cells

    def joint_index(self) -> torch.Tensor:
        """``[B]`` joint tabular state ``sum_i index_i * G^(N-1-i)`` (``G = Nx * Ny``).

        Raises:
            ValueError: If ``G^N`` does not fit in int64 (use per-UAV cells instead).
        """
        return self._joint_of(self.index)

    def _joint_of(self, index: torch.Tensor) -> torch.Tensor:
        """``[...]`` joint index of cells ``index`` ``[..., N]``; the current cells' once a slot.

        The current cells' joint index is kept until the cells change (a new tensor, or an
        in-place write, which moves its version counter), so the step's association, the
        emitted key and the observation table share one computation.

        Raises:
            ValueError: If ``G^N`` does not fit in int64.
        """
        if self._joint_radix is None:
            raise ValueError(f"{self.n_cells}^{self.n_uavs} joint states do not fit in int64")
        cached = self._joint
        if cached is not None and cached[0] is index and cached[1] == index._version:
            return cached[2]
        if self.n_uavs == 2:  # two columns added: the same integers, without a 2-wide sum
            joint = index[..., 0] * self.n_cells + index[..., 1]
        else:
            joint = (index * self._joint_radix).sum(-1)
        if index is self.index:
            self._joint = (index, index._version, joint)
        return joint


def draw_user_sequence(
    scenario: ScenarioConfig,
    n_slots: int,
    batch_size: int | None = None,
    seed: int = 0,
    device: torch.device | str = "cpu",
    with_probability: bool = False,
    probability_rows: int | None = None,
) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
    """A reproducible user-draw sequence for ``NomaSimulator.replay_users``.

    Works for every user model: users never react to the UAVs, so one sequence serves every
    policy (common random numbers). Dynamic models (moving clusters, time-varying presence)
    start from slot 0 of an episode; the candidate cells are ``NomaSimulator.user_cells``.

    Args:
        scenario: The scenario.
        n_slots: Number of slots T.
        batch_size: Copies B; None gives ``[T, C]`` shared by all copies.
        seed: Seed of a dedicated generator.
        device: torch device.
        with_probability: Also return the presence probabilities of slots ``0..T`` (one more
            than the draws: the last is that of the slot after), ``[T + 1, C]`` or
            ``[T + 1, B, C]`` float64, for ``replay_users(draws, probability)``. The draws are
            the same either way.
        probability_rows: With ``batch_size``, keep the probabilities of the first this many
            copies only (``[T + 1, probability_rows, C]``): what one realization needs, without
            the memory of all B (the draws are the same either way).

    Returns:
        ``[T, C]`` or ``[T, B, C]`` bool; with ``with_probability``, the pair.
    """
    keep = None if batch_size is None else (probability_rows or batch_size)
    g = torch.Generator(device=device)
    g.manual_seed(seed)
    if scenario.users.is_static:
        pmap = scenario.probability_map(torch.float64).reshape(-1)
        thresholds = presence_thresholds(pmap[pmap > 0]).to(device)
        draws = bernoulli_words(thresholds, n_slots * (batch_size or 1), g)
        if batch_size is None:
            draws = draws.view(n_slots, -1)
        else:
            draws = draws.view(n_slots, batch_size, -1)
        if not with_probability:
            return draws
        prob = pmap[pmap > 0].to(device)
        shape = draws.shape[1:] if keep is None else (keep, draws.shape[-1])
        return draws, prob.expand(n_slots + 1, *shape).clone()
    # A dynamic user model: its own part steps slot by slot with the sequence's generator,
    # from the configured start of an episode (slot t of the sequence is slot t of one).
    rows = batch_size or 1
    dev = torch.device(device)
    part = scenario.users.build(scenario.grid.nx, scenario.grid.ny, rows, dev)
    slot = torch.zeros(rows, dtype=torch.long, device=dev)
    out, prob = [], []
    for _ in range(n_slots):
        if with_probability:
            prob.append(part.probability(slot)[:keep].to(torch.float64))
        drawn = bernoulli_words(part.thresholds(slot), rows, g)
        support = part.support(slot)
        out.append(drawn if support is None else drawn & support)
        words = (
            torch.randint(-(2**63), 2**63 - 1, (rows, part.n_words), generator=g, device=dev)
            if part.n_words
            else None
        )
        part.advance(words, None)
        slot = slot + 1
    draws = torch.stack(out)
    if not with_probability:
        return draws[:, 0] if batch_size is None else draws
    probs = torch.stack([*prob, part.probability(slot)[:keep].to(torch.float64)])
    return (draws[:, 0], probs[:, 0]) if batch_size is None else (draws, probs)
