"""Machinery shared by the deep Q-learners (``dqn``, ``idqn``, ``vdn``, ``qmix``).

Every learner here is a TorchRL value network (a ``TensorDictSequential`` ending in a masked
``QValueModule``), a ``MaskedEGreedy`` for exploration, and a TorchRL loss (``DQNLoss`` or
``QMixerLoss``). ``DeepQLearner`` owns the rest, identical for all four:

* a replay buffer of single transitions (``TensorDictReplayBuffer`` over a ``LazyTensorStorage``
  on the env's device, with its own sampling generator), fed ``batch.reshape(-1)``;
* optional n-step returns (TorchRL's ``MultiStepTransform``; its look-back window of the
  previous batch is part of the checkpoint);
* reward normalization at the loss input (``RunningMoments`` or a fixed affine map);
* Adam, gradient-norm clipping, soft or hard target updates (``SoftUpdate`` / ``HardUpdate``);
* the epsilon schedule (``deepnoma.schedules.epsilon_at``) written into the ``MaskedEGreedy``'s
  ``eps`` buffer, so epsilon is a pure function of the frames collected;
* its own generators, all seeded from the learner's seed: weight initialization
  (``init_linear_params_``), exploration and replay sampling. Nothing draws from or reseeds
  torch's global generator, so a run does not depend on what ran before it in the process;
* ``state_dict`` with weights, target weights, optimizer, replay contents and generators,
  counters and statistics, so that a resumed run is bit-identical on CPU.

The task is continuing: episodes end by truncation only, ``terminated`` is always False, and
the TD targets bootstrap through truncation (the collector stores the pre-reset observation
under ``"next"``). An n-step window stops at a truncation and bootstraps from there with
``gamma ** m`` (``steps_to_next_obs = m``).
"""

from __future__ import annotations

import math
import warnings
from abc import abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from pydantic import BaseModel
from tensordict import NestedKey, TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase, TensorDictSequential
from torch import nn
from torchrl.data import LazyTensorStorage, RandomSampler, TensorDictReplayBuffer
from torchrl.envs.transforms import MultiStepTransform
from torchrl.envs.utils import ExplorationType, exploration_type
from torchrl.modules import MultiAgentMLP, QValueModule
from torchrl.objectives import HardUpdate, LossModule, QMixerLoss, SoftUpdate, ValueEstimators

from deepnoma.agents.base import Agent, SeedLearner
from deepnoma.agents.fused_deep import FusedDeepQ
from deepnoma.config.schema import DeepQConfig, ScenarioConfig, TrainConfig
from deepnoma.envs.simulator import NomaSimulator
from deepnoma.errors import CheckpointError
from deepnoma.policies import sample_masked
from deepnoma.schedules import epsilon_at

__all__ = [
    "ACTIVATIONS",
    "AGENT_OBS_KEYS",
    "DONE_KEYS",
    "DeepQLearner",
    "DeepQParts",
    "DemandEncoder",
    "MaskedEGreedy",
    "OnDevice",
    "RunningMoments",
    "ValueDecompositionLearner",
    "agent_greedy",
    "agent_q_network",
    "concat_module",
    "demand_encoder",
    "discount_sum",
    "init_linear_params_",
    "learner_seeds",
    "next_keys",
    "with_demand",
]

ACTIVATIONS: dict[str, type[nn.Module]] = {"relu": nn.ReLU, "tanh": nn.Tanh, "elu": nn.ELU}
"""``DeepQConfig.activation`` names and their torch modules."""

AGENT_OBS_KEYS: list[NestedKey] = [("agents", "observation"), ("agents", "action_mask")]
"""What a per-UAV Q-network reads."""
DONE_KEYS: list[NestedKey] = [("next", "done"), ("next", "terminated"), ("next", "truncated")]
"""End-of-episode flags every learner stores (``terminated`` is always False here)."""

# Keys MultiStepTransform adds that the losses do not read (dropped before storage).
_MULTISTEP_EXTRAS = ("gamma", "nonterminal", ("next", "original_reward"))


def discount_sum(steps: torch.Tensor, gamma: float) -> torch.Tensor:
    """``sum_{k < m} gamma^k = (1 - gamma^m) / (1 - gamma)`` for step counts ``m`` (any shape)."""
    steps = steps.to(torch.float64)
    if gamma == 1.0:
        return steps
    return (1.0 - gamma**steps) / (1.0 - gamma)


def learner_seeds(seed: int) -> tuple[int, int]:
    """Seeds of a deep learner's weight-initialization and exploration generators.

    Derived from ``seed`` (which seeds replay sampling itself) through ``np.random.SeedSequence``,
    so the three streams are independent.
    """
    init_seed, explore_seed = np.random.SeedSequence([seed, 1]).generate_state(2)
    return int(init_seed), int(explore_seed)


@torch.no_grad()
def init_linear_params_(module: nn.Module, generator: torch.Generator) -> None:
    """Redraw every weight and bias of ``module`` from ``generator``, in place.

    The distribution is torch's default for ``nn.Linear`` and ``nn.Conv*d`` (Kaiming-uniform
    with ``a = sqrt(5)`` for the weight, which is ``U(-1/sqrt(fan_in), 1/sqrt(fan_in))``, and the
    same bounds for the bias), so only the source of randomness changes: the learner's own
    generator instead of torch's global one. TorchRL's networks (``MLP``, ``MultiAgentMLP`` with
    its stacked parameters ``[..., out, in]``, ``QMixer``'s hypernetworks, dueling heads) and the
    demand encoders are made of such layers. Parameters are visited in ``named_parameters``
    order, so the draws are reproducible.

    Args:
        module: The network; every parameter must be a ``<layer>.weight`` of at least 2 dims or
            the ``<layer>.bias`` beside one.
        generator: The generator to draw from (on the parameters' device).

    Raises:
        TypeError: If a parameter is neither, so that a new kind of layer is not silently given
            a linear layer's initialization.
    """
    params = dict(module.named_parameters())
    # A convolution's fan-in is its input channels times its kernel, torch's default too.
    conv_fan_in = {
        id(p): m.weight[0].numel()
        for m in module.modules()
        if isinstance(m, nn.modules.conv._ConvNd)
        for p in m.parameters(recurse=False)
    }
    for name, param in params.items():
        stem, _, leaf = name.rpartition(".")
        weight = param if leaf == "weight" else params.get(f"{stem}.weight")
        if leaf not in ("weight", "bias") or weight is None or weight.ndim < 2:
            raise TypeError(
                f"init_linear_params_: parameter {name!r} {tuple(param.shape)} is not a linear "
                "layer's weight or bias; initialize it explicitly from the learner's generator"
            )
        fan_in = conv_fan_in.get(id(param), weight.shape[-1])
        bound = 1.0 / math.sqrt(fan_in) if fan_in > 0 else 0.0
        param.uniform_(-bound, bound, generator=generator)


class MaskedEGreedy(TensorDictModuleBase):
    """Epsilon-greedy over the allowed actions, drawing from its own generator.

    TorchRL's ``EGreedyModule`` draws from torch's global generator; this one keeps the same
    semantics (a unit's greedy action is replaced, with probability ``eps``, by a uniform draw
    among the actions its mask allows; no exploration under a deterministic interaction type)
    with a ``torch.Generator`` the learner owns and checkpoints. The numbers drawn per call do
    not depend on ``eps``.

    Args:
        action_key: The greedy action ``[...]`` (int64) it overwrites, e.g. ``"joint_action"``
            ``[B]`` or ``("agents", "action")`` ``[B, N]``.
        mask_key: Its mask ``[..., A]`` (bool).
        eps: Initial epsilon (the schedule overwrites the ``eps`` buffer).
        seed: Seed of the exploration generator.
        device: Device of the generator and buffer.
    """

    eps: torch.Tensor  # a buffer (register_buffer): typed, where nn.Module's getattr is not

    def __init__(
        self,
        action_key: NestedKey,
        mask_key: NestedKey,
        eps: float,
        seed: int,
        device: torch.device,
    ) -> None:
        super().__init__()
        # tensordict's in_keys/out_keys setters take list[str | tuple[str]] (one-element tuples).
        self.in_keys = [action_key, mask_key]  # type: ignore[list-item]
        self.out_keys = [action_key]  # type: ignore[list-item]
        self.action_key, self.mask_key = action_key, mask_key
        self.register_buffer("eps", torch.tensor(float(eps), device=device))
        self.generator = torch.Generator(device=device)
        self.generator.manual_seed(seed)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Overwrite the explored entries of ``action_key``; returns the same tensordict."""
        if exploration_type() not in (ExplorationType.RANDOM, None):
            return tensordict
        action = tensordict.get(self.action_key)
        random = sample_masked(tensordict.get(self.mask_key), self.generator)
        coin = torch.rand(action.shape, generator=self.generator, device=action.device)
        tensordict.set(self.action_key, torch.where(coin < self.eps, random, action))
        return tensordict


def _map_tensors(tree: Any, fn: Any) -> Any:
    """``fn`` applied to every tensor of a nested dict, the structure kept."""
    if isinstance(tree, torch.Tensor):
        return fn(tree)
    if isinstance(tree, dict):
        out = type(tree)((k, _map_tensors(v, fn)) for k, v in tree.items())
        # A TensorDict's state_dict keeps its batch size in the dict's ``_metadata`` attribute.
        if hasattr(out, "__dict__"):  # a plain dict (an empty buffer's state) has none
            out.__dict__.update(tree.__dict__)
        return out
    return tree


def _own_storage(t: torch.Tensor) -> torch.Tensor:
    """``t``, copied when it is a view of a larger storage (so that saving it saves ``t`` only)."""
    return t.clone() if t.untyped_storage().nbytes() > t.nbytes else t


def _trim_replay_state(state: dict[str, Any]) -> dict[str, Any]:
    """A replay buffer's ``state_dict`` with only the written rows of its storage.

    ``LazyTensorStorage`` preallocates ``buffer_size`` rows with ``torch.empty``: saving the
    rows never written would bloat checkpoints with uninitialized bytes (and make two runs that
    learned identically differ in them).
    """
    storage = state.get("_storage")
    if not isinstance(storage, dict) or storage.get("_storage") is None:
        return state
    n = int(storage["_len"])
    rows = _map_tensors(storage["_storage"], lambda t: t[:n].clone())
    return {**state, "_storage": {**storage, "_storage": rows}}


def _pad_replay_state(state: dict[str, Any], capacity: int) -> dict[str, Any]:
    """Undo ``_trim_replay_state``: zero rows up to ``capacity`` (they are never read)."""
    storage = state.get("_storage")
    if not isinstance(storage, dict) or storage.get("_storage") is None:
        return state

    def pad(t: torch.Tensor) -> torch.Tensor:
        missing = capacity - t.shape[0]
        return torch.cat([t, t.new_zeros((missing, *t.shape[1:]))]) if missing > 0 else t

    return {**state, "_storage": {**storage, "_storage": _map_tensors(storage["_storage"], pad)}}


def next_keys(keys: list[NestedKey]) -> list[NestedKey]:
    """The ``("next", ...)`` counterparts of root keys."""
    return [("next", *_as_tuple(k)) for k in keys]


class DemandEncoder(nn.Module):
    """The demand map ``[..., Nx, Ny]`` to a feature vector ``[..., F]``.

    ``"mlp"``: the flattened map through one linear layer. ``"cnn"``: two 3x3 convolutions
    (``C = 8`` channels, the second of stride 2, so that a feature sees a 5x5 neighbourhood),
    then a linear layer. Both end in the activation.

    Args:
        kind: ``"mlp"`` or ``"cnn"``.
        nx: Grid width.
        ny: Grid height.
        features: ``F``.
        activation: Activation module class.
        device: Device of the parameters.
    """

    def __init__(
        self,
        kind: str,
        nx: int,
        ny: int,
        features: int,
        activation: type[nn.Module],
        device: torch.device,
    ) -> None:
        super().__init__()
        self.kind, self.nx, self.ny, self.features = kind, nx, ny, features
        if kind == "mlp":
            self.net = nn.Sequential(nn.Linear(nx * ny, features, device=device), activation())
        else:
            c = 8
            down = ((nx + 1) // 2) * ((ny + 1) // 2)
            self.net = nn.Sequential(
                nn.Conv2d(1, c, 3, padding=1, device=device),
                activation(),
                nn.Conv2d(c, c, 3, stride=2, padding=1, device=device),
                activation(),
                nn.Flatten(),
                nn.Linear(c * down, features, device=device),
                activation(),
            )

    def forward(self, demand: torch.Tensor) -> torch.Tensor:
        """``[..., Nx, Ny]`` float to ``[..., F]``."""
        lead = demand.shape[:-2]
        x = (
            demand.reshape(-1, 1, self.nx, self.ny)
            if self.kind == "cnn"
            else demand.reshape(-1, self.nx * self.ny)
        )
        return self.net(x).reshape(*lead, self.features)


class _WithFeatures(nn.Module):
    """Each UAV's observation ``[..., N, D]`` with the shared features ``[..., F]`` appended."""

    def forward(self, obs: torch.Tensor, features: torch.Tensor) -> torch.Tensor:
        """``[..., N, D]`` and ``[..., F]`` to ``[..., N, D + F]``."""
        shared = features.unsqueeze(-2).expand(*obs.shape[:-1], features.shape[-1])
        return torch.cat([obs, shared], dim=-1)


class _Concat(nn.Module):
    """Two ``[..., D1]`` and ``[..., D2]`` inputs as one ``[..., D1 + D2]``."""

    def forward(self, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        """Concatenate along the last dimension."""
        return torch.cat([a, b], dim=-1)


def concat_module(in_keys: list[NestedKey], out_key: NestedKey) -> TensorDictModule:
    """A module writing ``out_key``, the concatenation of two keys along the last dimension."""
    return TensorDictModule(_Concat(), in_keys=in_keys, out_keys=[out_key])


def demand_encoder(cfg: DeepQConfig, sim: NomaSimulator) -> TensorDictModule | None:
    """The module ``"demand"`` -> ``"demand_features"`` ``[..., F]``, or None without a map.

    The map is in the env's observations when ``scenario.observation.demand`` is not
    ``"none"``; ``cfg.encoder`` picks the encoder and ``cfg.encoder_features`` its width.
    """
    if sim.scenario.observation.demand == "none":
        return None
    net = DemandEncoder(
        cfg.encoder,
        sim.nx,
        sim.ny,
        cfg.encoder_features,
        ACTIVATIONS[cfg.activation],
        sim.device,
    )
    return TensorDictModule(net, in_keys=["demand"], out_keys=["demand_features"])


def with_demand(keys: list[NestedKey], sim: NomaSimulator) -> list[NestedKey]:
    """``keys`` plus ``"demand"`` when the scenario publishes the demand map."""
    return [*keys, "demand"] if sim.scenario.observation.demand != "none" else list(keys)


def agent_q_network(cfg: DeepQConfig, sim: NomaSimulator) -> TensorDictSequential:
    """Per-UAV Q-network with shared parameters and the masked greedy choice.

    A ``MultiAgentMLP`` (``share_params=True``, decentralized) maps each UAV's observation
    ``("agents", "observation")`` ``[..., N, 2 + 3N]`` (own position, all positions, one-hot
    id: the id lets one set of weights act differently per UAV) to
    ``("agents", "action_value")`` ``[..., N, A]``; a ``QValueModule`` masked by
    ``("agents", "action_mask")`` writes ``("agents", "action")`` ``[..., N]`` and
    ``("agents", "chosen_action_value")`` ``[..., N, 1]`` (the masked max).

    With a demand map in the observations (``scenario.observation.demand``), a
    ``DemandEncoder`` maps ``"demand"`` ``[..., Nx, Ny]`` to ``F`` features, appended to every
    UAV's observation before the shared MLP.

    Args:
        cfg: Widths (``hidden``), ``activation`` and the demand encoder's settings.
        sim: The simulator (sizes, device).

    Returns:
        The value network, for the loss and (with exploration appended) for the collector.
    """
    encoder = demand_encoder(cfg, sim)
    extra = 0 if encoder is None else cfg.encoder_features
    net = MultiAgentMLP(
        n_agent_inputs=sim.observation_dim + extra,
        n_agent_outputs=sim.n_actions,
        n_agents=sim.n_uavs,
        centralized=False,
        share_params=True,
        num_cells=list(cfg.hidden),
        activation_class=ACTIVATIONS[cfg.activation],
        device=sim.device,
    )
    inputs: list[TensorDictModule] = []
    obs_key: NestedKey = ("agents", "observation")
    if encoder is not None:
        inputs = [
            encoder,
            TensorDictModule(
                _WithFeatures(),
                in_keys=[obs_key, "demand_features"],
                out_keys=[("agents", "features")],
            ),
        ]
        obs_key = ("agents", "features")
    return TensorDictSequential(
        *inputs,
        TensorDictModule(net, in_keys=[obs_key], out_keys=[("agents", "action_value")]),
        agent_greedy(),
    )


def agent_greedy() -> QValueModule:
    """Each UAV's masked greedy choice over ``("agents", "action_value")`` ``[..., N, A]``.

    Writes ``("agents", "action")`` ``[..., N]`` and ``("agents", "chosen_action_value")``
    ``[..., N, 1]``, among the moves ``("agents", "action_mask")`` allows.
    """
    return QValueModule(
        action_space="categorical",
        action_value_key=("agents", "action_value"),
        action_mask_key=("agents", "action_mask"),
        out_keys=[
            ("agents", "action"),
            ("agents", "action_value"),
            ("agents", "chosen_action_value"),
        ],
    )


class RunningMoments:
    """Exact running mean and variance of every value seen (Chan et al.'s pairwise update).

    The statistics are cumulative, not exponentially weighted: they converge as data
    accumulates, so the normalized targets they define become stationary.

    Args:
        device: Device of the float64 statistics (the rewards' device: no host sync).
    """

    def __init__(self, device: torch.device) -> None:
        self.count = torch.zeros((), dtype=torch.float64, device=device)
        self.mean = torch.zeros((), dtype=torch.float64, device=device)
        self.m2 = torch.zeros((), dtype=torch.float64, device=device)

    def update(self, x: torch.Tensor) -> None:
        """Fold in every element of ``x`` (any shape)."""
        x = x.detach().to(torch.float64).reshape(-1)
        n = x.numel()
        if n == 0:
            return
        batch_mean = x.mean()
        batch_m2 = ((x - batch_mean) ** 2).sum()
        total = self.count + n
        delta = batch_mean - self.mean
        self.mean = self.mean + delta * (n / total)
        self.m2 = self.m2 + batch_m2 + delta**2 * (self.count * n / total)
        self.count = total

    @property
    def std(self) -> torch.Tensor:
        """Population standard deviation (0 before two values were seen), float64 scalar."""
        return (self.m2 / self.count.clamp_min(1.0)).sqrt()

    def state_dict(self) -> dict[str, torch.Tensor]:
        """Count, mean and sum of squared deviations."""
        return {"count": self.count.clone(), "mean": self.mean.clone(), "m2": self.m2.clone()}

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        """Restore ``state_dict()``."""
        dev = self.count.device
        self.count, self.mean, self.m2 = (state[k].to(dev).clone() for k in ("count", "mean", "m2"))


class OnDevice(TensorDictModuleBase):
    """Runs a policy on its own device for callers whose tensordicts live elsewhere.

    The test scenario (``run_test``) steps a CPU env; a learner trained on ``cuda`` acts there
    through this wrapper, which moves the input to ``device`` and the action back.

    Args:
        module: The policy; writes ``("agents", "action")``.
        device: The policy's device.
    """

    def __init__(self, module: TensorDictModuleBase, device: torch.device) -> None:
        super().__init__()
        self.module = module
        self.device = device
        self.in_keys = list(module.in_keys)
        # tensordict's out_keys setter takes list[str | tuple[str]] (one-element tuples).
        self.out_keys = [("agents", "action")]  # type: ignore[list-item]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Write ``("agents", "action")`` ``[..., N]`` on ``tensordict``'s device."""
        if tensordict.device == self.device:
            return self.module(tensordict)
        out = self.module(tensordict.select(*self.in_keys).to(self.device))
        tensordict.set(("agents", "action"), out.get(("agents", "action")).to(tensordict.device))
        return tensordict


@dataclass
class DeepQParts:
    """What a concrete learner builds; ``DeepQLearner`` wires the rest around it.

    The loss is built by ``make_loss`` from ``networks`` so that the same loss can be built
    again around other copies of them: ``deepnoma.agents.fused_deep`` builds it around the
    K seeds' networks stacked into one vmapped ensemble.

    Attributes:
        networks: The value networks the loss trains, in ``make_loss``'s argument order; the
            first acts: it writes the greedy action (the key ``explore`` overwrites).
        make_loss: Builds the TorchRL loss (its keys set) around networks given in that
            order; it owns their online parameters and makes the target copies.
        explore: The ``MaskedEGreedy`` after the acting network (its ``eps`` is set by the
            schedule).
        decode: Parameter-free modules after exploration that turn its action into
            ``("agents", "action")`` (empty when the acting network writes it already).
        keys: Entries of a collector batch the loss needs; only these are stored.
        reward_key: The reward the learner optimizes (under ``"next"``), e.g. ``"reward"``.
    """

    networks: tuple[TensorDictModuleBase, ...]
    make_loss: Callable[..., LossModule]
    explore: MaskedEGreedy
    decode: tuple[TensorDictModuleBase, ...]
    keys: list[NestedKey]
    reward_key: NestedKey


class DeepQLearner(SeedLearner):
    """Replay, n-step returns, reward normalization, optimizer and target nets for deep Q.

    Subclasses implement ``_build`` (networks, exploration via ``egreedy``, loss) and may
    extend ``_loss_input`` (e.g. per-agent done keys). Every random number comes from the
    learner's own generators, seeded from ``seed`` (``learner_seeds``): the weights are redrawn
    by ``init_linear_params_`` once the loss exists (then copied to the target network), the
    exploration draws from the ``MaskedEGreedy``'s generator and replay sampling from the
    buffer's; all three are checkpointed.

    Args:
        cfg: Hyper-parameters.
        sim: The simulator the agent acts in (sizes and device).
        seed: The learner's seed (replay sampling; initialization and exploration derive
            theirs from it).
    """

    def __init__(self, cfg: DeepQConfig, sim: NomaSimulator, seed: int) -> None:
        self.cfg = cfg
        self.device = sim.device
        self.n_uavs, self.n_actions = sim.n_uavs, sim.n_actions
        init_seed, self._explore_seed = learner_seeds(seed)
        # torch's layers draw a default initialization from the global generator as they are
        # built; those draws are discarded (redrawn below) and the global state put back.
        cuda = [self.device] if self.device.type == "cuda" else []
        with torch.random.fork_rng(devices=cuda):
            parts = self._build(sim)
        self.parts = parts
        self.loss = parts.make_loss(*parts.networks)
        self.explore = parts.explore
        acting = parts.networks[0]
        self.policy = TensorDictSequential(acting, parts.explore, *parts.decode)
        self._greedy = TensorDictSequential(acting, *parts.decode) if parts.decode else acting
        self.keys = list(parts.keys)
        self.reward_key = parts.reward_key
        self.loss.make_value_estimator(ValueEstimators.TD0, gamma=cfg.gamma)
        self._configure_loss(self.loss)
        init_generator = torch.Generator(device=self.device)
        init_generator.manual_seed(init_seed)
        # The loss holds the online parameters the policy shares (redrawn in place) and
        # target copies made at its construction, which the target updater's init_ refreshes.
        init_linear_params_(self.loss, init_generator)
        self.params = [p for p in self.loss.parameters() if p.requires_grad]
        self.optimizer = torch.optim.Adam(self.params, lr=cfg.lr)
        self.target_updater = self.target_updater_for(self.loss)
        with warnings.catch_warnings():
            # TorchRL warns that the targets were copied once already; copy the redrawn weights.
            warnings.filterwarnings("ignore", "Updated already initialized")
            self.target_updater.init_()
        generator = torch.Generator(device=self.device)
        generator.manual_seed(seed)
        self.replay = TensorDictReplayBuffer(
            storage=LazyTensorStorage(cfg.buffer_size, device=self.device),
            sampler=RandomSampler(),
            batch_size=cfg.batch_size,
            generator=generator,
        )
        self.multistep = (
            MultiStepTransform(cfg.n_steps, cfg.gamma, reward_keys=[self.reward_key])
            if cfg.n_steps > 1
            else None
        )
        self.reward_moments = RunningMoments(self.device)
        self.frames = 0
        self.gradient_steps = 0

    # ------------------------------------------------------------------ subclass hooks
    @abstractmethod
    def _build(self, sim: NomaSimulator) -> DeepQParts:
        """Networks, exploration module and loss for ``sim``."""

    def _configure_loss(self, loss: LossModule) -> None:
        """Adjust a loss of ``make_loss`` once its value estimator exists (default: nothing)."""

    def _loss_input(self, sample: TensorDictBase) -> TensorDictBase:
        """Turn a replay sample ``[M]`` into the loss input: normalize the reward in place."""
        key = ("next", *_as_tuple(self.reward_key))
        steps = sample.get("steps_to_next_obs", None)
        reward = sample.get(key)
        sample.set(key, self.normalize_reward(reward, steps))
        return sample

    # ------------------------------------------------------------------ reward normalization
    def reward_affine(self) -> tuple[torch.Tensor, torch.Tensor]:
        """``(loc, scale)`` of the per-slot map ``r -> (r - loc) * scale`` (float64 scalars).

        ``running``: ``loc`` and ``1 / scale`` are the mean and standard deviation of every
        reward collected so far. ``fixed``: ``loc = -reward_shift``, ``scale = reward_scale``.
        """
        cfg = self.cfg
        if cfg.reward_norm == "running":
            return self.reward_moments.mean, 1.0 / self.reward_moments.std.clamp_min(1e-6)
        loc = torch.tensor(-cfg.reward_shift, dtype=torch.float64, device=self.device)
        return loc, torch.tensor(cfg.reward_scale, dtype=torch.float64, device=self.device)

    def normalize_reward(
        self, reward: torch.Tensor, steps: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Apply the per-slot affine map to (n-step discounted sums of) rewards.

        Shifting every slot's reward by ``-loc`` shifts an m-step discounted sum by
        ``-loc * (1 - gamma^m) / (1 - gamma)``; scaling scales it. In a task that never
        terminates, neither changes the optimal policy.

        Args:
            reward: ``[M, ..., 1]`` rewards (m-step sums when ``steps`` is given).
            steps: ``[M]`` or ``[M, 1]`` m of each sum; None for one-step rewards.

        Returns:
            The normalized rewards, same shape and dtype.
        """
        loc, scale = self.reward_affine()
        if steps is None:
            shift = loc
        else:
            m = steps.reshape(steps.shape[0], *([1] * (reward.ndim - 1)))
            shift = loc * discount_sum(m, self.cfg.gamma)
        return ((reward.to(torch.float64) - shift) * scale).to(reward.dtype)

    # ------------------------------------------------------------------ Agent API
    @classmethod
    def ensemble(
        cls, members: list[SeedLearner], batch_size: int, exact: bool = True
    ) -> Agent | None:
        """With ``exact=False``: the seeds of a stack as one vmapped ensemble (``FusedDeepQ``).

        Its members equal their runs alone only within float rounding, so an exact ensemble
        is refused (None: the members run in turn). A subclass gets it when it customizes
        what the ensemble calls (its ``_build``, ``_loss_input``, ``_configure_loss``) and not
        the storing, updating or saving, which the ensemble does in its place.
        """
        own = ("store", "update", "state_dict", "load_state_dict", "set_progress")
        if exact or any(getattr(cls, name) is not getattr(DeepQLearner, name) for name in own):
            return None
        if any(type(m) is not cls for m in members):
            return None
        return FusedDeepQ(members, batch_size)

    def set_progress(self, frames: int) -> dict[str, float]:
        """Set epsilon for ``frames`` env steps collected."""
        eps = epsilon_at(self.cfg.epsilon, frames)
        self.explore.eps.fill_(eps)
        return {"epsilon": eps}

    def store(self, batch: TensorDictBase) -> int:
        """Add a collector batch ``[B, T]`` to the replay buffer as single transitions.

        With ``n_steps > 1`` the transform holds back the last steps of each copy until the
        next batch completes their windows. Returns the number of transitions written.
        """
        data = batch.select(*self.keys)
        self.reward_moments.update(data.get(("next", *_as_tuple(self.reward_key))))
        if self.multistep is not None:
            # The transform keeps the batch's last steps for the next call, and the collector
            # refills its batch in place: hand it a copy.
            data = self.multistep.inv(data.clone())
            if data is None:  # the first batch is shorter than the window
                return 0
            data = data.exclude(*_MULTISTEP_EXTRAS)
        flat = data.reshape(-1)
        self.replay.extend(flat)
        return flat.numel()

    def update(self, batch: TensorDictBase) -> dict[str, float]:
        """Store a ``[B, T]`` batch, then ``updates_per_batch`` gradient steps once learning starts.

        Each step: sample ``batch_size`` transitions, normalize their rewards, TD loss with the
        target network (masked max at the next state), Adam with clipped gradient norm, then a
        target update.
        """
        cfg = self.cfg
        self.frames += batch.numel()
        self.store(batch)
        metrics: dict[str, float] = {"replay_size": float(len(self.replay))}
        if self.frames < cfg.learning_starts or len(self.replay) == 0:
            return metrics
        losses, norms = [], []
        for _ in range(cfg.updates_per_batch):
            sample = self._loss_input(self.replay.sample())
            loss = self.loss(sample).get("loss")
            self.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            if cfg.max_grad_norm is not None:
                norms.append(torch.nn.utils.clip_grad_norm_(self.params, cfg.max_grad_norm))
            self.optimizer.step()
            self.target_updater.step()
            self.gradient_steps += 1
            losses.append(loss.detach())
        metrics["loss"] = torch.stack(losses).mean().item()
        if norms:
            metrics["grad_norm"] = torch.stack(norms).mean().item()
        loc, scale = self.reward_affine()
        metrics["reward_loc"] = float(loc)
        metrics["reward_scale"] = float(scale)
        metrics["gradient_steps"] = float(self.gradient_steps)
        return metrics

    def greedy_policy(self) -> TensorDictModuleBase:
        """The greedy policy (no exploration), acting on the caller's device."""
        return OnDevice(self._greedy, self.device)

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to resume bit-identically.

        Online and target weights (the loss module), optimizer moments, target-update counter,
        replay contents (storage, write cursor, sampling generator), the n-step window,
        reward statistics, the epsilon buffer and the frame and gradient-step counters.
        """
        window = None if self.multistep is None else self.multistep._buffer
        return {
            # A stack's fused members hold views of the ensemble's tensors (fused_deep):
            # saved as they are, each would carry every seed's storage.
            "loss": _map_tensors(self.loss.state_dict(), _own_storage),
            "optimizer": _map_tensors(self.optimizer.state_dict(), _own_storage),
            "target_updater": self.target_updater.state_dict(),
            "replay": _trim_replay_state(self.replay.state_dict()),
            "multistep_window": None if window is None else window.clone(),
            "reward_moments": self.reward_moments.state_dict(),
            "explore": self.explore.state_dict(),
            "explore_generator": self.explore.generator.get_state(),
            "frames": self.frames,
            "gradient_steps": self.gradient_steps,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore ``state_dict()``."""
        self.loss.load_state_dict(state["loss"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.target_updater.load_state_dict(state["target_updater"])
        self.replay.load_state_dict(_pad_replay_state(state["replay"], self.cfg.buffer_size))
        if self.multistep is not None:
            window = state["multistep_window"]
            self.multistep._buffer = None if window is None else window.to(self.device)
        self.reward_moments.load_state_dict(state["reward_moments"])
        self.explore.load_state_dict(state["explore"])
        if "explore_generator" not in state:
            raise CheckpointError(
                "this checkpoint was written by an older deepnoma whose deep learners explored "
                "with torch's global generator; it cannot be resumed bit-identically: start a "
                "new run (or train it with the deepnoma version that wrote it)"
            )
        self.explore.generator.set_state(state["explore_generator"])
        self.frames = state["frames"]
        self.gradient_steps = state["gradient_steps"]

    # ------------------------------------------------------------------ helpers for builders
    def target_updater_for(self, loss: LossModule) -> SoftUpdate | HardUpdate:
        """The target-network updater ``cfg.target_update`` names, over ``loss``'s targets.

        TorchRL's updaters copy the online parameters into the targets as they are built.
        """
        cfg = self.cfg
        if cfg.target_update == "soft":
            return SoftUpdate(loss, tau=cfg.tau)
        return HardUpdate(loss, value_network_update_interval=cfg.hard_update_interval)

    def generators(self) -> list[torch.Generator]:
        """The exploration generator (replay sampling happens in ``update``, not the policy)."""
        return [self.explore.generator]

    def egreedy(self, action_key: NestedKey, mask_key: NestedKey) -> MaskedEGreedy:
        """The exploration module, on the learner's exploration generator."""
        return MaskedEGreedy(
            action_key, mask_key, self.cfg.epsilon.start, self._explore_seed, self.device
        )


def _as_tuple(key: NestedKey) -> tuple[NestedKey, ...]:
    return key if isinstance(key, tuple) else (key,)


class ValueDecompositionLearner(DeepQLearner):
    """Per-UAV Q-networks mixed into a team value trained on the team reward (eq. 7).

    The shared-parameter ``agent_q_network`` gives each UAV's chosen value; ``_mixer`` mixes
    them (VDN: a sum; QMIX: a monotonic state-conditioned network) into
    ``"chosen_action_value"`` ``[..., 1]``, and ``QMixerLoss`` regresses it on
    ``r + gamma * mix(max_a' Q_i(o_i', a'))`` with target copies of both networks. Each UAV
    acts greedily on its own values, exploring independently.

    Subclasses implement ``_mixer``.
    """

    @classmethod
    def check(cls, scenario: ScenarioConfig, cfg: BaseModel, train: TrainConfig) -> list[str]:
        """Refuse a single UAV: there is no team value to factorize."""
        if scenario.n_uavs >= 2:
            return []
        # A value factorization over one UAV factorizes nothing: VDN's sum is the identity
        # and QMIX's mixer only reshapes one value, so either is a slower, opaque DQN.
        return [
            f"agent={cls.name} factorizes a team value over several UAVs; with "
            f"scenario.n_uavs={scenario.n_uavs} there is nothing to factorize: use agent=dqn "
            "(or idqn) for one UAV, or set scenario.n_uavs >= 2"
        ]

    @abstractmethod
    def _mixer(self, sim: NomaSimulator) -> TensorDictModule:
        """The mixer: ``("agents", "chosen_action_value")`` ``[..., N, 1]`` to ``[..., 1]``.

        It may also read ``"state"`` ``[..., 2N]``; it writes ``"chosen_action_value"``.
        """

    def _build(self, sim: NomaSimulator) -> DeepQParts:
        cfg = self.cfg

        def make_loss(qnet: TensorDictModuleBase, mixer: TensorDictModuleBase) -> QMixerLoss:
            # action_space must be explicit: inference fails on a TensorDictSequential, and
            # the code default of delay_value is True whatever the docstring says, so say it.
            loss = QMixerLoss(
                qnet,
                mixer,
                loss_function=cfg.loss,
                delay_value=True,
                action_space="categorical",
            )
            loss.set_keys(
                action=("agents", "action"),
                action_value=("agents", "action_value"),
                local_value=("agents", "chosen_action_value"),
                global_value="chosen_action_value",
                reward="reward",
                done="done",
                terminated="terminated",
            )
            return loss

        obs = with_demand([*AGENT_OBS_KEYS, "state"], sim)
        return DeepQParts(
            networks=(agent_q_network(cfg, sim), self._mixer(sim)),
            make_loss=make_loss,
            explore=self.egreedy(("agents", "action"), ("agents", "action_mask")),
            decode=(),
            keys=[*obs, ("agents", "action"), *next_keys(obs), ("next", "reward"), *DONE_KEYS],
            reward_key="reward",
        )
