"""Counter-based random words, compiled: the env's per-copy streams and ``CounterStream``.

The same construction as ``deepnoma.envs.simulator.counter_words``: word ``l`` of draw ``t`` of
a stream keyed ``k`` is ``mix64(mix64(k + t c) + (l + 1) c)`` with ``c`` the splitmix64
increment, in wrapping 64-bit arithmetic (torch's int64 and numba's uint64 give the same bits).
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["GOLDEN", "counter_word", "mix64", "uniform24", "user_word"]

GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_MIX1 = np.uint64(0xBF58476D1CE4E5B9)
_MIX2 = np.uint64(0x94D049BB133111EB)


@njit(cache=True, inline="always")
def mix64(z: np.uint64) -> np.uint64:
    """The splitmix64 finalizer (``deepnoma.envs.simulator.mix64``)."""
    z = (z ^ (z >> np.uint64(30))) * _MIX1
    z = (z ^ (z >> np.uint64(27))) * _MIX2
    return z ^ (z >> np.uint64(31))


@njit(cache=True, inline="always")
def counter_word(key: np.uint64, counter: np.int64, lane: int) -> np.uint64:
    """Word ``lane`` of draw ``counter`` of the stream keyed ``key`` (``counter_words``)."""
    base = mix64(key + np.uint64(counter) * GOLDEN)
    return mix64(base + np.uint64(lane + 1) * GOLDEN)


@njit(cache=True, inline="always")
def uniform24(word: np.uint64) -> np.float32:
    """The float32 uniform ``j / 2^24`` of a word's top 24 bits (``counter_uniforms``)."""
    return np.float32(word >> np.uint64(40)) * np.float32(2.0**-24)


@njit(cache=True, inline="always")
def user_word(word: np.uint64) -> np.int64:
    """A word's signed top 32 bits: what the env compares with a presence threshold."""
    return np.int64(word) >> np.int64(32)
