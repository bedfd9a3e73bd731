"""What every learner offers the trainer, and the epsilon-greedy policy the tabular ones share."""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from typing import Any, ClassVar

import torch
from pydantic import BaseModel
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from deepnoma.agents.tabular_ops import visit_step_sizes
from deepnoma.config.schema import ScenarioConfig, TabularQConfig, TrainConfig
from deepnoma.envs.torchrl_env import FULL_KEYS
from deepnoma.policies import pick_masked
from deepnoma.schedules import epsilon_at

__all__ = [
    "Agent",
    "EpsilonGreedy",
    "FusedLearners",
    "GreedyPolicy",
    "TabularAgent",
    "explore_or_exploit",
    "step_sizes",
]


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
        device: Device of the generator (the env's: its tensordicts' device).
    """

    def __init__(
        self,
        greedy: Callable[[TensorDictBase], torch.Tensor],
        in_keys: list[Any],
        per_uav: bool,
        seed: int,
        device: torch.device | str = "cpu",
    ) -> None:
        super().__init__()
        self.in_keys = list(in_keys)
        self.out_keys = [("agents", "action")]
        self.greedy = greedy
        self.per_uav = per_uav
        self.epsilon = 1.0
        self.generator = torch.Generator(device=device)
        self.generator.manual_seed(seed)

    def draws(self, mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """One call's random numbers for ``[..., N, A]`` masks, in the order they are drawn.

        Returns:
            ``uniform [rows]`` (one per UAV row of the mask: the random moves) and ``coin``
            (``[..., N]`` per UAV or ``[...]`` per joint action: whether to explore).
        """
        rows = mask.shape[:-1].numel()
        coin_shape = mask.shape[:-1] if self.per_uav else mask.shape[:-2]
        uniform = torch.empty(rows, device=mask.device)
        coin = torch.empty(coin_shape, device=mask.device)
        self.draw_into(uniform, coin)
        return uniform, coin

    def draw_into(self, uniform: torch.Tensor, coin: torch.Tensor) -> None:
        """Write ``draws``' numbers into ``uniform`` and ``coin`` (e.g. parts of one buffer).

        In the same order: ``torch.rand`` is ``uniform_`` on a new tensor, so this draws what
        ``draws`` returns.
        """
        uniform.uniform_(generator=self.generator)
        coin.uniform_(generator=self.generator)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Write ``("agents", "action")`` ``[..., N]``; returns the same tensordict."""
        mask = tensordict.get(("agents", "action_mask"))
        greedy = self.greedy(tensordict)
        uniform, coin = self.draws(mask)
        action = explore_or_exploit(mask, greedy, uniform, coin, self.epsilon, self.per_uav)
        tensordict.set(("agents", "action"), action)
        return tensordict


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


class FusedLearners(ABC):
    """K learners of one class acting and learning as one on ``[K * B]`` batches.

    What ``Agent.fuse`` returns: ``policy`` acts for every member on its rows, ``update``
    learns for every member from its rows. With ``exact`` each member is bit-identical to its
    run alone (``deepnoma.agents.fused``, the tabular and linear learners); otherwise equal
    within float rounding (``deepnoma.agents.fused_deep``, the deep learners' ensembles).

    Args:
        members: The K learners, in stacking order (row block k of a batch is member k's).
        batch_size: B, the env copies of each member.
    """

    policy: TensorDictModuleBase
    exact: ClassVar[bool] = True
    """Whether each member stays bit-identical (on CPU) to its run alone."""

    def __init__(self, members: list[Any], batch_size: int) -> None:
        self.members = list(members)
        self.k, self.batch_size = len(members), batch_size

    @abstractmethod
    def update(self, batch: TensorDictBase) -> list[dict[str, float]]:
        """Every member's update on its rows of a ``[K * B, T]`` batch; their metrics."""


class Agent(ABC):
    """A learner as the trainer sees it, and the contract it owns.

    A concrete learner declares, as class attributes:

    * ``name``: its registry key, the value of ``agent=`` and the key of its config section
      ``agents.<name>``;
    * ``config_class``: the pydantic model of that section (the type of
      ``AgentsConfig.<name>``), which the constructor receives as ``cfg``;
    * ``label`` (optional): its name for people, in figure legends and titles (``name`` when
      empty);
    * ``has_joint_q``: True when it implements ``joint_q``, a joint-state, joint-action table
      (the report scores such a table by its own greedy choice against the oracle's Q*).
      Declaring it and implementing ``joint_q`` go together: a subclass that does one without
      the other is refused when it is defined.
    * ``reads`` (optional): the observation keys of the env (``UavNomaEnv.key_set`` names)
      that its policy and its updates read, besides the action, rewards and done flags. The
      trainer's env emits only these (and what the training loop logs), so nothing else is
      built and copied per step; None, the default, emits the whole lean set
      (``deepnoma.envs.LEAN_KEYS``).

    and overrides ``check`` when some scenarios are beyond it. It builds ``policy`` (the
    exploring behaviour policy handed to the collector) and implements the abstract methods.
    ``state_dict`` must hold everything needed to continue bit-identically (tables, counters,
    generator states).
    """

    name: ClassVar[str]
    config_class: ClassVar[type[BaseModel]]
    label: ClassVar[str] = ""
    has_joint_q: ClassVar[bool] = False
    reads: ClassVar[tuple[tuple[str, ...], ...] | None] = None
    policy: TensorDictModuleBase

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        implements = cls.joint_q is not Agent.joint_q
        if implements != cls.has_joint_q:
            raise TypeError(
                f"{cls.__qualname__} {'implements' if implements else 'does not implement'} "
                f"joint_q but declares has_joint_q={cls.has_joint_q}: set "
                f"has_joint_q={implements} (or {'drop' if implements else 'add'} joint_q)"
            )
        unknown = [key for key in cls.reads or () if key not in FULL_KEYS]
        if unknown:
            raise TypeError(
                f"{cls.__qualname__}.reads names {unknown[0]!r}, which the env does not emit: "
                f"use keys of deepnoma.envs.FULL_KEYS, as tuples (e.g. {FULL_KEYS[1]!r}), or "
                "None for the whole lean set"
            )

    @classmethod
    def check(cls, scenario: ScenarioConfig, cfg: BaseModel, train: TrainConfig) -> list[str]:
        """Why this learner cannot train ``scenario`` with ``cfg`` and ``train`` (empty: it can).

        ``deepnoma.agents.trainability_problems`` asks it before a run starts and
        ``deepnoma.agents.make_agent`` before it builds one. Each problem is one message
        naming the key, the value and the fix. The default finds none.

        Args:
            scenario: The scenario to train on.
            cfg: The learner's section, an instance of ``config_class``.
            train: The training section (budgets and size bounds).

        Returns:
            The problems, in the order they should be shown.
        """
        return []

    @classmethod
    def fuse(
        cls, members: list[Agent], batch_size: int, exact: bool = True
    ) -> FusedLearners | None:
        """The K ``members`` (the seeds of one stack) as one learner, or None (the default).

        A learner that can act and learn for K seeds at once returns a ``FusedLearners``: one
        policy over the ``[K * B]`` rows and one update of the ``[K * B, T]`` batch. With
        ``exact`` (the default) only a fusion whose members stay bit-identical to their runs
        alone qualifies (the tabular and linear learners', ``deepnoma.agents.fused``); with
        ``exact=False`` (``train.fuse_networks``) one that rounds differently may be returned
        too (the deep learners' vmapped ensembles, ``deepnoma.agents.fused_deep``). With
        None, ``StackedTrainer`` calls the members' policies and updates in turn.

        Args:
            members: Learners of this class, one per seed, in stacking order.
            batch_size: B, each member's env copies.
            exact: Whether the fused members must be bit-identical to their runs alone.
        """
        return None

    def joint_q(self) -> torch.Tensor:
        """The learned values as one ``[G^N, A^N]`` joint-state, joint-action table.

        Rows are joint states ``sum_i c_i G^(N-1-i)`` and columns joint actions as
        ``deepnoma.agents.tabular_ops.joint_action`` numbers them. Only learners declaring
        ``has_joint_q`` implement it.

        Raises:
            NotImplementedError: If the learner declares no joint table.
        """
        raise NotImplementedError(f"agent={self.name} declares no joint Q table (has_joint_q)")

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

    def generators(self) -> list[torch.Generator]:
        """The generators ``policy`` draws from while it explores.

        The trainer restores their states after the collector's first, probing call to the
        policy, so that a run draws exactly what its seed gives. The default finds
        ``policy.generator`` when there is one.
        """
        generator = getattr(self.policy, "generator", None)
        return [generator] if isinstance(generator, torch.Generator) else []

    def tables(self) -> dict[str, torch.Tensor]:
        """The learned tables, saved beside the run for inspection (tabular learners)."""
        return {}

    def nonfinite(self) -> str | None:
        """The first learned quantity holding NaN or infinity, by its ``state_dict`` key path.

        The trainer calls this before every checkpoint, so a diverged learner never overwrites
        the last good one. None when every floating tensor of the state is finite.
        """
        return _first_nonfinite(self.state_dict(), "")


def _first_nonfinite(tree: Any, path: str) -> str | None:
    if isinstance(tree, torch.Tensor):
        if tree.is_floating_point() and not bool(torch.isfinite(tree).all()):
            return path or "state"
        return None
    if isinstance(tree, dict):
        items = tree.items()
    elif isinstance(tree, (list, tuple)):
        items = enumerate(tree)
    else:
        return None
    for key, value in items:
        found = _first_nonfinite(value, f"{path}.{key}" if path else str(key))
        if found is not None:
            return found
    return None


def step_sizes(
    cfg: TabularQConfig, visits: torch.Tensor, flat: torch.Tensor
) -> float | torch.Tensor:
    """The step size of each update of ``flat`` under ``cfg``'s schedule; counts the updates.

    Args:
        cfg: The learner's hyper-parameters (``alpha`` and its schedule).
        visits: ``[E]`` int64 update counts per table entry, updated in place.
        flat: ``[M]`` (or ``[K, M]``, K learners' offset) entries, in application order.

    Returns:
        ``alpha`` for a constant schedule, else float64 step sizes shaped as ``flat``.
    """
    if cfg.alpha_schedule == "constant":
        index = flat.reshape(-1)
        visits.index_add_(0, index, torch.ones_like(index))
        return cfg.alpha
    return visit_step_sizes(visits, flat, cfg.alpha, cfg.alpha_power, cfg.alpha_min)


class TabularAgent(Agent):
    """What the Q-table learners share: the table, its step sizes, exploration and state.

    Subclasses call ``_init_table`` and implement ``update``; ``_extra_state`` and
    ``_load_extra_state`` carry their own counters.
    """

    cfg: TabularQConfig
    q: torch.Tensor

    def _init_table(
        self,
        cfg: TabularQConfig,
        shape: tuple[int, ...],
        greedy: Callable[[TensorDictBase], torch.Tensor],
        in_keys: list[Any],
        per_uav: bool,
        seed: int,
        device: torch.device | str = "cpu",
    ) -> None:
        self.cfg = cfg
        dtype = torch.float32 if cfg.dtype == "float32" else torch.float64
        self.q = torch.full(shape, cfg.init_q, dtype=dtype, device=device)
        self.policy = EpsilonGreedy(greedy, in_keys, per_uav=per_uav, seed=seed, device=device)
        self.updates = 0
        self.entry_updates = torch.zeros(self.q.numel(), dtype=torch.long, device=device)

    def _step_sizes(self, flat: torch.Tensor) -> float | torch.Tensor:
        """The step size of each update of ``flat`` (entries in application order)."""
        return step_sizes(self.cfg, self.entry_updates, flat)

    def set_progress(self, frames: int) -> dict[str, float]:
        """Set epsilon for ``frames`` env steps collected."""
        self.policy.epsilon = epsilon_at(self.cfg.epsilon, frames)
        return {"epsilon": self.policy.epsilon}

    def greedy_policy(self) -> TensorDictModuleBase:
        """Greedy over the learned table(s)."""
        return GreedyPolicy(self.policy.greedy, self.policy.in_keys)

    def _extra_state(self) -> dict[str, Any]:
        return {}

    def _load_extra_state(self, state: dict[str, Any]) -> None:
        pass

    def state_dict(self) -> dict[str, Any]:
        """Table, update counts, exploration generator and epsilon, plus the subclass's state."""
        return {
            "q": self.q.clone(),
            "updates": self.updates,
            "entry_updates": self.entry_updates.clone(),
            "generator": self.policy.generator.get_state(),
            "epsilon": self.policy.epsilon,
            **self._extra_state(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore ``state_dict()``."""
        self.q.copy_(state["q"])
        self.updates = state["updates"]
        self.entry_updates.copy_(state["entry_updates"])
        self.policy.generator.set_state(state["generator"])
        self.policy.epsilon = state["epsilon"]
        self._load_extra_state(state)
