"""The action rule of every face and the joint numbering of actions and states.

Two jobs, both about what an action or a state *is*, imported by the simulator, every env face,
the learners and the oracles alike (so each exists once):

* **The action rule** (``check_actions``, ``check_joint_actions``): integers of the expected
  shape, each a move in ``0..A-1`` (or a joint action in ``0..A^N-1``); floats, bools and
  complex values are refused in every form, so no face rounds or casts an action.
* **The joint numbering**: N digits ``d_i`` in a base (``A`` for moves, ``G = Nx * Ny`` for
  cells) numbered ``sum_i d_i * base^(N-1-i)``, UAV 0 the most significant digit. Joint actions
  (eq. 4) and joint states (``NomaSimulator.joint_index``) are numbered so, and the joint
  Q-tables, the value-iteration oracle and the Gymnasium face's ``joint_action="discrete"``
  read them so. ``from_digits`` / ``to_digits`` are the numbering; ``joint_actions``,
  ``split_joint_actions``, ``joint_index`` and ``joint_states`` name its two uses;
  ``joint_action_mask`` and ``joint_state_mask`` are the masks in the same order.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import torch

from deepnoma import grid as G
from deepnoma.errors import ActionError

__all__ = [
    "MAX_JOINT",
    "ActionError",
    "check_actions",
    "check_actions_numpy",
    "check_joint_actions",
    "check_move",
    "from_digits",
    "joint_action_mask",
    "joint_actions",
    "joint_fits",
    "joint_index",
    "joint_state_mask",
    "joint_states",
    "plain_moves",
    "split_joint_actions",
    "to_digits",
]

MAX_JOINT = 2**62
"""Most joint states (``G^N``) numbered: a joint index must fit int64 with room for the action
digits (a joint Q-table's flat entry ``state * A^N + action``)."""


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
        lambda: _moves_meaning(n_actions),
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
        return _expected(shape, n, meaning())

    shown: torch.Tensor | np.ndarray
    if isinstance(value, torch.Tensor):
        if value.dtype == torch.bool or value.is_floating_point() or value.is_complex():
            raise ActionError(
                f"{what} is a {value.dtype} tensor {_short(value)}: {expected()}, as an integer "
                "tensor (e.g. torch.long)"
            )
        t = shown = value
    else:
        return torch.from_numpy(_checked_array(value, shape, n, what, expected))
    if tuple(t.shape) != tuple(shape):
        raise ActionError(f"{what} has shape {list(t.shape)}: {expected()}")
    lo, hi = torch.stack(torch.aminmax(t)).tolist()
    if lo < 0 or hi >= n:
        bad = tuple(torch.nonzero((t < 0) | (t >= n))[0].tolist())
        where = f"[{', '.join(str(i) for i in bad)}]" if bad else ""
        raise ActionError(f"{what}{where} = {int(shown[bad])} is not a move: {expected()}")
    return t.long()


def check_actions_numpy(
    value: Any, shape: tuple[int, ...], n_actions: int, what: str
) -> np.ndarray:
    """``check_actions`` for a value that is not a tensor, as an int64 numpy array.

    The same rule and the same messages, without a tensor: what a one-copy face whose step is
    compiled (``deepnoma.envs.one_copy``) hands its step.
    """
    return _checked_array(
        value,
        shape,
        n_actions,
        what,
        lambda: _expected(shape, n_actions, _moves_meaning(n_actions)),
    )


def check_move(value: Any, n_actions: int, what: str) -> int:
    """``check_actions`` of one agent's move (shape ``()``), as an int.

    An integer in range (Python's or numpy's, not a bool), what a per-agent face is handed at
    every step, is taken as it is without making an array; anything else goes through
    ``check_actions_numpy``, with its messages.
    """
    if _plain((value,), n_actions):
        return int(value)
    return int(check_actions_numpy(value, (), n_actions, what))


def plain_moves(values: Sequence[Any], n_actions: int) -> np.ndarray | None:
    """``[K]`` int64 moves when every value is a plain integer in range, else None.

    The accepting case of ``check_move`` for K agents' moves at once (a Python or numpy
    integer, not a bool, in ``0..A-1``): what a per-agent face is handed at every step. On
    None the caller checks each value with ``check_move``, whose message names the agent.
    """
    if _plain(values, n_actions):
        return np.array(values, dtype=np.int64)
    return None


# Python's and numpy's integer scalars (bool, an int subclass, is not one of them).
_INTEGER_TYPES = frozenset({int, *(np.dtype(c).type for c in np.typecodes["AllInteger"])})


def _plain(values: Sequence[Any], n_actions: int) -> bool:
    """Whether every move is a plain integer in ``0..n_actions-1`` (taken without an array).

    ``check_move``'s accepting case, for one move or several (what is not one, an int
    subclass or a 0-d array too, goes through the full check).
    """
    return (
        len(values) > 0
        and set(map(type, values)) <= _INTEGER_TYPES
        and min(values) >= 0
        and max(values) < n_actions
    )


def _moves_meaning(n_actions: int) -> str:
    return "(" + ", ".join(f"{i} {G.ACTION_NAMES[i]}" for i in range(n_actions)) + ")"


def _expected(shape: tuple[int, ...], n: int, meaning: str) -> str:
    return (
        f"expected {'an integer' if shape == () else 'integers'} in 0..{n - 1} "
        f"{meaning} of shape {list(shape)}"
    )


def _checked_array(
    value: Any, shape: tuple[int, ...], n: int, what: str, expected: Callable[[], str]
) -> np.ndarray:
    """``_check_integers`` of a value that is not a tensor: an int64 numpy array of ``shape``."""
    arr: np.ndarray | None
    if isinstance(value, np.ndarray):  # an array holds no bool of its own beside its dtype
        arr = value
    else:
        try:
            arr = None if _holds_bool(value) else np.asarray(value)
        except (ValueError, TypeError):  # ragged lists, objects numpy cannot hold
            arr = None
    if arr is None or arr.dtype.kind not in "iu":
        raise ActionError(f"{what}={_short(value)} is not made of integers: {expected()}")
    if arr.shape != tuple(shape):
        raise ActionError(f"{what} has shape {list(arr.shape)}: {expected()}")
    # A uint64 beyond int64 would wrap to a negative move: clip it, still out of range.
    clipped = np.minimum(arr, n) if arr.dtype.kind == "u" else arr
    moves = clipped.astype(np.int64)  # a copy: the caller's array is never the one stepped
    # A face's few moves are read as Python ints: two reductions cost more than the list.
    values = moves.ravel().tolist() if moves.size <= 64 else [moves.min(), moves.max()]
    if values and (min(values) < 0 or max(values) >= n):
        bad = tuple(int(i) for i in np.argwhere((moves < 0) | (moves >= n))[0])
        where = f"[{', '.join(str(i) for i in bad)}]" if bad else ""
        raise ActionError(f"{what}{where} = {int(arr[bad])} is not a move: {expected()}")
    return moves


# ---------------------------------------------------------------------- the joint numbering
# Place values base^(N-1-i) by (N, base, device): made once, read by every numbering call.
_RADIX: dict[tuple[int, int, str], torch.Tensor] = {}


def _radix(n_digits: int, base: int, device: torch.device) -> torch.Tensor:
    """``[N]`` int64 place values ``base^(N-1-i)``: digit 0 is the most significant."""
    key = (n_digits, base, str(device))
    radix = _RADIX.get(key)
    if radix is None:
        radix = _RADIX[key] = base ** torch.arange(n_digits - 1, -1, -1, device=device)
    return radix


def from_digits(digits: torch.Tensor, base: int) -> torch.Tensor:
    """``sum_i d_i * base^(N-1-i)`` of ``[..., N]`` digits (the first most significant): ``[...]``.

    The numbering of joint actions (``base = A``) and of joint states (``base = G``, the cells).

    Args:
        digits: ``[..., N]`` integer digits in ``0..base-1``.
        base: The base.

    Returns:
        ``[...]`` int64 numbers in ``0..base^N-1``.
    """
    n = digits.shape[-1]
    if n == 2:  # the same integers without a sum over a 2-wide axis (slow on CPU)
        return digits[..., 0].long() * base + digits[..., 1]
    return (digits.long() * _radix(n, base, digits.device)).sum(-1)


def to_digits(value: torch.Tensor, n_digits: int, base: int) -> torch.Tensor:
    """The ``[..., n_digits]`` digits of ``[...]`` values in ``base``; undoes ``from_digits``.

    Args:
        value: ``[...]`` integer numbers in ``0..base^n_digits-1``.
        n_digits: N.
        base: The base.

    Returns:
        ``[..., N]`` int64 digits.
    """
    return (value.unsqueeze(-1) // _radix(n_digits, base, value.device)) % base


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
    return from_digits(moves, n_actions)


_SPLIT_TABLES: dict[tuple[int, int, str], torch.Tensor] = {}
_SPLIT_TABLE_MAX = 1 << 16  # joint actions looked up rather than divided (512 KiB at most)


def split_joint_actions(joint: torch.Tensor, n_uavs: int, n_actions: int) -> torch.Tensor:
    """Per-UAV moves of joint action indices; undoes ``joint_actions``.

    Up to ``2^16`` joint actions, one gather from a table of every joint action's digits (made
    once per size and device) instead of N divisions: the same integers.

    Args:
        joint: ``[...]`` integer joint actions in ``0..A^N-1``.
        n_uavs: N.
        n_actions: A.

    Returns:
        ``[..., N]`` int64 moves.
    """
    n_joint = n_actions**n_uavs
    if n_joint > _SPLIT_TABLE_MAX:
        return to_digits(joint.long(), n_uavs, n_actions)
    key = (n_uavs, n_actions, str(joint.device))
    table = _SPLIT_TABLES.get(key)
    if table is None:
        every = torch.arange(n_joint, device=joint.device)
        table = _SPLIT_TABLES[key] = to_digits(every, n_uavs, n_actions)
    return table.index_select(0, joint.reshape(-1).long()).view(*joint.shape, n_uavs)


def joint_fits(n_cells: int, n_uavs: int) -> bool:
    """Whether the ``G^N`` joint states of N UAVs on G cells can be numbered (``MAX_JOINT``)."""
    return n_cells**n_uavs <= MAX_JOINT


def joint_index(cells: torch.Tensor, n_cells: int) -> torch.Tensor:
    """Joint state ``sum_i c_i * G^(N-1-i)`` of ``[..., N]`` flat 0-based UAV cells: ``[...]``.

    The numbering of the joint Q-tables' rows and of ``NomaSimulator.joint_index``; it undoes
    ``joint_states``. The caller checks ``joint_fits``.

    Args:
        cells: ``[..., N]`` integer flat cells in ``0..G-1``.
        n_cells: G.

    Returns:
        ``[...]`` int64 joint states.
    """
    return from_digits(cells, n_cells)


def joint_states(n_cells: int, n_uavs: int, device: torch.device | str = "cpu") -> torch.Tensor:
    """Per-UAV flat cells of every joint state: ``[G^N, N]`` int64, row ``s`` for state ``s``.

    Args:
        n_cells: G.
        n_uavs: N.
        device: torch device.

    Raises:
        ValueError: If ``G^N`` does not fit in int64 (``joint_fits``).
    """
    if not joint_fits(n_cells, n_uavs):
        raise ValueError(f"{n_cells}^{n_uavs} joint states do not fit in int64")
    state = torch.arange(n_cells**n_uavs, device=device)
    return to_digits(state, n_uavs, n_cells)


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


def joint_state_mask(allowed: torch.Tensor, n_uavs: int) -> torch.Tensor:
    """``joint_action_mask`` of every joint state: ``[G^N, A^N]`` bool from per-cell masks.

    Row ``sum_i c_i * G^(N-1-i)`` (the joint state of UAVs at cells ``c_i``, ``joint_index``)
    holds the allowed joint actions there, so a learner over joint states gathers its masks by
    state.

    Args:
        allowed: ``[G, A]`` bool moves allowed from each cell.
        n_uavs: N.

    Returns:
        ``[G^N, A^N]`` bool.
    """
    a = allowed.shape[1]
    out = allowed
    for _ in range(1, n_uavs):
        out = (out[:, None, :, None] & allowed[None, :, None, :]).reshape(-1, out.shape[1] * a)
    return out
