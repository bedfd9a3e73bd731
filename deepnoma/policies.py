"""Policies that need no learning: the masked uniform-random policy used as a reference."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

__all__ = ["MaskedRandomPolicy", "sample_masked"]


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


def sample_masked(mask: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
    """A uniform draw among the allowed entries of each ``[..., A]`` mask row: ``[...]`` int64.

    Rows with nothing allowed give 0. One uniform number per row, from ``generator``.
    """
    a = mask.shape[-1]
    count, order, weights = _pattern_table(a, mask.device)
    # The mask's bit pattern indexes a table of the allowed moves: a uniform draw of rank
    # r < count picks the r-th of them (argmax over random keys is 3x slower on CPU).
    code = (mask.reshape(-1, a).to(torch.int32) * weights).sum(-1)
    u = torch.rand(code.shape, generator=generator, device=mask.device)
    rank = (u * count.index_select(0, code)).long()
    return order.index_select(0, code * a + rank).view(mask.shape[:-1])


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
        self.in_keys = [("agents", "action_mask")]
        self.out_keys = [("agents", "action")]
        self.generator = torch.Generator(device=device)
        self.generator.manual_seed(seed)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Sample ``("agents", "action")`` from the mask; returns the same tensordict."""
        mask = tensordict.get(("agents", "action_mask"))
        tensordict.set(("agents", "action"), sample_masked(mask, self.generator))
        return tensordict
