"""The simulator's random streams: where each copy's random words come from, in one of the layouts.

Three layouts of the random state of ``B`` copies (``RandomStreams`` owns the layout, its seeds
and its ``get_state``/``set_state``):

* ``"shared"`` (the default): one ``torch.Generator`` serves all B copies in turn, so what a copy
  draws depends on B (and on which rows reset together). The cheapest layout (one generator call
  per slot); runs are reproducible per ``(seed, B)``.
* **blocks of rows** (``set_block_seeds``, under ``"shared"``): the copies split into K equal
  blocks, each served by its own generator, so block k draws exactly what a simulator of B / K
  copies seeded with the k-th seed draws (``deepnoma.training.stacked`` trains K seeds so).
* ``"per_copy"``: copy b has its own counter-based stream seeded ``copy_seeds[b]``
  (``copy_seeds``): each draw is a stateless hash (``counter_words``) of that seed, the copy's
  own draw counter and the lane, so copy b of any simulator equals a one-copy simulator seeded
  ``copy_seeds[b]``, bit for bit, whatever B. The hash uses integer ops only (``mix64``), so its
  bits do not depend on the device.

The building blocks (``mix64``, ``counter_words``, ``copy_seeds``, ``bernoulli_words``,
``at_most``) are pure functions of their inputs.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Literal

import numpy as np
import torch

from deepnoma import physics
from deepnoma.errors import CheckpointError, ConfigError

__all__ = [
    "SEEDINGS",
    "RandomStreams",
    "Seeding",
    "at_most",
    "bernoulli_words",
    "copy_seeds",
    "counter_words",
    "mix64",
    "random_words",
]

SEEDINGS = ("shared", "per_copy")
"""The random-stream layouts of ``NomaSimulator(seeding=...)``."""

Seeding = Literal["shared", "per_copy"]


def host_view(t: torch.Tensor | None) -> np.ndarray | None:
    """A numpy view sharing the memory of a CPU tensor (None for None or another device).

    What a compiled one-copy step (``deepnoma.envs.one_copy``) reads and writes a simulator's
    state through.
    """
    return None if t is None or t.device.type != "cpu" else t.numpy()


def _int64(x: int) -> int:
    """A 64-bit constant as the int64 value with the same bits."""
    return x - 2**64 if x >= 2**63 else x


_GOLDEN = _int64(0x9E3779B97F4A7C15)
_MIX1 = _int64(0xBF58476D1CE4E5B9)
_MIX2 = _int64(0x94D049BB133111EB)
_LOW63 = 2**63 - 1
_LO, _HI = -(2**63), 2**63 - 1  # the bounds of a full 64-bit random word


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


def random_words(
    rows: int, lanes: int, generator: torch.Generator, device: torch.device | str
) -> torch.Tensor:
    """``[rows, lanes]`` full 64-bit int64 random words from a generator."""
    return torch.randint(_LO, _HI, (rows, lanes), generator=generator, device=device)


def bernoulli_words(
    thresholds: torch.Tensor, rows: int, generator: torch.Generator
) -> torch.Tensor:
    """``[rows, C]`` bool draws, True with the probabilities encoded by ``presence_thresholds``.

    One 64-bit random word gives two 32-bit uniforms: half the generator calls of ``rand``.
    ``thresholds`` is ``[C]`` (the same for every row) or ``[rows, C]``
    (``deepnoma.scenario.base.presence_thresholds``).
    """
    c = thresholds.shape[-1]
    n = rows * c
    words = torch.randint(_LO, _HI, ((n + 1) // 2,), generator=generator, device=thresholds.device)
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


class RandomStreams:
    """The random state of B copies in one layout (module docstring): seeds, draws, state.

    Args:
        seeding: ``"shared"`` or ``"per_copy"``.
        batch_size: B.
        device: torch device.
        seed: The first seed (``seed``).

    Raises:
        ConfigError: If ``seeding`` is unknown or, per copy, the seed is out of range.
    """

    def __init__(
        self, seeding: Seeding, batch_size: int, device: torch.device, seed: int = 0
    ) -> None:
        if seeding not in SEEDINGS:
            raise ConfigError(
                f"seeding={seeding!r} is not a seeding layout: use 'shared' (one stream for all "
                "copies, the default) or 'per_copy' (one stream per copy)"
            )
        self.seeding: Seeding = seeding
        self.batch_size = batch_size
        self.device = device
        self.generator = torch.Generator(device=device)
        # Shared seeding in K blocks of rows (set_block_seeds): one generator per block.
        self.block_generators: list[torch.Generator] | None = None
        self.copy_seeds: torch.Tensor | None = None  # [B] int64, per_copy only
        self._stream: torch.Tensor | None = None  # [B] mix64(copy_seeds), per_copy only
        self._draws: torch.Tensor | None = None  # [B] int64 draws made by each copy, per_copy
        # numpy views of the two on the CPU (host_counters), made at the first ask after they
        # change and dropped where they change (_set_keys and _set_draws, the only places).
        self._host: tuple[np.ndarray, np.ndarray] | None = None
        self.seed(seed)

    @property
    def per_copy(self) -> bool:
        """Whether each copy has its own counter-based stream."""
        return self._stream is not None

    @property
    def draws(self) -> torch.Tensor | None:
        """``[B]`` int64 draws made by each copy's stream (``per_copy`` only, else None)."""
        return self._draws

    @property
    def stream_keys(self) -> torch.Tensor | None:
        """``[B]`` int64 keys of the per-copy streams (``mix64`` of the copy seeds), else None."""
        return self._stream

    @property
    def host_counters(self) -> tuple[np.ndarray, np.ndarray] | None:
        """``(keys [B], draws [B])`` numpy views of ``stream_keys`` and ``draws`` (shared memory).

        None unless per copy on the CPU. A compiled step that draws the streams itself moves
        the draw counts on through this view, in place. Made at the first ask after the
        tensors were assigned, kept until they are assigned again.
        """
        if self._host is None:
            keys, draws = host_view(self._stream), host_view(self._draws)
            self._host = None if keys is None or draws is None else (keys, draws)
        return self._host

    def _set_keys(self, keys: torch.Tensor) -> None:
        self._stream = keys
        self._host = None

    def _set_draws(self, draws: torch.Tensor) -> None:
        self._draws = draws
        self._host = None

    def set_draws(self, draws: torch.Tensor) -> None:
        """Continue each per-copy stream from ``[B]`` draw counts (``per_copy`` only).

        For a caller that drew the streams' next words itself (the compiled one-copy loop,
        ``deepnoma.compiled``), as ``counter_words`` of these keys and counts would.

        Raises:
            ValueError: Under ``seeding="shared"``, or for another shape.
        """
        if self._draws is None:
            raise ValueError("draw counts are the per-copy streams' (seeding='per_copy')")
        draws = torch.as_tensor(draws, dtype=torch.long, device=self.device)
        if draws.shape != self._draws.shape:
            raise ValueError(f"draws must be {list(self._draws.shape)}, got {list(draws.shape)}")
        self._set_draws(draws.clone())

    # ------------------------------------------------------------------ seeds
    def seed(self, seed: int) -> None:
        """Reseed (per copy: new copy seeds, counters at zero); shared blocks end.

        Raises:
            ConfigError: Per copy, if the seed is not in ``0 .. 2^63 - 1``.
        """
        seed = int(seed)
        if self.seeding == "per_copy" and not 0 <= seed <= _LOW63:
            raise ConfigError(
                f"seed={seed} does not fit seeding='per_copy': give a seed in 0..2^63-1"
            )
        self.generator.manual_seed(seed)
        self.block_generators = None
        if self.seeding == "per_copy":
            self._set_copy_seeds(copy_seeds(seed, self.batch_size, self.device))

    def _set_copy_seeds(self, seeds: torch.Tensor) -> None:
        self.copy_seeds = seeds
        self._set_keys(mix64(seeds))
        self._set_draws(torch.zeros(self.batch_size, dtype=torch.long, device=self.device))

    def set_copy_seeds(self, seeds: torch.Tensor) -> None:
        """Give the B per-copy streams these seeds, draw counters at zero (``per_copy`` only).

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
        self._set_copy_seeds(seeds.clone())

    def set_block_seeds(self, seeds: Sequence[int]) -> None:
        """Split the copies into ``len(seeds)`` blocks of rows, each with its own generator.

        Block k (rows ``k B / K .. (k + 1) B / K - 1``) then draws from a generator seeded
        ``seeds[k]``. ``shared`` seeding only.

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

    def shared(self) -> list[tuple[torch.Generator, slice]]:
        """The shared layout's generators and the rows each serves, in row order."""
        if self.block_generators is None:
            return [(self.generator, slice(0, self.batch_size))]
        b = self.batch_size // len(self.block_generators)
        return [(g, slice(k * b, (k + 1) * b)) for k, g in enumerate(self.block_generators)]

    # ------------------------------------------------------------------ state
    def get_state(self) -> dict[str, Any]:
        """The layout's whole random state (``generator``, ``seeding``, and its blocks or seeds)."""
        state: dict[str, Any] = {"generator": self.generator.get_state(), "seeding": self.seeding}
        if self.block_generators is not None:
            state["block_generators"] = [g.get_state() for g in self.block_generators]
        if self.copy_seeds is not None and self._draws is not None:
            state["copy_seeds"] = self.copy_seeds.clone()
            state["draws"] = self._draws.clone()
        return state

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore ``get_state``'s result (the keys of a simulator state it reads).

        Raises:
            CheckpointError: If it was saved with the other seeding layout.
            ValueError: If its blocks do not divide B.
        """
        saved = state.get("seeding", "shared")  # states saved before the option existed
        if saved != self.seeding:
            raise CheckpointError(
                f"the simulator state was saved with seeding={saved!r}, this simulator uses "
                f"seeding={self.seeding!r}: build it with seeding={saved!r} to restore it"
            )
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
            self._set_keys(mix64(self.copy_seeds))
            self._set_draws(state["draws"].to(self.device).clone())

    # ------------------------------------------------------------------ draws
    def draw_slot(
        self,
        thresholds: torch.Tensor,
        extra: int,
        active: torch.Tensor | None,
        replaying: bool,
    ) -> tuple[torch.Tensor | None, torch.Tensor | None]:
        """One slot's words of every copy: the users' draws, then ``extra`` more words each.

        Args:
            thresholds: ``[C]`` or ``[B, C]`` int32 presence thresholds.
            extra: Words per copy besides the users (the user model's, fading's).
            active: ``[B]`` bool rows that take the slot (None: all); per copy, only they
                count a draw.
            replaying: The users are replayed: the shared layout draws none (its other words
                still come from the generator); per copy the draw still counts.

        Returns:
            ``users [B, C]`` bool (None when the shared layout replays) and ``words [B, extra]``
            int64 (None when ``extra`` is 0).
        """
        c = thresholds.shape[-1]
        if self._stream is not None and self._draws is not None:
            # Lanes 0..C-1 of the copy's draw are its users, the next ones the rest, so a copy's
            # words depend on its own stream and counter only.
            words = counter_words(self._stream, self._draws, c + extra)
            self._set_draws(self._draws + (1 if active is None else active.long()))
            users = (words[:, :c] >> 32) <= thresholds
            return users, words[:, c:] if extra else None
        streams = self.shared()
        if len(streams) > 1 and (streams[0][1].stop * c) % 2 == 0:
            return self._draw_blocks(thresholds, streams, extra, replaying)
        drawn = [self._draw_shared(thresholds, g, rows, extra, replaying) for g, rows in streams]
        if len(drawn) == 1:
            return drawn[0]
        # Blocks: each drew its rows as its own simulator would (every block's users unless
        # replaying, its words when extra).
        rest = torch.cat([w for _, w in drawn if w is not None]) if extra else None
        if replaying:
            return None, rest
        return torch.cat([u for u, _ in drawn if u is not None]), rest

    def _draw_shared(
        self,
        thresholds: torch.Tensor,
        g: torch.Generator,
        rows: slice,
        extra: int,
        replaying: bool,
    ) -> tuple[torch.Tensor | None, torch.Tensor | None]:
        """One shared stream's draws for its ``rows``: users (None under replay), then words."""
        n = rows.stop - rows.start
        users = None
        if not replaying:
            own = thresholds if thresholds.dim() == 1 else thresholds[rows]
            users = bernoulli_words(own, n, g)
        rest = random_words(n, extra, g, self.device) if extra else None
        return users, rest

    def _draw_blocks(
        self,
        thresholds: torch.Tensor,
        streams: list[tuple[torch.Generator, slice]],
        extra: int,
        replaying: bool,
    ) -> tuple[torch.Tensor | None, torch.Tensor | None]:
        """``_draw_shared`` of every block, each block's words drawn into its part of one buffer.

        The same words from each block's generator, in the same order (its users', then its
        other words): ``randint`` is ``random_`` on a new tensor, so ``random_`` on a block's
        slice draws what ``randint`` gives. The users of all blocks are then one comparison
        instead of one per block, and nothing is concatenated. For blocks of an even number
        of user lanes (rows x C), whose words hold their users' 32-bit halves exactly.
        """
        b, c = self.batch_size, thresholds.shape[-1]
        words = None
        if not replaying:
            words = torch.empty(b * c // 2, dtype=torch.long, device=self.device)
        rest = torch.empty(b, extra, dtype=torch.long, device=self.device) if extra else None
        for g, rows in streams:
            if words is not None:
                words[rows.start * c // 2 : rows.stop * c // 2].random_(_LO, _HI, generator=g)
            if rest is not None:
                rest[rows].random_(_LO, _HI, generator=g)
        users = None if words is None else at_most(words.view(torch.int32).view(b, c), thresholds)
        return users, rest

    def random_distinct(self, rows: torch.Tensor, n_uavs: int, n_cells: int) -> torch.Tensor:
        """Uniformly random distinct cells of N UAVs for the copies ``rows``: ``[R, N]`` int64.

        Args:
            rows: ``[B]`` bool copies that start anew (R of them).
            n_uavs: N.
            n_cells: G.
        """
        if self.seeding == "per_copy":
            return self._random_distinct_per_copy(torch.nonzero(rows).squeeze(-1), n_uavs, n_cells)
        if self.block_generators is None:
            return self._random_distinct(int(rows.sum()), self.generator, n_uavs, n_cells)
        # Each block's rows from its own generator, as its own simulator draws them.
        return torch.cat(
            [
                self._random_distinct(int(rows[r].sum()), g, n_uavs, n_cells)
                for g, r in self.shared()
            ]
        )

    def _random_distinct(
        self, n_rows: int, g: torch.Generator, n: int, n_cells: int
    ) -> torch.Tensor:
        """``[n_rows, N]`` uniformly random distinct cells, from the generator ``g``."""
        dev = self.device
        if n_rows == 0:  # a block none of whose rows resets draws nothing
            return torch.empty(0, n, dtype=torch.long, device=dev)
        if 4 * n * n > n_cells:
            keys = torch.rand(n_rows, n_cells, generator=g, device=dev)
            return keys.argsort(-1)[:, :n]
        cells = torch.randint(n_cells, (n_rows, n), generator=g, device=dev)
        # Rejection sampling: redraw rows with a repeat until all are distinct (uniform over
        # ordered distinct tuples, and cheap when N^2 << cells).
        while True:
            bad = physics.shared_cells(cells).any(-1)
            if not bad.any():
                return cells
            redraw = torch.randint(n_cells, (int(bad.sum()), n), generator=g, device=dev)
            cells[bad] = redraw

    def _random_distinct_per_copy(self, rows: torch.Tensor, n: int, g: int) -> torch.Tensor:
        """``[R, N]`` random distinct cells of copies ``rows`` (``[R]`` int64), uniformly.

        Each row makes one draw of its own stream, whatever the other rows do.
        """
        assert self._stream is not None and self._draws is not None
        stream, count = self._stream[rows], self._draws[rows]
        draws = self._draws.clone()
        draws[rows] += 1
        self._set_draws(draws)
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
