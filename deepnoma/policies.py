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
        keys = torch.rand(mask.shape, generator=self.generator, device=mask.device)
        # The largest random key among allowed moves is a uniform choice among them.
        action = (keys + mask.to(keys.dtype)).argmax(-1)
        tensordict.set(("agents", "action"), action)
        return tensordict
