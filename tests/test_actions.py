"""The joint numbering (``deepnoma.actions``): one numbering of joint actions and joint states."""

from __future__ import annotations

import itertools

import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st

from deepnoma import actions as J
from deepnoma import grid as G


@given(st.integers(1, 5), st.integers(2, 9), st.integers(0, 2**31), st.integers(1, 30))
def test_digits_number_and_unnumber_with_the_first_digit_most_significant(n, base, seed, rows):
    g = torch.Generator().manual_seed(seed)
    digits = torch.randint(base, (rows, n), generator=g)
    number = J.from_digits(digits, base)
    expected = sum(digits[:, i] * base ** (n - 1 - i) for i in range(n))
    assert number.dtype == torch.int64 and torch.equal(number, expected)
    assert torch.equal(J.to_digits(number, n, base), digits)
    # The two-digit shortcut is the general sum: the same integers from int32 digits too.
    assert torch.equal(J.from_digits(digits.int(), base), number)


@given(st.integers(1, 4), st.integers(1, 5), st.integers(0, 2**31))
def test_split_joint_actions_undoes_joint_actions_by_table_and_by_division(n, a, seed):
    g = torch.Generator().manual_seed(seed)
    moves = torch.randint(a, (7, 3, n), generator=g)
    joint = J.joint_actions(moves, a)
    assert joint.shape == (7, 3) and int(joint.max()) < a**n
    assert torch.equal(J.split_joint_actions(joint, n, a), moves)
    assert torch.equal(J.split_joint_actions(joint.int(), n, a), moves)
    assert torch.equal(J.to_digits(joint, n, a), moves)  # what the table holds


def test_a_split_of_more_joint_actions_than_the_table_holds_divides():
    n, a = 9, 5  # 5^9 joint actions, above the 2^16 of the lookup table
    assert a**n > J._SPLIT_TABLE_MAX
    joint = torch.tensor([0, 1, a**n - 1, 123456])
    moves = J.split_joint_actions(joint, n, a)
    assert torch.equal(J.joint_actions(moves, a), joint)
    assert moves[2].tolist() == [a - 1] * n


@given(st.integers(1, 3), st.integers(2, 4), st.integers(0, 2**31))
def test_the_joint_mask_is_the_outer_product_of_the_moves_in_the_joint_order(n, a, seed):
    g = torch.Generator().manual_seed(seed)
    mask = torch.rand(5, n, a, generator=g) < 0.6
    joint = J.joint_action_mask(mask)
    assert joint.shape == (5, a**n)
    for moves in itertools.product(range(a), repeat=n):
        k = int(J.joint_actions(torch.tensor(moves), a))
        expected = torch.stack([mask[:, i, m] for i, m in enumerate(moves)]).all(0)
        assert torch.equal(joint[:, k], expected)


@given(st.integers(1, 3), st.integers(1, 4), st.integers(1, 3), st.booleans())
def test_the_joint_state_mask_is_the_joint_mask_of_every_joint_state(n, nx, ny, hover):
    a = 5 if hover else 4
    _, allowed = G.move_tables(nx, ny, a, torch.device("cpu"))
    allowed = allowed.reshape(nx * ny, a)
    states = J.joint_states(nx * ny, n)
    assert torch.equal(J.joint_index(states, nx * ny), torch.arange((nx * ny) ** n))
    by_state = J.joint_state_mask(allowed, n)
    assert torch.equal(by_state, J.joint_action_mask(allowed[states]))


def test_joint_states_beyond_int64_are_refused():
    assert J.joint_fits(2**31, 2) and not J.joint_fits(2**32, 2)
    with pytest.raises(ValueError, match="do not fit in int64"):
        J.joint_states(2**32, 2)
