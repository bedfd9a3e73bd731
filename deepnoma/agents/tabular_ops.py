"""Vectorized building blocks of the tabular learners.

The batched learners apply a whole collector batch in one update. A (state, action) pair that
repeats inside a batch must move its entry as k sequential updates would, not k times as far
(plain scatter-add does the latter: with 4096 transitions most pairs repeat).
"""

from __future__ import annotations

import torch

__all__ = [
    "apply_sequentially",
    "joint_action",
    "joint_mask",
    "masked_argmax",
    "masked_max",
    "occurrence_rank",
    "split_joint",
]


def joint_action(actions: torch.Tensor, n_actions: int) -> torch.Tensor:
    """Joint action index ``sum_i a_i * A^(N-1-i)`` of ``[..., N]`` per-UAV actions (eq. 4)."""
    n = actions.shape[-1]
    radix = n_actions ** torch.arange(n - 1, -1, -1, device=actions.device)
    return (actions.long() * radix).sum(-1)


def split_joint(joint: torch.Tensor, n_uavs: int, n_actions: int) -> torch.Tensor:
    """Per-UAV actions ``[..., N]`` of joint action indices ``[...]``; undoes ``joint_action``."""
    radix = n_actions ** torch.arange(n_uavs - 1, -1, -1, device=joint.device)
    return (joint.unsqueeze(-1) // radix) % n_actions


def joint_mask(mask: torch.Tensor) -> torch.Tensor:
    """Allowed joint actions ``[..., A^N]`` from per-UAV masks ``[..., N, A]``.

    A joint action is allowed when every UAV's move is: an outer product over the UAVs, in the
    digit order of ``joint_action``.
    """
    out = mask[..., 0, :]
    for i in range(1, mask.shape[-2]):
        out = (out.unsqueeze(-1) & mask[..., i, :].unsqueeze(-2)).flatten(-2)
    return out


def masked_max(values: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Max over the last dim among allowed entries (``-inf`` where none is allowed)."""
    return values.masked_fill(~mask, float("-inf")).amax(-1)


def masked_argmax(values: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Index of the max over the last dim among allowed entries; ties go to the lowest index."""
    return values.masked_fill(~mask, float("-inf")).argmax(-1)


def occurrence_rank(keys: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """For each element, how many earlier elements (in order) carry the same key.

    Args:
        keys: ``[M]`` int64 keys, in the order the updates would be applied.

    Returns:
        ``(rank, unique, inverse)``: ``rank [M]`` 0-based occurrence number, ``unique [U]`` the
        distinct keys and ``inverse [M]`` the position of each key in ``unique``.
    """
    order = torch.sort(keys, stable=True).indices
    unique, inverse, counts = torch.unique(keys, return_inverse=True, return_counts=True)
    starts = torch.cumsum(counts, 0) - counts
    rank_sorted = torch.arange(keys.numel(), device=keys.device) - starts.repeat_interleave(counts)
    rank = torch.empty_like(rank_sorted)
    rank[order] = rank_sorted
    return rank, unique, inverse


def apply_sequentially(
    table: torch.Tensor, index: torch.Tensor, target: torch.Tensor, alpha: float
) -> None:
    """Apply ``table[i] += alpha * (target - table[i])`` for every pair, in order, in place.

    With the targets fixed, k sequential updates of one entry give
    ``(1 - alpha)^k * q + sum_m alpha * (1 - alpha)^(k - 1 - m) * target_m`` (m the occurrence
    number), which this computes for all entries at once. It equals the sequential loop
    exactly when the targets do not depend on entries updated earlier in the batch (gamma = 0,
    or no target reads an updated entry); otherwise the targets are those of the table before
    the batch (a synchronous, Jacobi-style sweep of the same asynchronous Q-learning).

    Args:
        table: Flat ``[K]`` table, updated in place.
        index: ``[M]`` int64 entries, in application order.
        target: ``[M]`` TD targets.
        alpha: Step size in (0, 1].
    """
    if index.numel() == 0:
        return
    rank, unique, inverse = occurrence_rank(index)
    counts = torch.bincount(inverse, minlength=unique.numel())
    keep = 1.0 - alpha
    dtype = torch.float64
    weight = alpha * torch.pow(
        torch.tensor(keep, dtype=dtype), (counts[inverse] - 1 - rank).to(dtype)
    )
    mixed = torch.zeros(unique.numel(), dtype=dtype, device=table.device)
    mixed.index_add_(0, inverse, weight * target.to(dtype))
    decay = torch.pow(torch.tensor(keep, dtype=dtype), counts.to(dtype))
    table[unique] = (decay * table[unique].to(dtype) + mixed).to(table.dtype)
