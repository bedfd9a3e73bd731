"""The learner contract: what every learner declares, and how the trainer drives it.

A learner holds K **members** (seeds) with a leading member axis, the way purejaxrl writes its
learners: a single run is K = 1, a stack of seeds (``train.seeds=K``) is the same object with K
members, so each learning rule is written once. The trainer talks to every learner through
``Agent``:

* ``policy`` explores on a ``[K * B]`` batch whose rows ``k B .. (k + 1) B - 1`` are member k's
  env copies, each member drawing from its own generator;
* ``update`` learns from a ``[K * B, T]`` collector batch and returns one metrics dict per
  member;
* ``state_dict(member)``, ``load_state_dict(state, member)``, ``greedy_policy(member)``,
  ``tables(member)`` and ``joint_q(member)`` are member k's, in the layout a K = 1 run has, so
  a stacked run's checkpoint of seed k resumes as an ordinary run of seed k.

Member k of a K-stack is bit-identical on CPU to the K = 1 run of seed k
(``tests/test_stacked.py``).

A learner written for one seed (the deep learners, and any plugin that prefers it) subclasses
``SeedLearner`` instead: ``make_agent`` stacks K of them with ``SeedStack``, which calls the
members in turn (bit-identical to their runs alone), or with the class's own ``ensemble``
(the deep learners' opt-in vmapped networks, ``train.fuse_networks``).

Both kinds declare the same class attributes (``LearnerSpec``): the registry, the config schema,
``train.py``, ``evaluate.py`` and ``reproduce.py`` read nothing else of a learner's class.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Iterable, Sequence
from typing import Any, ClassVar, Literal

import torch
from pydantic import BaseModel
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from deepnoma.config.schema import ScenarioConfig, TrainConfig
from deepnoma.envs.torchrl_env import FULL_KEYS
from deepnoma.policies import explore_or_exploit

__all__ = [
    "Agent",
    "CounterStream",
    "EpsilonGreedy",
    "GreedyPolicy",
    "LearnerSpec",
    "SeedLearner",
    "SeedStack",
    "StackedPolicy",
    "explore_or_exploit",
    "first_nonfinite",
    "member_rows",
]

Kind = Literal["control", "prediction"]


class LearnerSpec:
    """What a learner declares as class attributes, read by the registry and the programs.

    * ``name``: its registry key, the value of ``agent=`` and the key of its config section
      ``agents.<name>``;
    * ``config_class``: the pydantic model of that section (frozen, strict, unknown keys
      refused, every field with a default), which the constructor receives as ``cfg``;
    * ``label`` (optional): its name for people, in figure legends (``name`` when empty);
    * ``kind``: ``"control"`` (the default: it learns to act, and is scored by its greedy
      policy's sum-rate) or ``"prediction"`` (it estimates the values of a given policy, and
      is scored by its value error; ``evaluate.py`` keeps the two in separate tables). A
      prediction learner implements ``objectives`` and ``prediction_reference``, which the
      trainer logs and saves instead of running the sum-rate test (checked when the class
      is defined);
    * ``learns``: False for a baseline that does not learn (the registry's learning test then
      asks nothing of its result);
    * ``has_joint_q``: True when it implements ``joint_q``, a joint-state, joint-action table
      (the report scores it against value iteration's Q*); declaring it and implementing
      ``joint_q`` go together, checked when the class is defined;
    * ``reads`` (optional): the env keys its policy and updates read besides the action,
      rewards and done flags; the trainer's env emits only these (and what the training loop
      logs). None, the default, emits the whole lean set (``deepnoma.envs.LEAN_KEYS``).

    and the class methods ``check`` (what it cannot handle) and ``discount`` (the discount its
    values are defined with, for the report's comparison with V*).
    """

    name: ClassVar[str]
    config_class: ClassVar[type[BaseModel]]
    label: ClassVar[str] = ""
    kind: ClassVar[Kind] = "control"
    learns: ClassVar[bool] = True
    has_joint_q: ClassVar[bool] = False
    reads: ClassVar[tuple[tuple[str, ...], ...] | None] = None

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        contract = next((b for b in cls.__mro__[1:] if b.__dict__.get("_contract")), None)
        if contract is not None and not getattr(cls, "_container", False):
            # The contract base defines the method; a subclass implements it by overriding.
            implements = getattr(cls, "joint_q", None) is not contract.__dict__["joint_q"]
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
        if cls.kind not in ("control", "prediction"):
            raise TypeError(f"{cls.__qualname__}.kind={cls.kind!r}: use 'control' or 'prediction'")
        declared = contract is not None and not getattr(cls, "_container", False)
        if declared and cls.kind == "prediction":
            assert contract is not None  # declared implies a contract base
            if getattr(cls, "objectives", None) is contract.__dict__["objectives"]:
                raise TypeError(
                    f"{cls.__qualname__} declares kind='prediction' but does not implement "
                    "objectives (the exact objectives its values are scored by)"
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
    def discount(cls, cfg: BaseModel) -> float | None:
        """The discount ``gamma`` of the values this learner learns under ``cfg``, or None.

        The report compares a learner's greedy policy with the optimal one at this discount;
        a learner without one (an average-reward learner, a non-learning baseline) is
        scored by its sum-rate alone. The default: the section's ``gamma`` when it has a
        float one, else None.
        """
        gamma = getattr(cfg, "gamma", None)
        return float(gamma) if isinstance(gamma, float) else None

    @classmethod
    def display_name(cls) -> str:
        """``label``, or ``name`` when the learner declares none."""
        return cls.label or cls.name


class Agent(LearnerSpec, ABC):
    """K members of one learner, acting and learning on ``[K * B]`` batches (see the module).

    A concrete learner is built as ``Learner(cfg, sim, seeds)``: its hyper-parameters (an
    instance of ``config_class``), the simulator it acts in (sizes, device) and one seed per
    member (an int for one member). It builds ``policy`` (the exploring behaviour policy
    handed to the collector) and implements the abstract methods; ``state_dict(member)`` must
    hold everything member k needs to continue bit-identically (tables, counters, generator
    states), in the layout of a K = 1 run.
    """

    _contract: ClassVar[bool] = True
    policy: TensorDictModuleBase
    n_members: int

    @abstractmethod
    def set_progress(self, frames: int) -> dict[str, float]:
        """Update schedules for ``frames`` env steps collected (per member); their values."""

    @abstractmethod
    def update(self, batch: TensorDictBase) -> list[dict[str, float]]:
        """Learn from one collector batch ``[K * B, T]``; one metrics dict per member."""

    @abstractmethod
    def greedy_policy(self, member: int = 0) -> TensorDictModuleBase:
        """Member ``member``'s deterministic policy, acting on any batch of its own states."""

    @abstractmethod
    def state_dict(self, member: int = 0) -> dict[str, Any]:
        """Everything member ``member`` needs to resume, as a K = 1 run saves it."""

    @abstractmethod
    def load_state_dict(self, state: dict[str, Any], member: int = 0) -> None:
        """Restore ``state_dict(member)`` into member ``member``."""

    def generators(self, member: int | None = None) -> list[Stream]:
        """The generators ``policy`` draws from while it explores (member's, or everyone's).

        The trainer restores their states after the collector's first, probing call to the
        policy, so that a run draws exactly what its seed gives. The default: the policy's
        ``generators`` list when it has one.
        """
        found = getattr(self.policy, "generators", None)
        if not isinstance(found, list):
            return []
        return list(found) if member is None else [found[member]]

    def tables(self, member: int = 0) -> dict[str, torch.Tensor]:
        """Member ``member``'s learned tables, saved beside its run for inspection."""
        return {}

    def joint_q(self, member: int = 0) -> torch.Tensor:
        """Member ``member``'s values as one ``[G^N, A^N]`` joint-state, joint-action table.

        Rows are joint states ``sum_i c_i G^(N-1-i)`` and columns joint actions as
        ``deepnoma.actions.joint_actions`` numbers them. Only learners declaring
        ``has_joint_q`` implement it.

        Raises:
            NotImplementedError: If the learner declares no joint table.
        """
        raise NotImplementedError(f"agent={self.name} declares no joint Q table (has_joint_q)")

    def objectives(self, member: int = 0) -> dict[str, float]:
        """The exact objectives of member ``member``'s current value estimates (prediction).

        What a ``kind = "prediction"`` learner is scored by: at least ``"value_error"``, the
        ``VE`` of its values against the exact ``v_pi`` (``deepnoma.agents.prediction`` adds
        the Bellman errors and the distances to the fixed points). The trainer logs each as
        ``eval/<key>`` every ``train.eval_every`` batches and writes the last into
        ``metrics.json``.

        Raises:
            NotImplementedError: For a control learner.
        """
        raise NotImplementedError(f"agent={self.name} is a {self.kind} learner: no objectives")

    def prediction_reference(self) -> dict[str, Any]:
        """What a prediction learner's objectives are measured against (JSON types).

        The target and behaviour policies, the weighting, the features and the objectives'
        values at the reference weights (the best approximation, the fixed points); written
        into ``metrics.json`` beside the objectives. The default: nothing.
        """
        return {}

    def nonfinite(self, member: int = 0) -> str | None:
        """The first of member ``member``'s learned quantities holding NaN or infinity.

        By its ``state_dict`` key path; None when every floating tensor is finite. The
        trainer asks before every checkpoint, so a diverged learner never overwrites the last
        good one.
        """
        return first_nonfinite(self.state_dict(member), "")


class SeedLearner(LearnerSpec, ABC):
    """A learner written for one seed; ``make_agent`` stacks K of them into an ``Agent``.

    The same declarations as ``Agent`` (``LearnerSpec``) and the one-seed forms of its
    methods: ``update`` returns one metrics dict, ``state_dict``, ``load_state_dict``,
    ``greedy_policy``, ``tables`` and ``joint_q`` take no member. ``SeedStack`` calls the K
    members in turn, each on its rows, so each stays bit-identical to its run alone; a class
    that can do better for K seeds returns an ``Agent`` of its own from ``ensemble``. It is
    built as ``Learner(cfg, sim, seed)``: its hyper-parameters, the simulator it acts in and
    its seed.
    """

    _contract: ClassVar[bool] = True
    policy: TensorDictModuleBase

    @classmethod
    def ensemble(
        cls, members: list[SeedLearner], batch_size: int, exact: bool = True
    ) -> Agent | None:
        """K ``members`` run as one ``Agent`` that is not a plain in-turn stack, or None.

        With ``exact`` only an ensemble whose members stay bit-identical to their runs alone
        qualifies; ``exact=False`` (``train.fuse_networks``) admits one that rounds
        differently (the deep learners' vmapped networks). The default: None, the members
        run in turn (``SeedStack``).
        """
        return None

    @abstractmethod
    def set_progress(self, frames: int) -> dict[str, float]:
        """Update schedules for ``frames`` env steps collected; returns their values."""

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
        """The generators ``policy`` draws from while it explores (``policy.generator``)."""
        generator = getattr(self.policy, "generator", None)
        return [generator] if isinstance(generator, torch.Generator) else []

    def tables(self) -> dict[str, torch.Tensor]:
        """The learned tables, saved beside the run for inspection."""
        return {}

    def joint_q(self) -> torch.Tensor:
        """The learned values as a ``[G^N, A^N]`` table (see ``Agent.joint_q``).

        Raises:
            NotImplementedError: If the learner declares no joint table.
        """
        raise NotImplementedError(f"agent={self.name} declares no joint Q table (has_joint_q)")

    def objectives(self) -> dict[str, float]:
        """The exact objectives of the values (see ``Agent.objectives``; prediction only).

        Raises:
            NotImplementedError: For a control learner.
        """
        raise NotImplementedError(f"agent={self.name} is a {self.kind} learner: no objectives")

    def prediction_reference(self) -> dict[str, Any]:
        """See ``Agent.prediction_reference``."""
        return {}

    def nonfinite(self) -> str | None:
        """The first learned quantity holding NaN or infinity (see ``Agent.nonfinite``)."""
        return first_nonfinite(self.state_dict(), "")


def member_rows(k: int, batch_size: int) -> list[slice]:
    """The row blocks of K members in a ``[K * B]`` batch: member k's are ``k B .. (k+1) B - 1``."""
    return [slice(i * batch_size, (i + 1) * batch_size) for i in range(k)]


class StackedPolicy(TensorDictModuleBase):
    """K policies, each acting on its own ``B`` rows of a ``[K * B]`` tensordict.

    Args:
        policies: The members' exploring policies, in stacking order.
        batch_size: B, the copies of each member.
    """

    def __init__(self, policies: list[TensorDictModuleBase], batch_size: int) -> None:
        super().__init__()
        self.policies = torch.nn.ModuleList(policies)
        self.batch_size = batch_size
        self.in_keys = list(policies[0].in_keys)
        self.out_keys = list(policies[0].out_keys)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Write every policy's ``out_keys`` for its rows; returns the same tensordict."""
        b = self.batch_size
        parts = [policy(tensordict[k * b : (k + 1) * b]) for k, policy in enumerate(self.policies)]
        for key in self.out_keys:
            tensordict.set(key, torch.cat([part.get(key) for part in parts]))
        return tensordict


class SeedStack(Agent):
    """K ``SeedLearner`` members as one ``Agent``: each acts on its rows and updates in turn.

    With one member its policy is the member's own (nothing wraps it). Every per-member
    method is the member's own.

    Args:
        members: The K learners, in stacking order.
        batch_size: B, each member's env copies.
    """

    _container: ClassVar[bool] = True  # its declarations are its members' (set per instance)

    def __init__(self, members: Sequence[SeedLearner], batch_size: int) -> None:
        self.members = list(members)
        self.n_members = len(self.members)
        self.batch_size = batch_size
        lead = self.members[0]
        # The registry's declarations are the members' own.
        self.name, self.label = lead.name, lead.label  # type: ignore[misc]
        self.has_joint_q, self.reads = lead.has_joint_q, lead.reads  # type: ignore[misc]
        self.kind, self.learns = lead.kind, lead.learns  # type: ignore[misc]
        self.policy = (
            lead.policy
            if self.n_members == 1
            else StackedPolicy([m.policy for m in self.members], batch_size)
        )

    def set_progress(self, frames: int) -> dict[str, float]:
        """Every member's schedules at ``frames`` (they share their progress); the first's."""
        values = [m.set_progress(frames) for m in self.members]
        return values[0]

    def update(self, batch: TensorDictBase) -> list[dict[str, float]]:
        """Each member's update on its rows, in stacking order."""
        if self.n_members == 1:
            return [self.members[0].update(batch)]
        rows = member_rows(self.n_members, self.batch_size)
        return [m.update(batch[r]) for m, r in zip(self.members, rows, strict=True)]

    def greedy_policy(self, member: int = 0) -> TensorDictModuleBase:
        """Member ``member``'s greedy policy."""
        return self.members[member].greedy_policy()

    def state_dict(self, member: int = 0) -> dict[str, Any]:
        """Member ``member``'s state."""
        return self.members[member].state_dict()

    def load_state_dict(self, state: dict[str, Any], member: int = 0) -> None:
        """Restore member ``member``."""
        self.members[member].load_state_dict(state)

    def generators(self, member: int | None = None) -> list[Stream]:
        """Member ``member``'s exploration generators (every member's when None)."""
        chosen = self.members if member is None else [self.members[member]]
        return [g for m in chosen for g in m.generators()]

    def tables(self, member: int = 0) -> dict[str, torch.Tensor]:
        """Member ``member``'s tables."""
        return self.members[member].tables()

    def joint_q(self, member: int = 0) -> torch.Tensor:
        """Member ``member``'s joint table."""
        return self.members[member].joint_q()

    def objectives(self, member: int = 0) -> dict[str, float]:
        """Member ``member``'s objectives."""
        return self.members[member].objectives()

    def prediction_reference(self) -> dict[str, Any]:
        """The first member's reference (the members share their target)."""
        return self.members[0].prediction_reference()

    def nonfinite(self, member: int = 0) -> str | None:
        """Member ``member``'s first non-finite quantity."""
        return self.members[member].nonfinite()


def first_nonfinite(tree: Any, path: str) -> str | None:
    """The key path of the first floating tensor in ``tree`` holding NaN or infinity."""
    if isinstance(tree, torch.Tensor):
        if tree.is_floating_point() and not bool(torch.isfinite(tree).all()):
            return path or "state"
        return None
    items: Iterable[tuple[Any, Any]]
    if isinstance(tree, dict):
        items = tree.items()
    elif isinstance(tree, (list, tuple)):
        items = enumerate(tree)
    else:
        return None
    for key, value in items:
        found = first_nonfinite(value, f"{path}.{key}" if path else str(key))
        if found is not None:
            return found
    return None


class CounterStream:
    """A counter-based stream of float32 uniforms: a pure function of a key and a draw count.

    Draw ``t`` of the stream with key ``k`` is ``counter_words(k, t, L)`` (the splitmix64
    construction the env's per-copy streams use), each word's top 24 bits read as a uniform
    ``j / 2^24`` in ``[0, 1)``, exactly representable in float32. Its whole state is the draw
    count, so a compiled loop that holds the same count draws the same numbers
    (``deepnoma.compiled``). It offers ``get_state`` and ``set_state`` as a
    ``torch.Generator`` does, so everything that saves, restores or probes a policy's
    generators treats both alike.

    Args:
        seed: The stream's seed (its key is ``mix64(seed mod 2^63)``).
        device: Device of the state and the draws.
    """

    def __init__(self, seed: int, device: torch.device | str = "cpu") -> None:
        from deepnoma.envs.streams import mix64

        raw = torch.tensor([int(seed) & (2**63 - 1)], dtype=torch.long, device=device)
        self.key = mix64(raw)
        self.counter = torch.zeros(1, dtype=torch.long, device=device)

    def get_state(self) -> torch.Tensor:
        """The draw count, ``[1]`` int64 (a copy)."""
        return self.counter.clone()

    def set_state(self, state: torch.Tensor) -> None:
        """Continue from a count ``get_state`` returned."""
        self.counter.copy_(state.to(self.counter.device).reshape(1))

    def draw(self, n: int) -> torch.Tensor:
        """The next draw's ``n`` uniforms: ``[n]`` float32 in ``[0, 1)``."""
        from deepnoma.envs.streams import counter_words

        words = counter_words(self.key, self.counter, n)[0]
        self.counter += 1
        return counter_uniforms(words)


def counter_uniforms(words: torch.Tensor) -> torch.Tensor:
    """Float32 uniforms ``j / 2^24`` from the top 24 bits of int64 words (any shape)."""
    top = torch.bitwise_right_shift(words, 40).bitwise_and_((1 << 24) - 1)
    return top.to(torch.float32) * (2.0**-24)


Stream = torch.Generator | CounterStream
"""What an exploring policy draws from: a torch generator, or a ``CounterStream``."""


class EpsilonGreedy(TensorDictModuleBase):
    """Epsilon-greedy over the allowed moves for K members, each from its own generator.

    The rows of a ``[K * B]`` batch are K blocks of B (member k's rows ``k B .. (k+1) B - 1``).
    Member k draws its numbers for its block from ``generators[k]`` in the order a K = 1
    policy draws them, so its stream is the same whether it runs alone or stacked. With
    probability ``epsilon`` a unit (the whole joint action when ``per_uav`` is False, each
    UAV's move when True) is replaced by a uniform draw among its allowed moves. The numbers
    drawn per call do not depend on epsilon, so a resumed run draws the same stream.

    Args:
        greedy: Maps a ``[K * B]`` tensordict to greedy actions ``[K * B, N]``.
        in_keys: Keys ``greedy`` reads (for TorchRL's bookkeeping).
        per_uav: Explore each UAV independently (decentralized learners).
        seeds: One seed per member.
        device: Device of the generators (the env's).
        streams: ``"torch"`` (a ``torch.Generator`` per member) or ``"counter"`` (a
            ``CounterStream`` per member: what sequential learners draw, so that their
            compiled loop draws the same numbers). A counter stream's call is one draw of
            ``rows + coins`` uniforms, the moves' first.
    """

    def __init__(
        self,
        greedy: Callable[[TensorDictBase], torch.Tensor],
        in_keys: list[Any],
        per_uav: bool,
        seeds: Sequence[int],
        device: torch.device | str = "cpu",
        streams: Literal["torch", "counter"] = "torch",
    ) -> None:
        super().__init__()
        self.in_keys = list(in_keys)
        # tensordict's setter annotates the keys as Tuple[str] (one-element tuples).
        self.out_keys = [("agents", "action")]  # type: ignore[list-item]
        self.greedy = greedy
        self.per_uav = per_uav
        self.epsilon = 1.0
        self.streams = streams
        self.generators: list[Stream] = []
        for seed in seeds:
            if streams == "counter":
                self.generators.append(CounterStream(int(seed), device))
                continue
            generator = torch.Generator(device=device)
            generator.manual_seed(int(seed))
            self.generators.append(generator)

    def draws(self, mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """One call's random numbers for ``[K * B, N, A]`` masks, each block from its member.

        Returns:
            ``uniform [K * B * N]`` (one per UAV row of the mask: the random moves) and
            ``coin`` (``[K * B, N]`` per UAV or ``[K * B]`` per joint action: whether to
            explore). Member k's parts are the contiguous k-th K-th of each, drawn
            ``uniform`` first.
        """
        k = len(self.generators)
        uniform = torch.empty(mask.shape[:-1].numel(), device=mask.device)
        coin = torch.empty(mask.shape[:-1] if self.per_uav else mask.shape[:-2], device=mask.device)
        for generator, u, c in zip(
            self.generators, uniform.view(k, -1).unbind(0), coin.view(k, -1).unbind(0), strict=True
        ):
            if isinstance(generator, CounterStream):
                drawn = generator.draw(u.numel() + c.numel())
                u.copy_(drawn[: u.numel()])
                c.copy_(drawn[u.numel() :])
                continue
            # torch.rand is uniform_ on a new tensor: a view draws what a K = 1 policy draws.
            u.uniform_(generator=generator)
            c.uniform_(generator=generator)
        return uniform, coin

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Write ``("agents", "action")`` ``[K * B, N]``; returns the same tensordict."""
        mask = tensordict.get(("agents", "action_mask"))
        greedy = self.greedy(tensordict)
        uniform, coin = self.draws(mask)
        action = explore_or_exploit(mask, greedy, uniform, coin, self.epsilon, self.per_uav)
        tensordict.set(("agents", "action"), action)
        return tensordict


class GreedyPolicy(TensorDictModuleBase):
    """A deterministic greedy policy, for evaluation.

    Args:
        greedy: Maps a tensordict to greedy actions ``[..., N]``.
        in_keys: Keys ``greedy`` reads.
    """

    def __init__(self, greedy: Callable[[TensorDictBase], torch.Tensor], in_keys: list[Any]):
        super().__init__()
        self.in_keys = list(in_keys)
        # tensordict's setter annotates the keys as Tuple[str] (one-element tuples).
        self.out_keys = [("agents", "action")]  # type: ignore[list-item]
        self.greedy = greedy

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Write the greedy ``("agents", "action")``; returns the same tensordict."""
        tensordict.set(("agents", "action"), self.greedy(tensordict))
        return tensordict
