"""What every learner offers the trainer, and the epsilon-greedy policy the tabular ones share."""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from typing import Any, ClassVar

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from deepnoma.policies import sample_masked

__all__ = ["Agent", "EpsilonGreedy", "GreedyPolicy"]


class EpsilonGreedy(TensorDictModuleBase):
    """Epsilon-greedy over the allowed moves, from the policy's own generator.

    With probability ``epsilon`` a unit (the whole joint action when ``per_uav`` is False, each
    UAV's move when True) is replaced by a uniform draw among its allowed moves. The random
    numbers drawn per call do not depend on epsilon, so a resumed run draws the same stream.

    Args:
        greedy: Maps a tensordict to greedy actions ``[..., N]``.
        in_keys: Keys ``greedy`` reads (for TorchRL's bookkeeping).
        per_uav: Explore each UAV independently (decentralized learners).
        seed: Seed of the exploration generator.
    """

    def __init__(
        self,
        greedy: Callable[[TensorDictBase], torch.Tensor],
        in_keys: list[Any],
        per_uav: bool,
        seed: int,
    ) -> None:
        super().__init__()
        self.in_keys = list(in_keys)
        self.out_keys = [("agents", "action")]
        self.greedy = greedy
        self.per_uav = per_uav
        self.epsilon = 1.0
        self.generator = torch.Generator()
        self.generator.manual_seed(seed)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Write ``("agents", "action")`` ``[..., N]``; returns the same tensordict."""
        mask = tensordict.get(("agents", "action_mask"))
        greedy = self.greedy(tensordict)
        random = sample_masked(mask, self.generator)
        coin_shape = mask.shape[:-1] if self.per_uav else mask.shape[:-2]
        explore = torch.rand(coin_shape, generator=self.generator) < self.epsilon
        if not self.per_uav:
            explore = explore.unsqueeze(-1)
        tensordict.set(("agents", "action"), torch.where(explore, random, greedy))
        return tensordict


class GreedyPolicy(TensorDictModuleBase):
    """The deterministic greedy policy of a learner, for evaluation.

    Args:
        greedy: Maps a tensordict to greedy actions ``[..., N]``.
        in_keys: Keys ``greedy`` reads.
    """

    def __init__(self, greedy: Callable[[TensorDictBase], torch.Tensor], in_keys: list[Any]):
        super().__init__()
        self.in_keys = list(in_keys)
        self.out_keys = [("agents", "action")]
        self.greedy = greedy

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Write the greedy ``("agents", "action")``; returns the same tensordict."""
        tensordict.set(("agents", "action"), self.greedy(tensordict))
        return tensordict


class Agent(ABC):
    """A learner as the trainer sees it.

    Subclasses set ``name``, build ``policy`` (the exploring behaviour policy handed to the
    collector) and implement the abstract methods. ``state_dict`` must hold everything needed
    to continue bit-identically (tables, counters, generator states).
    """

    name: ClassVar[str]
    policy: TensorDictModuleBase

    @abstractmethod
    def set_progress(self, frames: int) -> dict[str, float]:
        """Update schedules for ``frames`` env steps collected so far; returns their values."""

    @abstractmethod
    def update(self, batch: TensorDictBase) -> dict[str, float]:
        """Learn from one collector batch ``[B, T]``; returns scalar metrics."""

    @abstractmethod
    def greedy_policy(self) -> TensorDictModuleBase:
        """The deterministic policy to evaluate."""

    @abstractmethod
    def state_dict(self) -> dict[str, Any]:
        """Everything needed to resume."""

    @abstractmethod
    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore ``state_dict()``."""

    def tables(self) -> dict[str, torch.Tensor]:
        """The learned tables, saved beside the run for inspection (tabular learners)."""
        return {}
