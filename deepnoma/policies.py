"""Policies that need no learning: the masked uniform-random policy used as a reference."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

__all__ = ["MaskedRandomPolicy"]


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
        self._tables: dict[int, tuple[torch.Tensor, torch.Tensor, torch.Tensor]] = {}

    def _table(self, n_actions: int, device: torch.device) -> tuple[torch.Tensor, ...]:
        """For each mask pattern: how many moves it allows, and the k-th allowed move."""
        if n_actions not in self._tables:
            pattern = torch.arange(1 << n_actions)
            bits = (pattern.unsqueeze(-1) >> torch.arange(n_actions)) & 1
            order = torch.argsort(1 - bits, dim=-1, stable=True)  # allowed moves first
            weights = 1 << torch.arange(n_actions, dtype=torch.int32)
            self._tables[n_actions] = (
                bits.sum(-1).float().to(device),
                order.reshape(-1).to(device),
                weights.to(device),
            )
        return self._tables[n_actions]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Sample ``("agents", "action")`` from the mask; returns the same tensordict."""
        mask = tensordict.get(("agents", "action_mask"))
        a = mask.shape[-1]
        count, order, weights = self._table(a, mask.device)
        # The mask's bit pattern indexes a table of the allowed moves: a uniform draw of rank
        # r < count picks the r-th of them (argmax over random keys is 3x slower on CPU).
        code = (mask.reshape(-1, a).to(torch.int32) * weights).sum(-1)
        u = torch.rand(code.shape, generator=self.generator, device=mask.device)
        rank = (u * count.index_select(0, code)).long()
        action = order.index_select(0, code * a + rank).view(mask.shape[:-1])
        tensordict.set(("agents", "action"), action)
        return tensordict
