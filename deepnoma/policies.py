"""Policies that need no learning, and the epsilon-greedy choice every exploring learner makes.

The masked uniform-random policy is used as a reference; ``explore_or_exploit`` chooses between
a greedy move and a random allowed one.
"""

from __future__ import annotations

import sys

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

__all__ = [
    "TABLE_MAX_ACTIONS",
    "MaskedRandomPolicy",
    "explore_or_exploit",
    "pick_masked",
    "sample_masked",
]


_TABLES: dict[tuple[int, str], tuple[torch.Tensor, torch.Tensor, torch.Tensor]] = {}


def _pattern_table(n_actions: int, device: torch.device) -> tuple[torch.Tensor, ...]:
    """For each mask bit pattern: how many moves it allows, and the k-th allowed move."""
    key = (n_actions, str(device))
    if key not in _TABLES:
        pattern = torch.arange(1 << n_actions)
        bits = (pattern.unsqueeze(-1) >> torch.arange(n_actions)) & 1
        order = torch.argsort(1 - bits, dim=-1, stable=True)  # allowed moves first
        weights = 1 << torch.arange(n_actions, dtype=torch.int32)
        _TABLES[key] = (
            bits.sum(-1).float().to(device),
            order.reshape(-1).to(device),
            weights.to(device),
        )
    return _TABLES[key]


TABLE_MAX_ACTIONS = 16
"""Widest mask ``sample_masked`` serves from a table of all ``2^A`` bit patterns (8 MiB at 16)."""


def sample_masked(mask: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
    """A uniform draw among the allowed entries of each ``[..., A]`` mask row: ``[...]`` int64.

    Rows with nothing allowed give 0. One uniform number ``u`` per row, from ``generator``
    (``pick_masked`` makes the choice from them).
    """
    rows = mask.shape[:-1].numel()
    return pick_masked(mask, torch.rand(rows, generator=generator, device=mask.device))


def pick_masked(mask: torch.Tensor, uniform: torch.Tensor) -> torch.Tensor:
    """The ``floor(u * count)``-th allowed entry (in index order) of each ``[..., A]`` mask row.

    Rows with nothing allowed give 0. Up to ``TABLE_MAX_ACTIONS`` entries it is looked up in a
    table of every bit pattern; wider masks (a joint action of several UAVs) count their
    allowed entries instead, which picks the same entry for the same ``u``.

    Args:
        mask: ``[..., A]`` bool.
        uniform: ``[rows]`` float32 uniforms in ``[0, 1)``, one per mask row (row-major).

    Returns:
        ``[...]`` int64 entries.
    """
    a = mask.shape[-1]
    if a > TABLE_MAX_ACTIONS:
        return _pick_by_count(mask, uniform)
    count, order, weights = _pattern_table(a, mask.device)
    # The mask's bit pattern indexes a table of the allowed moves: a uniform draw of rank
    # r < count picks the r-th of them (argmax over random keys is 3x slower on CPU).
    code = _bit_pattern(mask.reshape(-1, a), weights)
    rank = (uniform * count.index_select(0, code)).long()
    return order.index_select(0, code * a + rank).view(mask.shape[:-1])


def explore_or_exploit(
    mask: torch.Tensor,
    greedy: torch.Tensor,
    uniform: torch.Tensor,
    coin: torch.Tensor,
    epsilon: float,
    per_uav: bool,
) -> torch.Tensor:
    """Epsilon-greedy actions ``[..., N]`` from ``EpsilonGreedy.draws``' numbers.

    Args:
        mask: ``[..., N, A]`` allowed moves.
        greedy: ``[..., N]`` greedy moves.
        uniform: ``[rows]`` uniforms picking the random moves (``pick_masked``).
        coin: ``[..., N]`` (``per_uav``) or ``[...]`` uniforms: explore where below epsilon.
        epsilon: The exploration probability.
        per_uav: Whether each UAV explores on its own coin.
    """
    random = pick_masked(mask, uniform)
    explore = coin < epsilon
    if not per_uav:
        explore = explore.unsqueeze(-1)
    return torch.where(explore, random, greedy)


_GATHER_FOUR_BITS = 0x10204080
"""Multiplying the four 0/1 bytes of an int32 word by this puts byte i's bit at bit 28 + i
(each byte's other copies land below bit 28 or above bit 31, none overlapping, so no carry)."""


def _bit_pattern(flat: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """``sum_i flat[:, i] << i`` of ``[R, A]`` bool rows: ``[R]`` integer bit patterns.

    Four moves (the paper's, without hover) read each row as one int32 word of four 0/1
    bytes and gather its bits with one multiplication: the same patterns, several times
    faster on CPU than a sum over a 4-wide axis.
    """
    if (
        flat.shape[-1] == 4
        and sys.byteorder == "little"  # byte i of the word is its i-th lowest
        and flat.is_contiguous()
        and flat.storage_offset() % 4 == 0
    ):
        word = flat.view(torch.int32).view(-1).long()
        return ((word * _GATHER_FOUR_BITS) >> 28) & 15
    return (flat.to(torch.int32) * weights).sum(-1)


def _pick_by_count(mask: torch.Tensor, uniform: torch.Tensor) -> torch.Tensor:
    """``pick_masked`` without a table: the first entry past the drawn rank of allowed ones."""
    a = mask.shape[-1]
    flat = mask.reshape(-1, a)
    count = flat.sum(-1).float()
    rank = (uniform * count).long()
    past = (flat.long().cumsum(-1) > rank.unsqueeze(-1)) & flat
    return past.int().argmax(-1).view(mask.shape[:-1])


class MaskedRandomPolicy(TensorDictModuleBase):
    """Each UAV picks uniformly among its allowed moves, from the policy's own generator.

    TorchRL's ``RandomPolicy`` ignores action masks; this one reads
    ``("agents", "action_mask")`` ``[..., N, A]`` and writes ``("agents", "action")`` ``[..., N]``.
    A UAV with no allowed move (only on a 1x1 grid without hover) takes action 0.

    Args:
        seed: Seed of the policy's generator (it never touches the global one).
        device: Device of the generator.
    """

    def __init__(self, seed: int = 0, device: torch.device | str = "cpu") -> None:
        super().__init__()
        # tensordict's in_keys/out_keys setters take list[str | tuple[str]] (one-element tuples).
        self.in_keys = [("agents", "action_mask")]  # type: ignore[list-item]
        self.out_keys = [("agents", "action")]  # type: ignore[list-item]
        self.generator = torch.Generator(device=device)
        self.generator.manual_seed(seed)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Sample ``("agents", "action")`` from the mask; returns the same tensordict."""
        mask = tensordict.get(("agents", "action_mask"))
        tensordict.set(("agents", "action"), sample_masked(mask, self.generator))
        return tensordict
