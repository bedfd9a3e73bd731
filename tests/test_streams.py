"""The random streams (``deepnoma.envs.streams``): each layout's words, and its state."""

from __future__ import annotations

import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st

from deepnoma.envs.streams import RandomStreams, copy_seeds
from deepnoma.errors import CheckpointError, ConfigError

CPU = torch.device("cpu")


def _slots(streams: RandomStreams, thresholds: torch.Tensor, extra: int, n: int) -> list:
    out = []
    for _ in range(n):
        users, words = streams.draw_slot(thresholds, extra, None, False)
        out.append((users, words))
    return out


@given(st.integers(1, 6), st.integers(0, 2**40), st.integers(1, 5), st.integers(0, 3))
def test_copy_b_of_a_per_copy_layout_is_a_one_copy_layout_seeded_copy_seeds_b(b, seed, c, extra):
    thresholds = torch.linspace(-(2**31), 2**31 - 1, c).to(torch.int32)
    big = RandomStreams("per_copy", b, CPU, seed)
    slots = _slots(big, thresholds, extra, 3)
    starts = big.random_distinct(torch.ones(b, dtype=torch.bool), 2, 9)
    for row in range(b):
        one = RandomStreams("per_copy", 1, CPU, int(copy_seeds(seed, b)[row]))
        for (users, words), (u1, w1) in zip(slots, _slots(one, thresholds, extra, 3), strict=True):
            assert torch.equal(users[row], u1[0])
            assert (words is None and w1 is None) or torch.equal(words[row], w1[0])
        assert torch.equal(
            starts[row], one.random_distinct(torch.ones(1, dtype=torch.bool), 2, 9)[0]
        )


@given(st.integers(1, 3), st.integers(0, 1000), st.sampled_from([1, 2, 3]))
def test_block_k_draws_what_a_shared_layout_of_its_rows_seeded_seeds_k_draws(k, seed, c):
    rows = 4
    thresholds = torch.tensor([0, 2**30, -(2**30)], dtype=torch.int32)[:c]
    blocks = RandomStreams("shared", k * rows, CPU, seed)
    blocks.set_block_seeds([seed + 10 * j for j in range(k)])
    slots = _slots(blocks, thresholds, 2, 3)
    for j in range(k):
        alone = RandomStreams("shared", rows, CPU, seed + 10 * j)
        part = slice(j * rows, (j + 1) * rows)
        for (users, words), (u1, w1) in zip(slots, _slots(alone, thresholds, 2, 3), strict=True):
            assert torch.equal(users[part], u1) and torch.equal(words[part], w1)


@pytest.mark.parametrize("layout", ["shared", "blocks", "per_copy"])
def test_a_restored_state_goes_on_bit_for_bit(layout):
    seeding = "per_copy" if layout == "per_copy" else "shared"
    thresholds = torch.tensor([5, -7, 2**30], dtype=torch.int32)
    first = RandomStreams(seeding, 4, CPU, 3)
    if layout == "blocks":
        first.set_block_seeds([1, 2])
    _slots(first, thresholds, 1, 2)
    state = first.get_state()
    second = RandomStreams(seeding, 4, CPU, 99)
    second.set_state(state)
    for (u, w), (u2, w2) in zip(
        _slots(first, thresholds, 1, 3), _slots(second, thresholds, 1, 3), strict=True
    ):
        assert torch.equal(u, u2) and torch.equal(w, w2)
    other = RandomStreams("shared" if seeding == "per_copy" else "per_copy", 4, CPU, 0)
    with pytest.raises(CheckpointError, match=f"seeding={seeding!r}"):
        other.set_state(state)


def test_layouts_refuse_what_they_cannot_do():
    with pytest.raises(ConfigError, match="is not a seeding layout"):
        RandomStreams("blocks", 2, CPU)  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match=r"0\.\.2\^63-1"):
        RandomStreams("per_copy", 2, CPU, -1)
    with pytest.raises(ConfigError, match="seeding='shared'"):
        RandomStreams("per_copy", 2, CPU).set_block_seeds([1, 2])
    with pytest.raises(ConfigError, match="seeding='per_copy'"):
        RandomStreams("shared", 2, CPU).set_copy_seeds(torch.tensor([1, 2]))
    with pytest.raises(ValueError, match="do not divide"):
        RandomStreams("shared", 3, CPU).set_block_seeds([1, 2])
