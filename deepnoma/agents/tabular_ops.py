"""Vectorized building blocks of the tabular learners.

The batched learners apply a whole collector batch in one update. A (state, action) pair that
repeats inside a batch must move its entry as k sequential updates would, not k times as far
(plain scatter-add does the latter: with 4096 transitions most pairs repeat).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch

__all__ = [
    "RowMaxTables",
    "apply_sequentially",
    "count_in_order",
    "masked_argmax",
    "masked_max",
    "masked_max_argmax",
    "occurrence_rank",
    "per_member",
    "repeat_gain",
    "stable_sort",
    "unique_counts",
    "visit_step_sizes",
]


def masked_max(values: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Max over the last dim among allowed entries (``-inf`` where none is allowed)."""
    return values.masked_fill(~mask, float("-inf")).amax(-1)


def masked_argmax(values: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Index of the max over the last dim among allowed entries; ties go to the lowest index."""
    return values.masked_fill(~mask, float("-inf")).argmax(-1)


def masked_max_argmax(
    values: torch.Tensor, forbidden: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """``masked_max`` and ``masked_argmax`` in one pass: ``(max [...], argmax [...])``.

    Takes the entries ruled out (``~mask``) instead of the mask. ``Tensor.max`` gives the first
    index of the largest entry, as ``argmax`` does, and the entry itself (a max is exact; of a
    maximum reached by zeros of both signs it keeps the first).
    """
    return values.masked_fill(forbidden, float("-inf")).max(-1)


class RowMaxTables:
    """The masked max and argmax of every row of a ``[R, A]`` values table, kept in step.

    A Q-learner needs two functions of each state's row: its greedy action (the policy) and
    its max (the bootstrap). Both are kept for every row, made in full by ``rebuild`` (at
    construction and after a restore) and patched by ``patch`` for the rows an update wrote.
    Nothing is inferred from tensor identities or versions: the owner calls these exactly
    when its values change, so the tables always belong to the current values. A row's max
    and argmax are row-local, so a patched table is what a full remake gives, bit for bit.

    Args:
        forbidden: ``[R, A]`` bool, every row's ruled-out entries (actions not allowed).
    """

    def __init__(self, forbidden: torch.Tensor) -> None:
        self.forbidden = forbidden
        rows = forbidden.shape[0]
        self.max = torch.empty(0)
        self.argmax = torch.empty(rows, dtype=torch.long, device=forbidden.device)

    def rebuild(self, values: torch.Tensor) -> None:
        """Make both tables from every row of ``values`` ``[R, A]``."""
        self.max, self.argmax = masked_max_argmax(values, self.forbidden)

    def patch(self, values: torch.Tensor, rows: torch.Tensor) -> None:
        """Make both tables again for ``[U]`` int64 rows of ``values`` that changed."""
        if rows.numel() == 0:
            return
        best, arg = masked_max_argmax(
            values.index_select(0, rows), self.forbidden.index_select(0, rows)
        )
        self.max.index_copy_(0, rows, best)
        self.argmax.index_copy_(0, rows, arg)


def stable_sort(keys: torch.Tensor, bound: int | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """``torch.sort(keys, stable=True)``: the sorted keys and the order that sorts them.

    Args:
        keys: ``[M]`` int64 keys.
        bound: An exclusive upper bound of the (non-negative) keys when known: the sort runs
            on the narrowest integer copies that hold them (int16 up to ``2^15``, int32 up to
            ``2^31``), which is faster on CPU and gives the same order (a stable sort's order
            depends on the values only).

    Returns:
        ``(sorted_keys [M] int64, order [M] int64)``.
    """
    if bound is not None and bound <= 2**31 and keys.dtype == torch.int64:
        narrow = torch.int16 if bound <= 2**15 else torch.int32
        values, order = torch.sort(keys.to(narrow), stable=True)
        return values.long(), order
    return torch.sort(keys, stable=True)


def unique_counts(
    keys: torch.Tensor, bound: int | None = None
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """``torch.unique(keys, return_inverse=True, return_counts=True)`` from one stable sort.

    Args:
        keys: ``[M]`` int64 keys.
        bound: An exclusive upper bound of the keys when known (see ``stable_sort``).

    Returns:
        ``(unique [U], inverse [M], counts [U], order [M], group [M])``: what ``torch.unique``
        gives, the stable order that sorts ``keys`` and the group of each sorted element.
    """
    sorted_keys, order = stable_sort(keys, bound)
    unique, counts, group = _groups(keys, sorted_keys, bound)
    return unique, _unsorted(group, order), counts, order, group


_DENSE_RATIO = 4
"""Key ranges up to this many times the number of keys are counted densely (``_groups``)."""


def _dense(keys: torch.Tensor, bound: int | None) -> bool:
    """Whether ``[M]`` keys below ``bound`` are counted with ``bincount`` over the whole range."""
    return bound is not None and bound <= _DENSE_RATIO * max(keys.numel(), 1)


def _groups(
    keys: torch.Tensor, sorted_keys: torch.Tensor, bound: int | None
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(unique [U], counts [U], group [M])`` of ``[M]`` keys and their sorted copy.

    ``torch.unique_consecutive(sorted_keys, return_counts=True)`` and each sorted key's
    position in ``unique``. A key range that is small against the keys is counted by one
    ``bincount`` and numbered by a running sum over the range instead (the same integers,
    without ``repeat_interleave``'s expansion).
    """
    if not _dense(keys, bound):
        unique, counts = torch.unique_consecutive(sorted_keys, return_counts=True)
        group = torch.repeat_interleave(torch.arange(unique.numel(), device=keys.device), counts)
        return unique, counts, group
    assert bound is not None
    per_key = torch.bincount(keys, minlength=bound)
    seen = per_key > 0
    unique = torch.nonzero(seen).squeeze(1)
    number = torch.cumsum(seen, 0) - 1  # [bound]: each seen key's position in unique
    return unique, per_key.index_select(0, unique), number.index_select(0, sorted_keys)


def _unsorted(values: torch.Tensor, order: torch.Tensor) -> torch.Tensor:
    """``out[order] = values``: values of the sorted keys put back in the keys' order."""
    return torch.empty_like(values).scatter_(0, order, values)


def occurrence_rank(
    keys: torch.Tensor, bound: int | None = None
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """For each element, how many earlier elements (in order) carry the same key.

    Args:
        keys: ``[M]`` int64 keys, in the order the updates would be applied.
        bound: An exclusive upper bound of the keys when known (see ``stable_sort``).

    Returns:
        ``(rank, unique, inverse)``: ``rank [M]`` 0-based occurrence number, ``unique [U]`` the
        distinct keys in increasing order and ``inverse [M]`` the position of each key in
        ``unique`` (what ``torch.unique`` gives).
    """
    unique, inverse, counts, order, group = unique_counts(keys, bound)
    return _ranks(counts, group, order), unique, inverse


def _ranks(counts: torch.Tensor, run: torch.Tensor, order: torch.Tensor) -> torch.Tensor:
    """Occurrence ranks ``[M]`` in the keys' order, from a stable sort of them.

    Args:
        counts: ``[R]`` length of each run of equal sorted keys (zero-length runs allowed).
        run: ``[M]`` the run of each sorted key.
        order: ``[M]`` the stable order that sorts the keys.
    """
    starts = torch.cumsum(counts, 0) - counts
    position = torch.arange(run.numel(), device=run.device)
    return _unsorted(position - starts.index_select(0, run), order)


def per_member(fn: Callable[[torch.Tensor], torch.Tensor], x: torch.Tensor) -> torch.Tensor:
    """``fn`` applied to each row of ``[K, M]`` on its own, as each of K learners alone would.

    For what may round differently beside other rows' elements: a transcendental function's
    vectorized and scalar code can give different bits, so an element's position matters.
    """
    return torch.stack([fn(row) for row in x.unbind(0)])


def apply_sequentially(
    table: torch.Tensor,
    index: torch.Tensor,
    target: torch.Tensor,
    alpha: float | torch.Tensor,
    entries_per_member: int | None = None,
) -> torch.Tensor:
    """Apply ``table[i] += alpha_m * (target_m - table[i])`` for every pair m, in order, in place.

    With the targets fixed, k sequential updates of one entry give
    ``q * prod_m (1 - alpha_m) + sum_m alpha_m * target_m * prod_{l > m} (1 - alpha_l)``, which
    this computes for all entries at once (products as sums of logs within each entry's group;
    a step of exactly 1 is taken as 1 - 1e-15). It equals the sequential loop when the targets do
    not depend on entries updated earlier in the batch (gamma = 0, or no target reads an updated
    entry); otherwise the targets are those of the table before the batch (a synchronous,
    Jacobi-style sweep of the same asynchronous Q-learning).

    ``[K, M]`` updates are K members' (the seeds of a stack, ``train.seeds=K``), each
    with its own ``E = entries_per_member`` entries ``k E .. (k + 1) E - 1`` of ``table``, and
    each computed as it would be alone: their keys being disjoint and equally many, the stable
    sort of all keys lays member k's sorted updates at ``k M .. (k + 1) M - 1`` in its own
    order, the running sums restart per member and the logarithms and exponentials run per
    member.

    Args:
        table: Flat ``[K * E]`` table(s), updated in place.
        index: ``[M]`` (one learner) or ``[K, M]`` int64 entries, in application order.
        target: TD targets, shaped as ``index``.
        alpha: Step size in (0, 1], or step sizes shaped as ``index`` (one per update, in order).
        entries_per_member: E for ``[K, M]`` updates (the whole table for ``[M]``).

    Returns:
        ``[U]`` int64: the distinct entries written, in increasing order.
    """
    if index.numel() == 0:
        return index.reshape(-1)
    if index.dim() == 1:
        index, target = index.unsqueeze(0), target.unsqueeze(0)
        if isinstance(alpha, torch.Tensor) and alpha.dim() == 1:
            alpha = alpha.unsqueeze(0)
        entries_per_member = table.numel()
    assert entries_per_member is not None, "give entries_per_member for [K, M] updates"
    k, m = index.shape
    dtype = torch.float64
    # Gathers by index_select (the same values as indexing, faster on 1-D tensors).
    flat_index = index.reshape(-1)
    sorted_index, order = stable_sort(flat_index, table.numel())
    unique, counts, group = _groups(flat_index, sorted_index, table.numel())
    step = torch.as_tensor(alpha, dtype=dtype, device=table.device)
    if step.dim() == 0:
        # Every member's steps are the same scalar expanded to M: one member's logs serve all.
        one = step.expand(m)
        log_keep = torch.log1p(-one.clamp(max=1.0 - 1e-15)).repeat(k)
        step = step.expand(k * m)
    else:
        step = step.reshape(-1).index_select(0, order)
        log_keep = per_member(
            lambda s: torch.log1p(-s.clamp(max=1.0 - 1e-15)), step.view(k, m)
        ).view(-1)
    running = log_keep.view(k, m).cumsum(1).view(-1)
    end = running.index_select(0, torch.cumsum(counts, 0) - 1)
    after = end.index_select(0, group) - running  # sum of log(1 - alpha) over later updates
    member = torch.div(unique, entries_per_member, rounding_mode="floor")
    first = torch.ones_like(member, dtype=torch.bool)
    first[1:] = member[1:] != member[:-1]  # a member's first entry: nothing before it
    before = torch.cat([end.new_zeros(1), end[:-1]]).masked_fill_(first, 0.0)
    group_total = end - before  # over all of an entry's updates
    weight = step * per_member(torch.exp, after.view(k, m)).view(-1)
    mixed = torch.zeros(unique.numel(), dtype=dtype, device=table.device)
    mixed.index_add_(0, group, weight * target.reshape(-1).index_select(0, order).to(dtype))
    sizes = torch.bincount(member, minlength=k).tolist() if k > 1 else [unique.numel()]
    kept_factor = torch.cat([torch.exp(part) for part in group_total.split(sizes)])
    kept = kept_factor * table.index_select(0, unique).to(dtype)
    table[unique] = (kept + mixed).to(table.dtype)
    return unique


def count_in_order(counts: torch.Tensor, keys: torch.Tensor) -> torch.Tensor:
    """Add ``[M]`` keys, in order, to the flat ``counts``; each one's count including itself.

    The m-th value is what a sequential counter would read right after its own increment.
    A small key range (against the keys) is counted densely: one ``bincount`` gives every
    key's increment and where its sorted run starts, and no ``unique`` is made.
    """
    bound = counts.numel()
    if _dense(keys, bound):
        sorted_keys, order = stable_sort(keys, bound)
        per_key = torch.bincount(keys, minlength=bound)  # a run per key of the range
        rank = _ranks(per_key, sorted_keys, order)
        before = counts.index_select(0, keys)
        counts.add_(per_key)
        return before + rank + 1
    rank, unique, inverse = occurrence_rank(keys, bound)
    before = counts.index_select(0, unique)
    counts.index_add_(0, unique, torch.bincount(inverse, minlength=unique.numel()))
    return before.index_select(0, inverse) + rank + 1


def repeat_gain(count: torch.Tensor, step: float) -> torch.Tensor:
    """``1 - (1 - step)^count`` (float64, like ``count``), exactly ``step`` where ``count = 1``.

    Exactness at one occurrence keeps sequential mode equal to the textbook step, rounding
    included.
    """
    if step >= 1.0:
        return torch.ones_like(count)
    return torch.where(count == 1, step, -torch.expm1(count * math.log1p(-step)))


def visit_step_sizes(
    visits: torch.Tensor, index: torch.Tensor, alpha: float, power: float, floor: float
) -> torch.Tensor:
    """Step sizes ``max(floor, alpha * n^-power)`` of the n-th visit of each entry; counts visits.

    ``n`` counts the entry's updates so far, including earlier ones in this batch (in order), so
    the schedule is the one a sequential learner would follow. ``visits`` is updated in place.

    Args:
        visits: ``[E]`` int64 update counts per entry.
        index: ``[M]`` (or ``[K, M]``, K learners' offset entries) int64, in application order.
        alpha: Step size of the first visit.
        power: Decay exponent (1 gives sample averages when alpha = 1).
        floor: Smallest step size.

    Returns:
        float64 step sizes shaped as ``index`` (rows of ``[K, M]`` entries as K learners alone:
        the power runs per row).
    """
    if index.numel() == 0:
        return torch.zeros(index.shape, dtype=torch.float64, device=index.device)
    n = count_in_order(visits, index.reshape(-1))
    rows = n.double().view(-1, index.shape[-1])
    steps = per_member(lambda row: (alpha * row.pow(-power)).clamp(min=floor), rows)
    return steps.view(index.shape)
