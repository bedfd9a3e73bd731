"""Prediction learners (Sutton & Barto, chapter 9): the values of a fixed policy, from experience.

A prediction learner does not learn to act: it acts by a fixed policy (its target on-policy,
a behaviour policy off-policy, ``deepnoma.agents.off_policy``) and estimates the discounted
values ``v_pi`` of its target policy with a function approximator ``v_hat(s, w)`` of the joint
state. It is scored by its exact value error against ``v_pi`` on the joint MDP (its
``objectives``, ``deepnoma.approx.targets``), not by the sum-rate test.

**Acting.** The acting policy is epsilon-greedy around a greedy joint action per joint state
(``deepnoma.agents.EpsilonGreedy``, joint exploration, one generator per member): the uniform
policy is epsilon 1, a greedy one epsilon 0. Its exact probabilities (``JointPolicy``) are what
``v_pi``, ``mu`` and the importance ratios are computed from, so the learner and its targets
describe one policy.

**Features** (``agents.<name>.features``, ``deepnoma.approx.features``): state aggregation,
tile coding, polynomial and Fourier bases, radial basis functions, or a small network. Linear
maps give dense ``x(s) [F]`` float64 vectors; the network's "features" for the semi-gradient
rules are the gradient of ``v_hat`` in its parameters. With linear features the step sizes are
divided by ``max_s ||x(s)||^2``, so that ``alpha`` means the same for every feature map.

**Updates.** Each slot of a ``[K * B, T]`` collector batch is one synchronous step of the
rule (``deepnoma.approx.rules``) over the ``B`` env copies of each member, in slot order, each
from the weights the previous slot left: with ``train.envs=1`` every update is the textbook's,
step for step; with ``B`` copies it is the minibatch form of the same rule. Updates that wait
for later rewards (n-step windows, Monte Carlo returns) carry their transitions from one batch
to the next in the member's state, so a resumed run continues them bit for bit.

**Episodes** end by truncation only (a continuing task cut into training episodes of
``scenario.episode_length`` slots; the env copies start and end their episodes together, which
the learners check). TD methods bootstrap through a truncation (the state it was cut at keeps
its value); gradient Monte Carlo uses the return to the end of the episode. Each method's
fixed point under that data is computed exactly (``deepnoma.approx.targets.fixed_points``).

**Beyond the exact joint MDP** (``G^N x A^N > 5e7``, e.g. n4_uav; ``exact_targets``) the
learner holds no table over the joint states: its policies are ``StepPolicy`` objects, greedy
moves computed from each state met (the lowest allowed move for the uniform policy, a finished
run's learner on the env's observation for ``target_run``), the importance ratios are the
closed form of ``epsilon_greedy_probability`` at the actions taken, the step-size scale comes
from the feature map's structure, and ``objectives`` is the Monte Carlo estimate of VE with its 95%
interval (``deepnoma.approx.monte_carlo``, under names of its own). What needs the joint MDP
(``target=optimal``, a table around Q*) is refused there.

Chapter 9's learners here: ``GradientMC`` (9.3), ``SemiGradientTD`` (9.3), ``NStepTD``
(9.4 with 7.1) and ``LSTD`` (9.8).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, ClassVar

import numpy as np
import torch
from pydantic import BaseModel
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from deepnoma.actions import joint_actions, joint_fits, split_joint_actions
from deepnoma.agents.base import Agent, EpsilonGreedy, GreedyPolicy
from deepnoma.agents.finished_run import run_greedy_actions, run_greedy_policy
from deepnoma.approx import monte_carlo, rules
from deepnoma.approx.features import (
    BinaryFeatures,
    DenseFeatures,
    FourierBasis,
    PolynomialBasis,
    RadialBasis,
    StateAggregation,
    TileCoding,
    ValueNetwork,
    feature_matrix,
    joint_cells,
)
from deepnoma.approx.targets import (
    ExactProblem,
    FixedPoint,
    JointPolicy,
    PolicySpec,
    StepPolicy,
    exact_problem,
    fixed_points,
    resolve_policy,
    run_exists,
    step_policy,
    step_ratio,
    uniform_step_policy,
)
from deepnoma.config.schema import (
    LSTDConfig,
    NStepTDConfig,
    PredictionConfig,
    PredictionStepConfig,
    ScenarioConfig,
    TrainConfig,
)
from deepnoma.envs import UavNomaEnv
from deepnoma.envs.simulator import NomaSimulator
from deepnoma.errors import ConfigError
from deepnoma.oracles.policy_evaluation import MAX_EXACT_STATE_ACTIONS, epsilon_greedy_probability

__all__ = [
    "LSTD",
    "GradientMC",
    "NStepTD",
    "PredictionLearner",
    "SemiGradientTD",
    "WindowedPrediction",
    "exact_targets",
    "feature_label",
    "make_features",
]

F64 = torch.float64
_KEYS = ["joint_index", ("agents", "action_mask")]
_CELLS = ("agents", "info", "cell_index")
MAX_STEP_FEATURES = 2**24
"""Most ``train.envs x F`` entries of one step's dense features (128 MiB float64)."""
MAX_EXACT_FEATURES = 2**25
"""Most ``G^N x F`` entries of the feature matrix the projected objectives are computed on."""
MAX_MC_COPIES = 2**18
"""Most ``mc_states x mc_rollouts`` simulator copies of the Monte Carlo targets' rollouts."""

Features = BinaryFeatures | DenseFeatures | ValueNetwork


def make_features(scenario: ScenarioConfig, cfg: PredictionConfig) -> Features:
    """The feature map ``cfg.features`` of ``scenario``'s joint states.

    Raises:
        ValueError: For settings that give too many features (the map's own message).
    """
    # Host-side tables, on the CPU whatever the caller's default device (features are moved
    # to the learner's device as they are used).
    with torch.device("cpu"):
        return _make_features(scenario, cfg)


def _make_features(scenario: ScenarioConfig, cfg: PredictionConfig) -> Features:
    nx, ny, n = scenario.grid.nx, scenario.grid.ny, scenario.n_uavs
    kind = cfg.features
    if kind == "aggregation":
        return StateAggregation(nx, ny, n, cfg.block_width, cfg.block_height)
    if kind == "tiles":
        return TileCoding(
            nx, ny, n, cfg.tile_width, cfg.n_tilings, cfg.relative_clip, cfg.pair_regions
        )
    if kind == "polynomial":
        return PolynomialBasis(nx, ny, n, cfg.order, cfg.max_degree)
    if kind == "fourier":
        return FourierBasis(nx, ny, n, cfg.order, cfg.max_degree)
    if kind == "rbf":
        return RadialBasis(nx, ny, n, cfg.rbf_per_axis, cfg.rbf_sigma)
    return ValueNetwork(nx, ny, n, tuple(cfg.hidden))


def exact_targets(scenario: ScenarioConfig) -> bool:
    """Whether ``scenario``'s joint MDP fits memory (``G^N x A^N <= 5e7``): exact targets.

    Beyond it a prediction learner is scored by Monte Carlo estimates
    (``deepnoma.approx.monte_carlo``) and holds no table over the joint states.
    """
    s = scenario
    return s.grid.n_cells**s.n_uavs * s.n_actions**s.n_uavs <= MAX_EXACT_STATE_ACTIONS


def run_step_policy(
    spec: PolicySpec, scenario: ScenarioConfig, label: str | None = None
) -> StepPolicy:
    """Epsilon-greedy (``spec.epsilon``, 0 for greedy) around a finished run's greedy policy.

    The greedy moves of a state are the run's learner's, computed from the observation a
    ``UavNomaEnv`` of ``scenario`` gives at its cells (``observe``): no table over the joint
    states. A move off the grid is refused.

    Raises:
        ConfigError: For a run that is missing, of another scenario or of a prediction
            learner (``run_greedy_policy``), or whose greedy policy takes a masked move.
    """
    assert spec.run is not None
    policy, checkpoint = run_greedy_policy(spec.run, scenario)
    epsilon = spec.epsilon if spec.kind == "epsilon_greedy" else 0.0
    observers: dict[int, UavNomaEnv] = {}

    def greedy(cells: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        b = cells.shape[0]
        with torch.device("cpu"):
            if b not in observers:
                while len(observers) >= 4:
                    observers.pop(next(iter(observers)))
                observers[b] = UavNomaEnv(scenario, batch_size=b)
            with torch.no_grad():
                td = observers[b].observe(cells.cpu())
                moves = policy(td).get(("agents", "action")).to(torch.int64)
        moves = moves.to(cells.device)
        if not bool(mask.gather(-1, moves.unsqueeze(-1)).all()):
            raise ConfigError(
                f"the greedy policy of {spec.label} takes a move that leaves the grid: its "
                "learner's greedy policy must respect the action mask"
            )
        return moves

    digest = f"run:{checkpoint}:{epsilon!r}"
    return StepPolicy(label or spec.label, epsilon, greedy, digest)


def feature_label(cfg: PredictionConfig) -> str:
    """The features of ``cfg`` in words, e.g. ``"tiles 4x4, 4 tilings"`` (tables, legends)."""
    kind = cfg.features
    if kind == "aggregation":
        if cfg.block_width == cfg.block_height == 1:
            return "table lookup"
        return f"aggregation {cfg.block_width}x{cfg.block_height}"
    if kind == "tiles":
        extra = f", pairs {cfg.relative_clip}" if cfg.relative_clip else ""
        extra += f", regions {cfg.pair_regions}" if cfg.pair_regions else ""
        return f"tiles {cfg.tile_width}x{cfg.tile_width}, {cfg.n_tilings} tilings{extra}"
    if kind in ("polynomial", "fourier"):
        degree = f", degree <= {cfg.max_degree}" if cfg.max_degree is not None else ""
        return f"{kind} order {cfg.order}{degree}"
    if kind == "rbf":
        sigma = f", sigma {cfg.rbf_sigma:g}" if cfg.rbf_sigma is not None else ""
        return f"rbf {cfg.rbf_per_axis}/axis{sigma}"
    return "network " + "x".join(str(h) for h in cfg.hidden)


def _n_features(fmap: Features) -> int:
    return fmap.n_parameters if isinstance(fmap, ValueNetwork) else fmap.n_features


def _init_seed(seed: int) -> int:
    """The seed of a member's initial parameters, independent of its exploration stream."""
    return int(np.random.SeedSequence([int(seed), 1]).generate_state(1)[0])


class PredictionLearner(Agent):
    """K members estimating ``v_pi`` of one target policy (see the module docstring).

    Subclasses implement ``_learn`` (what a batch's slots do to the weights) and declare
    their ``fixed_point`` and whether they are ``off_policy`` or ``linear_only``. Member k's
    weights are ``w[k]`` (``[K, F]`` float64); everything a member carries between batches
    is its own (``state_dict``).

    Args:
        cfg: Hyper-parameters (a ``PredictionConfig``).
        sim: The simulator the learner acts in (sizes, device, scenario).
        seeds: One seed per member: its exploration stream and, for a network, its initial
            parameters.
    """

    kind: ClassVar[str] = "prediction"  # type: ignore[assignment]
    reads: ClassVar[tuple[tuple[str, ...], ...] | None] = (
        ("joint_index",),
        ("agents", "action_mask"),
        _CELLS,
    )
    off_policy: ClassVar[bool] = False
    linear_only: ClassVar[bool] = False
    policy: EpsilonGreedy

    # ------------------------------------------------------------------ contract
    @classmethod
    def check(cls, scenario: ScenarioConfig, cfg: BaseModel, train: TrainConfig) -> list[str]:
        """Refuse what the exact targets or the features cannot handle (see ``LearnerSpec``)."""
        assert isinstance(cfg, PredictionConfig)
        with torch.device("cpu"):  # a validation on the host, whatever the default device
            return cls._problems(scenario, cfg, train)

    @classmethod
    def _problems(
        cls, scenario: ScenarioConfig, cfg: PredictionConfig, train: TrainConfig
    ) -> list[str]:
        from deepnoma.oracles import exactness_problems

        s, name = scenario, cls.name
        problems = []
        if not exact_targets(s):
            problems += cls._monte_carlo_problems(s, cfg)
            if problems:
                return problems
        exact = exactness_problems(s)
        if exact:
            problems.append(
                f"agent={name} is scored against the values v_pi of the UAVs' joint cells, "
                "which are the state (and its exact values are known) only for static users "
                f"and a channel without fading: {'; '.join(exact)}"
            )
        if cls.linear_only and cfg.features == "network":
            problems.append(
                f"agent={name} is linear (it needs the next state's features): "
                f"agents.{name}.features=network is not possible; use aggregation, tiles, "
                "polynomial, fourier or rbf"
            )
        if cfg.target_run is not None and not run_exists(cfg.target_run):
            problems.append(
                f"agents.{name}.target_run={cfg.target_run} is not a run folder (it has no "
                "config.yaml): give a finished run of this scenario"
            )
        try:
            n_features = _n_features(make_features(s, cfg))
        except ValueError as err:
            problems.append(f"agents.{name}.features={cfg.features}: {err}")
            return problems
        if train.envs * n_features > MAX_STEP_FEATURES:
            problems.append(
                f"agent={name} holds one step's features densely: train.envs={train.envs} x "
                f"{n_features} features is above {MAX_STEP_FEATURES:.3g} values; use fewer "
                "copies or coarser features"
            )
        problems += cls._own_problems(s, cfg, train, n_features)
        return problems

    @classmethod
    def _own_problems(
        cls, scenario: ScenarioConfig, cfg: PredictionConfig, train: TrainConfig, n_features: int
    ) -> list[str]:
        """A subclass's further problems (none by default)."""
        return []

    @classmethod
    def _monte_carlo_problems(cls, s: ScenarioConfig, cfg: PredictionConfig) -> list[str]:
        """What a scenario beyond the exact joint MDP cannot take (Monte Carlo targets)."""
        name = cls.name
        size = (
            f"{s.grid.n_cells}^{s.n_uavs} x {s.n_actions}^{s.n_uavs} = "
            f"{s.grid.n_cells**s.n_uavs * s.n_actions**s.n_uavs:.3g} state-actions"
        )
        if not joint_fits(s.grid.n_cells, s.n_uavs):
            return [
                f"agent={name} reads the joint state, and {s.grid.n_cells}^{s.n_uavs} joint "
                "states do not fit in int64: use fewer UAVs or a smaller grid"
            ]
        problems = []
        needs_q = cls._policy_needs_q_star(cfg)
        if needs_q is not None:
            problems.append(
                f"agents.{name}.{needs_q} needs value iteration's Q* on the joint MDP, which "
                f"does not fit memory here ({size}, above {MAX_EXACT_STATE_ACTIONS:.0e}): use "
                f"agents.{name}.target=uniform, or target=greedy or epsilon_greedy with "
                f"agents.{name}.target_run=<a finished run of this scenario's control learner>"
            )
        copies = cfg.mc_states * cfg.mc_rollouts
        if copies > MAX_MC_COPIES:
            problems.append(
                f"agents.{name}.mc_states={cfg.mc_states} x mc_rollouts={cfg.mc_rollouts} = "
                f"{copies:,} rollouts run as one batch of simulator copies, above "
                f"{MAX_MC_COPIES:,}: lower one of them"
            )
        start = float(getattr(cfg, "initial_value", 0.0))
        if start and cfg.features == "rbf":
            problems.append(
                f"agents.{name}.initial_value={start:g} with features=rbf is the least-squares "
                f"fit of a constant over every joint state, which are too many here ({size}): "
                "use initial_value=0, or features with a constant (aggregation, tiles, "
                "polynomial, fourier, network)"
            )
        return problems

    @classmethod
    def _policy_needs_q_star(cls, cfg: PredictionConfig) -> str | None:
        """The key whose policy is built around Q* (``"target=optimal"``...), or None."""
        if cfg.target == "optimal":
            return "target=optimal"
        if cfg.target in ("greedy", "epsilon_greedy") and cfg.target_run is None:
            return f"target={cfg.target} without target_run"
        return None

    @classmethod
    def fixed_point(cls, cfg: BaseModel) -> FixedPoint:
        """The fixed point of this learner's expected update with linear features.

        The n-step fixed point of windows cut at the truncation, ``n`` the section's
        ``n_steps`` (1, the TD fixed point, for a section without one).
        """
        return FixedPoint("n_step", int(getattr(cfg, "n_steps", 1)))

    # ------------------------------------------------------------------ construction
    def __init__(self, cfg: PredictionConfig, sim: NomaSimulator, seeds: int | Sequence[int]):
        seeds = [int(seeds)] if isinstance(seeds, int) else [int(s) for s in seeds]
        self.cfg = cfg
        self.scenario: ScenarioConfig = sim.scenario
        self.n_members = k = len(seeds)
        self.n_uavs, self.n_actions = sim.n_uavs, sim.n_actions
        self.n_states = sim.n_cells**sim.n_uavs
        self.device = sim.device
        self.features = make_features(self.scenario, cfg)
        self.linear = not isinstance(self.features, ValueNetwork)
        self.n_features = _n_features(self.features)
        self.gamma = float(cfg.gamma)
        # The policies. Where the joint MDP fits memory, as tables over the joint states
        # (their greedy actions cached by content: a stack shares them), for the exact
        # targets; beyond it, step by step from each state met (``StepPolicy``), for the
        # Monte Carlo ones. Either way the importance ratios are the closed form of
        # ``epsilon_greedy_probability`` at the actions taken (the tables' entries, bit for bit).
        spec = self._target_spec()
        self.exact_targets = exact_targets(self.scenario)
        g, a = sim.n_cells, sim.n_actions
        self.target: JointPolicy | None = None
        self.behaviour: JointPolicy | None = None
        if self.exact_targets:
            run_greedy = None
            if spec.run is not None and spec.kind in ("greedy", "epsilon_greedy"):
                run_greedy = run_greedy_actions(spec.run, self.scenario)
            self.target = resolve_policy(
                self.scenario, spec, cfg.oracle_draws, run_greedy=run_greedy
            )
            self.behaviour = self._behaviour(self.target)
            self.target_step = step_policy(self.target, g, a)
            self.behaviour_step = (
                None if self.behaviour is None else step_policy(self.behaviour, g, a)
            )
            acting = self.behaviour or self.target
            self._act_greedy = acting.greedy.to(self.device)
            self._target_greedy = self.target.greedy.to(self.device)
            self.policy = EpsilonGreedy(self._acting_greedy, _KEYS, False, seeds, self.device)
        else:
            self.target_step = self._step_target(spec)
            self.behaviour_step = self._behaviour_step(self.target_step)
            self.policy = EpsilonGreedy(
                self._acting_step_greedy, [*_KEYS, _CELLS], False, seeds, self.device
            )
        self.policy.epsilon = (self.behaviour_step or self.target_step).epsilon
        # Weights and the step sizes' scale.
        start = float(getattr(cfg, "initial_value", 0.0))
        if isinstance(self.features, ValueNetwork):
            self.w = self.features.initial_parameters([_init_seed(s) for s in seeds])
            self.w[:, -1] += start  # the output layer's bias is the last parameter
            self.w = self.w.to(self.device)
            self.scale = 1.0
        else:
            self.w = torch.zeros(k, self.n_features, dtype=F64, device=self.device)
            if start:
                self.w += self._constant_weights(start).to(self.device)
            self.scale = 1.0 / self._max_square_norm()
        self.updates = [0] * k
        self.decay = 1.0  # the step size's decay factor (set_progress)
        # Per member, the next slot's first cells when a batch ended inside an episode.
        self.expect: list[torch.Tensor | None] = [None] * k
        self._matrix: torch.Tensor | None = None

    def _target_spec(self) -> PolicySpec:
        c = self.cfg
        return PolicySpec(c.target, c.target_epsilon, c.target_run, c.gamma)

    def _behaviour(self, target: JointPolicy) -> JointPolicy | None:
        """The behaviour policy (None: on-policy, the target acts)."""
        return None

    def _step_target(self, spec: PolicySpec) -> StepPolicy:
        """The target as a ``StepPolicy``, beyond the exact joint MDP (``check`` refused Q*)."""
        if spec.kind == "uniform":
            return uniform_step_policy()
        if spec.run is None:
            raise ConfigError(
                f"agents.{self.name}.target={spec.kind} without target_run needs Q* of the "
                "joint MDP, which does not fit memory here: give target_run"
            )
        return run_step_policy(spec, self.scenario)

    def _behaviour_step(self, target: StepPolicy) -> StepPolicy | None:
        """The behaviour as a ``StepPolicy`` (None: on-policy), beyond the exact joint MDP."""
        return None

    def _constant_weights(self, value: float) -> torch.Tensor:
        """``[F]`` least-squares weights of the constant ``value`` over every joint state.

        Beyond the exact joint MDP, weights that represent the constant exactly, from the
        map's structure: ``value / n_active`` on every feature of a binary map (each state
        has ``n_active`` active ones), ``value`` on the constant term of a polynomial or
        Fourier basis (its first feature); ``check`` refuses it for radial basis functions.
        """
        fmap = self.features
        assert not isinstance(fmap, ValueNetwork)
        if not self.exact_targets:
            w = torch.zeros(self.n_features, dtype=F64)
            if isinstance(fmap, BinaryFeatures):
                return w + value / fmap.n_active
            assert isinstance(fmap, PolynomialBasis | FourierBasis)  # rbf: refused by check
            w[0] = value  # the exponents (frequencies) of feature 0 are all 0: x_0(s) = 1
            return w
        cells = joint_cells(fmap.nx * fmap.ny, fmap.n_uavs)
        gram = torch.zeros(self.n_features, self.n_features, dtype=F64)
        rhs = torch.zeros(self.n_features, dtype=F64)
        for chunk in cells.split(max(1, 2**22 // max(self.n_features, 1))):
            x = fmap.features(chunk).to("cpu", F64)
            gram += x.T @ x
            rhs += value * x.sum(0)
        return torch.linalg.lstsq(gram, rhs.unsqueeze(-1), driver="gelsd").solution.squeeze(-1)

    def _max_square_norm(self) -> float:
        """``max_s ||x(s)||^2`` over every joint state (binary maps: their active count).

        Dense maps enumerate the joint states where the joint MDP is exact; beyond it their
        ``max_square_norm`` gives the maximum from the map's structure.
        """
        fmap = self.features
        assert not isinstance(fmap, ValueNetwork)  # called for the linear maps only
        if isinstance(fmap, BinaryFeatures):
            return float(fmap.n_active)
        if not self.exact_targets:
            return max(fmap.max_square_norm(), 1e-300)
        cells = joint_cells(fmap.nx * fmap.ny, fmap.n_uavs)
        best = 0.0
        for chunk in cells.split(max(1, 2**22 // max(self.n_features, 1))):
            best = max(best, float(fmap.features(chunk).square().sum(-1).max()))
        return max(best, 1e-300)

    # ------------------------------------------------------------------ values
    def _acting_greedy(self, td: TensorDictBase) -> torch.Tensor:
        joint = self._act_greedy.index_select(0, td.get("joint_index").reshape(-1))
        lead = td.get("joint_index").shape
        return split_joint_actions(joint, self.n_uavs, self.n_actions).view(*lead, self.n_uavs)

    def _step_greedy(self, policy: StepPolicy, td: TensorDictBase) -> torch.Tensor:
        """``policy``'s greedy moves ``[..., N]`` at a tensordict's cells and action mask."""
        cells = td.get(_CELLS)
        mask = td.get(("agents", "action_mask"))
        n, a = self.n_uavs, self.n_actions
        return policy.greedy(cells.reshape(-1, n), mask.reshape(-1, n, a)).view(cells.shape)

    def _acting_step_greedy(self, td: TensorDictBase) -> torch.Tensor:
        return self._step_greedy(self.behaviour_step or self.target_step, td)

    def _ratios(self, batch: TensorDictBase) -> torch.Tensor:
        """``pi(A_t | S_t) / b(A_t | S_t)`` of a ``[K * B, T]`` batch.

        Both from ``epsilon_greedy_probability`` at the actions taken.
        """
        assert self.behaviour_step is not None
        taken = joint_actions(batch.get(("agents", "action")), self.n_actions)
        mask = batch.get(("agents", "action_mask"))
        n_allowed = mask.sum(-1).prod(-1)
        if self.exact_targets:
            state = batch.get("joint_index")
            target = self._target_greedy[state]
            acting = self._act_greedy[state]
        else:
            target = joint_actions(self._step_greedy(self.target_step, batch), self.n_actions)
            acting = target  # explores around the target's greedy moves, or is uniform
            if self.behaviour_step.greedy is not self.target_step.greedy:
                moves = self._step_greedy(self.behaviour_step, batch)
                acting = joint_actions(moves, self.n_actions)
        pi = epsilon_greedy_probability(target, taken, n_allowed, self.target_step.epsilon)
        b = epsilon_greedy_probability(acting, taken, n_allowed, self.behaviour_step.epsilon)
        return step_ratio(pi, b)

    def _x(self, cells: torch.Tensor) -> torch.Tensor:
        """Features ``[K, ..., F]`` of ``[K, ..., N]`` cells, member by member (linear maps).

        Each member's block is computed alone, with the shape a one-member learner gives it,
        so stacking changes no bits.
        """
        fmap = self.features
        assert not isinstance(fmap, ValueNetwork)
        # The maps' index tables live on the CPU; the features go to the learner's device.
        with torch.device("cpu"):
            x = torch.stack([fmap.features(c.cpu()) for c in cells.unbind(0)])
        return x.to(self.device)

    def _values(self, w: torch.Tensor, cells: torch.Tensor) -> torch.Tensor:
        """``v_hat`` ``[K, M]`` of ``[K, M, N]`` cells, member k with ``w[k]``."""
        if isinstance(self.features, ValueNetwork):
            return self.features.value(w, cells)
        return rules.linear_value(w, self._x(cells))

    def _value_and_gradient(
        self, w: torch.Tensor, cells: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``v_hat [K, M]`` and its gradient ``[K, M, F]`` (the features, for a linear map)."""
        if isinstance(self.features, ValueNetwork):
            return self.features.value_and_gradient(w, cells)
        x = self._x(cells)
        return rules.linear_value(w, x), x

    def feature_matrix(self) -> torch.Tensor | None:
        """``X [G^N, F]`` float64 on the CPU (linear maps), or None above ``MAX_EXACT_FEATURES``.

        None too beyond the exact joint MDP (nothing is measured against it there).
        """
        too_many = self.n_states * self.n_features > MAX_EXACT_FEATURES
        if not self.linear or too_many or not self.exact_targets:
            return None
        if self._matrix is None:
            assert not isinstance(self.features, ValueNetwork)
            self._matrix = feature_matrix(self.features).to("cpu", F64)
        return self._matrix

    def state_values(self, member: int = 0) -> torch.Tensor:
        """``v_hat`` of every joint state, ``[G^N]`` float64 on the CPU (rows as ``oracle_vi``).

        Raises:
            ValueError: Beyond the exact joint MDP (too many joint states to list).
        """
        if not self.exact_targets:
            raise ValueError(
                f"{self.n_states:.3g} joint states are too many to list their values: "
                "read v_hat at chosen cells (values_at)"
            )
        # A copy of its own: a member's row of w starts anywhere in memory, and a matrix
        # product's rounding may depend on where (the vector unit's alignment).
        w = self._weights(member).to("cpu", F64).clone()
        fmap = self.features
        if isinstance(fmap, ValueNetwork):
            cells = joint_cells(fmap.nx * fmap.ny, fmap.n_uavs)
            return fmap.value(w.unsqueeze(0), cells.unsqueeze(0))[0]
        x = self.feature_matrix()
        if x is not None:
            return x @ w
        cells = joint_cells(fmap.nx * fmap.ny, fmap.n_uavs)
        parts = [fmap.features(c) @ w for c in cells.split(max(1, 2**22 // self.n_features))]
        return torch.cat(parts)

    def values_at(self, cells: torch.Tensor, member: int = 0) -> torch.Tensor:
        """``v_hat`` ``[M]`` float64 on the CPU at ``[M, N]`` cells, member ``member``'s."""
        w = self._weights(member).to("cpu", F64).clone().unsqueeze(0)
        with torch.device("cpu"):
            if isinstance(self.features, ValueNetwork):
                return self.features.value(w, cells.cpu().unsqueeze(0))[0]
            return rules.linear_value(w, self.features.features(cells.cpu()).unsqueeze(0))[0]

    def _weights(self, member: int) -> torch.Tensor:
        """Member's weights as its values are read (LSTD solves for them)."""
        return self.w[member]

    # ------------------------------------------------------------------ learning
    def set_progress(self, frames: int) -> dict[str, float]:
        """Set the step size for ``frames`` env steps (``alpha_decay_frames``); its value.

        Only the step size is scheduled: the acting policy is fixed.
        """
        tau = getattr(self.cfg, "alpha_decay_frames", None)
        self.decay = 1.0 if tau is None else tau / (tau + frames)
        alpha = getattr(self.cfg, "alpha", None)
        return {} if alpha is None else {"alpha": alpha * self.decay}

    @property
    def step(self) -> float:
        """The step size of an update now: ``alpha``, decayed, over ``max_s ||x(s)||^2``."""
        return self.cfg.alpha * self.decay * self.scale  # type: ignore[attr-defined]

    def update(self, batch: TensorDictBase) -> list[dict[str, float]]:
        """Learn from a ``[K * B, T]`` batch, slot by slot (see the module docstring)."""
        k = self.n_members
        nxt = batch.get("next")
        t = batch.shape[1]
        b = batch.shape[0] // k

        def member_major(x: torch.Tensor) -> torch.Tensor:
            return x.reshape(k, b, *x.shape[1:])

        done = nxt.get("done")[..., 0]
        if not bool((done == done[:1]).all()):
            raise RuntimeError(
                f"agent={self.name} needs the env copies' episodes in step (they start and end "
                "together, as every copy of one env's batch does); these copies end at "
                "different slots"
            )
        cells = batch.get(_CELLS)
        for i, expect in enumerate(self.expect):
            if expect is not None and not torch.equal(expect, cells[i * b : (i + 1) * b, 0]):
                raise RuntimeError(
                    "this batch does not continue the previous one: the carried updates need "
                    "the same env copies, stepped on (one collector, B and T unchanged)"
                )
        reward = nxt.get("reward")[..., 0].to(F64)
        cont = (~nxt.get("terminated")[..., 0]).to(F64)
        rho = None if self.behaviour_step is None else self._ratios(batch)
        next_cells = member_major(nxt.get(_CELLS))
        data = {
            "cells": member_major(cells),  # [K, B, T, N]
            "reward": member_major(reward),  # [K, B, T]
            "next_cells": next_cells,
            "cont": member_major(cont),
            "rho": None if rho is None else member_major(rho),
        }
        ends = done[0].tolist()
        errors = self._learn(data, ends)
        last_done = ends[-1]
        for i in range(k):
            self.expect[i] = None if last_done else next_cells[i, :, -1].clone()
            self.updates[i] += b * t
        metrics = []
        for i in range(k):
            mine = [e[i].reshape(-1) for e in errors if e.numel()]
            flat = torch.cat(mine) if mine else torch.zeros(0, dtype=F64, device=self.device)
            metrics.append({"td_error_abs": flat.abs().mean().item() if flat.numel() else 0.0})
        return metrics

    def _learn(self, data: dict[str, Any], ends: list[bool]) -> list[torch.Tensor]:
        """Apply a batch's slots to the weights; the errors of its updates, ``[K, M]`` each.

        Args:
            data: ``cells [K, B, T, N]``, ``reward [K, B, T]``, ``next_cells [K, B, T, N]``
                (``S_{t+1}`` of each slot, the state a truncation cut at included), ``cont``
                ``[K, B, T]`` (0 where ``S_{t+1}`` is terminal: never on the NOMA world) and
                ``rho [K, B, T]`` (off-policy: ``pi(A_t | S_t) / b(A_t | S_t)``; else None).
            ends: Per slot, whether the episodes end after it.
        """
        raise NotImplementedError

    @staticmethod
    def _slot(data: dict[str, Any], t: int) -> dict[str, Any]:
        return {key: None if v is None else v[:, :, t] for key, v in data.items()}

    # ------------------------------------------------------------------ policies, state
    def greedy_policy(self, member: int = 0) -> TensorDictModuleBase:
        """The target policy's greedy joint action (the lowest allowed one for uniform).

        A prediction learner has no policy of its own; this is the deterministic part of the
        policy whose values it learns.
        """
        if not self.exact_targets:
            target = self.target_step
            return GreedyPolicy(lambda td: self._step_greedy(target, td), [*_KEYS, _CELLS])
        table, n, a = self._target_greedy, self.n_uavs, self.n_actions

        def act(td: TensorDictBase) -> torch.Tensor:
            s = td.get("joint_index")
            return split_joint_actions(table.index_select(0, s.reshape(-1)), n, a).view(*s.shape, n)

        return GreedyPolicy(act, _KEYS)

    def _extra_state(self, member: int) -> dict[str, Any]:
        """A subclass's further per-member state (its carried updates, secondary weights)."""
        return {}

    def _load_extra_state(self, state: dict[str, Any], member: int) -> None:
        """Restore ``_extra_state``."""

    def state_dict(self, member: int = 0) -> dict[str, Any]:
        """Weights, carried updates, counts and the exploration generator of ``member``."""
        expect = self.expect[member]
        return {
            "w": self.w[member].clone(),
            "updates": self.updates[member],
            "expect": None if expect is None else expect.clone(),
            "generator": self.policy.generators[member].get_state(),
            **self._extra_state(member),
        }

    def load_state_dict(self, state: dict[str, Any], member: int = 0) -> None:
        """Restore ``state_dict(member)`` into member ``member``."""
        self.w[member].copy_(state["w"])
        self.updates[member] = state["updates"]
        expect = state["expect"]
        self.expect[member] = None if expect is None else expect.to(self.device).clone()
        self.policy.generators[member].set_state(state["generator"])
        self._load_extra_state(state, member)

    def tables(self, member: int = 0) -> dict[str, torch.Tensor]:
        """``w`` (``[F]``: features, or the network's flat parameters) and ``values`` ``[G^N]``.

        Beyond the exact joint MDP ``w`` only (there are too many joint states to list).
        """
        if not self.exact_targets:
            return {"w": self.w[member].clone()}
        return {"w": self.w[member].clone(), "values": self.state_values(member)}

    # ------------------------------------------------------------------ exact objectives
    def exact(self) -> ExactProblem:
        """The exact problem of this learner's target and weighting (cached by content).

        Raises:
            ValueError: Beyond the exact joint MDP (``monte_carlo`` is its estimate there).
        """
        if self.target is None:
            raise ValueError("the joint MDP does not fit memory here: see monte_carlo()")
        return exact_problem(
            self.scenario, self.target, self.behaviour, self.gamma, self.cfg.oracle_draws
        )

    def _features_key(self) -> str:
        c = self.cfg
        keys = (
            "features block_width block_height tile_width n_tilings relative_clip "
            "pair_regions order max_degree rbf_per_axis rbf_sigma hidden"
        ).split()
        grid = (self.scenario.grid.nx, self.scenario.grid.ny, self.scenario.n_uavs)
        return repr((grid, {key: getattr(c, key) for key in keys}))

    def fixed_point_weights(self) -> dict[str, torch.Tensor] | None:
        """The reference weights ``{"best", "td", "own"}`` (``targets.fixed_points``), or None.

        None for a network, or features above ``MAX_EXACT_FEATURES``.
        """
        x = self.feature_matrix()
        if x is None:
            return None
        return fixed_points(self.exact(), x, self._features_key(), self.fixed_point(self.cfg))

    def objectives(self, member: int = 0) -> dict[str, float]:
        """The exact objectives of member's values against ``v_pi``, weighted by ``mu``.

        ``value_error`` (VE, eq. 9.1), ``bellman_error`` (BE, 11.21), ``mean_squared_td_error``
        (TDE, 11.24, the reward's noise included) and, where the feature (or, for the
        network, gradient) matrix fits ``MAX_EXACT_FEATURES``, ``projected_bellman_error``
        (PBE, 11.22); with linear features also the mu-weighted squared distances of the
        values to the best approximation (``distance_to_best``), to the TD fixed point
        (``distance_to_td_fixed_point``) and to this learner's own fixed point
        (``distance_to_fixed_point``).

        Beyond the exact joint MDP, the Monte Carlo estimate of VE instead
        (``monte_carlo``, ``deepnoma.approx.monte_carlo``), under names of its own that no
        exact objective has: ``value_error_mc`` and its 95% interval
        ``value_error_mc_ci95_low`` .. ``value_error_mc_ci95_high``.
        """
        if not self.exact_targets:
            labels = self.monte_carlo()
            mc = monte_carlo.monte_carlo_value_error(labels, self.values_at(labels.cells, member))
            return {
                "value_error_mc": mc.estimate,
                "value_error_mc_ci95_low": mc.low,
                "value_error_mc_ci95_high": mc.high,
            }
        exact = self.exact()
        values = self.state_values(member)
        tangent = self.feature_matrix()
        if isinstance(self.features, ValueNetwork) and self.n_states * self.n_features <= (
            MAX_EXACT_FEATURES
        ):
            cells = joint_cells(self.features.nx * self.features.ny, self.n_uavs).unsqueeze(0)
            w = self._weights(member).to("cpu", F64).clone().unsqueeze(0)
            tangent = self.features.value_and_gradient(w, cells)[1][0]
        found = exact.problem.objectives(values, tangent)
        out = {
            "value_error": found["VE"],
            "bellman_error": found["BE"],
            "mean_squared_td_error": found["TDE"],
        }
        if "PBE" in found:
            out["projected_bellman_error"] = found["PBE"]
        fps = self.fixed_point_weights()
        if fps is not None:
            x, mu = self.feature_matrix(), exact.problem.mu
            assert x is not None
            for key, name in (
                ("best", "distance_to_best"),
                ("td", "distance_to_td_fixed_point"),
                ("own", "distance_to_fixed_point"),
            ):
                out[name] = float((mu * (values - x @ fps[key]).square()).sum())
        return out

    def monte_carlo(self) -> monte_carlo.MonteCarloLabels:
        """The Monte Carlo states and labels of this learner's target and weighting (cached).

        Its own streams, seeded ``mc_seed`` (``deepnoma.approx.monte_carlo``).
        """
        c = self.cfg
        return monte_carlo.monte_carlo_labels(
            self.scenario,
            self.target_step,
            self.behaviour_step,
            self.gamma,
            c.mc_states,
            c.mc_rollouts,
            c.mc_tolerance,
            c.mc_seed,
        )

    def prediction_reference(self) -> dict[str, Any]:
        """The target, behaviour, weighting and features, and VE at the reference weights.

        Beyond the exact joint MDP, ``"objective": "monte_carlo"`` and the estimate's
        settings (``"monte_carlo"``: its label, states, rollouts, horizon and the bound on
        its labels' truncation bias) instead of the exact references.
        """
        out: dict[str, Any] = {
            "target": self.target_step.label,
            "behaviour": None if self.behaviour_step is None else self.behaviour_step.label,
            "gamma": self.gamma,
            "weighting": (
                "episodic on-policy distribution of the "
                + ("behaviour" if self.behaviour is not None else "target")
                + f" policy ({self.scenario.episode_length}-slot episodes from the start "
                "distribution)"
            ),
            "features": feature_label(self.cfg),
            "n_features": self.n_features,
            "n_states": self.n_states,
            "oracle_draws": self.cfg.oracle_draws,
            "fixed_point": self.fixed_point(self.cfg).label if self.linear else None,
        }
        if not self.exact_targets:
            out["weighting"] += ", sampled"
            out["objective"] = "monte_carlo"
            out["monte_carlo"] = self.monte_carlo().describe()
            return out
        p = self.exact().problem
        fps = self.fixed_point_weights()
        if fps is not None:
            x = self.feature_matrix()
            assert x is not None
            for key, name in (
                ("best", "best_value_error"),
                ("td", "td_fixed_point_value_error"),
                ("own", "fixed_point_value_error"),
            ):
                diff = x @ fps[key] - p.v_pi
                out[name] = float((p.mu * diff.square()).sum())
        return out


# ---------------------------------------------------------------------- one-step learners
class SemiGradientTD(PredictionLearner):
    """Semi-gradient TD(0) prediction (Sutton & Barto 9.3, ``rules.semi_gradient_td``).

    ``w += alpha (R + gamma v_hat(S') - v_hat(S)) grad v_hat(S)`` on every slot, bootstrapping
    through a truncation from the state it cut at. Linear, it converges to the TD fixed point
    under the episodic on-policy distribution (9.4).
    """

    name: ClassVar[str] = "semi_gradient_td"
    label: ClassVar[str] = "Semi-gradient TD(0)"
    config_class: ClassVar[type[BaseModel]] = PredictionStepConfig

    def _learn(self, data: dict[str, Any], ends: list[bool]) -> list[torch.Tensor]:
        alpha = self.step
        errors = []
        for t in range(len(ends)):
            d = self._slot(data, t)
            value, x = self._value_and_gradient(self.w, d["cells"])
            nv = self._values(self.w, d["next_cells"])
            self.w, delta = rules.semi_gradient_td(
                self.w, x, d["reward"], nv, self.gamma, alpha, d["cont"], value
            )
            errors.append(delta)
        return errors


# ---------------------------------------------------------------------- windowed learners
_HISTORY = ("cells", "reward", "next_cells", "cont", "rho")


class WindowedPrediction(PredictionLearner):
    """A learner whose updates wait for later rewards: n-step windows or episode returns.

    Each member carries the transitions of its current episode not yet updated (the last
    ``n - 1`` for n-step windows, the whole episode so far for Monte Carlo returns) from one
    batch to the next; they are part of its state. At slot ``t`` the window of ``S_{t-n+1}``
    completes and is updated; where the episodes end after slot ``t``, every window still
    open is updated in turn, oldest first (cut at the truncation), each from the weights the
    one before left, as the textbook's episode loop does.
    """

    n_window: int | None = 1  # None: to the episode's end
    bootstrap_at_end: bool = True

    def __init__(self, cfg: PredictionConfig, sim: NomaSimulator, seeds: int | Sequence[int]):
        super().__init__(cfg, sim, seeds)
        # The window of an n-step section (``n_steps``); the class's own otherwise.
        self.n_window = getattr(cfg, "n_steps", type(self).n_window)
        # Per member, its carried transitions by key (``rho`` None: on-policy).
        self.history: list[dict[str, torch.Tensor | None] | None] = [None] * self.n_members

    def _stacked_history(self, like: dict[str, Any]) -> dict[str, Any]:
        """The members' carried transitions as ``[K, B, H, ...]`` (H = 0 when none)."""
        parts: list[dict[str, Any]] = []  # as ``like``: rho is None on-policy, the rest tensors
        for h in self.history:
            if h is None:
                h = {key: None if like[key] is None else like[key][0][:, :0] for key in _HISTORY}
            parts.append(h)
        lengths = {p["reward"].shape[1] for p in parts}
        if len(lengths) != 1:
            raise RuntimeError("the members carry windows of different lengths: resume them alone")
        return {
            key: None if parts[0][key] is None else torch.stack([p[key] for p in parts])
            for key in _HISTORY
        }

    def _learn(self, data: dict[str, Any], ends: list[bool]) -> list[torch.Tensor]:
        hist = self._stacked_history(data)
        errors = []
        for t, end in enumerate(ends):
            step: dict[str, Any] = {
                key: None if v is None else v[:, :, t : t + 1] for key, v in data.items()
            }
            hist = {
                key: None if hist[key] is None else torch.cat([hist[key], step[key]], dim=2)
                for key in _HISTORY
            }
            n = self.n_window
            if n is not None and hist["reward"].shape[2] == n:
                errors.append(self._window(hist, 0, n, True))
                hist = {key: None if v is None else v[:, :, 1:] for key, v in hist.items()}
            if end:
                length = hist["reward"].shape[2]
                for j in range(length):
                    errors.append(self._window(hist, j, length - j, self.bootstrap_at_end))
                hist = {key: None if v is None else v[:, :, :0] for key, v in hist.items()}
        for i in range(self.n_members):
            self.history[i] = {key: None if v is None else v[i].clone() for key, v in hist.items()}
        return errors

    def _window(self, hist: dict[str, Any], j: int, h: int, bootstrap: bool) -> torch.Tensor:
        """Update every member's window of ``h`` steps from carried transition ``j``."""
        cells = hist["cells"][:, :, j]
        rewards = hist["reward"][:, :, j : j + h]
        k, b = rewards.shape[:2]
        nxt = hist["next_cells"][:, :, j : j + h]
        cont = hist["cont"][:, :, j : j + h]
        if bootstrap:
            nv = self._values(self.w, nxt.reshape(k, b * h, -1)).view(k, b, h) * cont
        else:
            nv = torch.zeros_like(rewards)
        stops = cont == 0
        rho = None if hist["rho"] is None else hist["rho"][:, :, j : j + h]
        return self._window_rule(cells, rewards, nv, stops, rho)

    def _window_rule(
        self,
        cells: torch.Tensor,
        rewards: torch.Tensor,
        next_values: torch.Tensor,
        stops: torch.Tensor,
        rho: torch.Tensor | None,
    ) -> torch.Tensor:
        """Apply the rule to windows ``[K, B, h]`` from ``cells [K, B, N]``; the errors."""
        raise NotImplementedError

    def _extra_state(self, member: int) -> dict[str, Any]:
        h = self.history[member]
        return {
            "history": None
            if h is None
            else {k: None if v is None else v.clone() for k, v in h.items()}
        }

    def _load_extra_state(self, state: dict[str, Any], member: int) -> None:
        h = state["history"]
        self.history[member] = (
            None
            if h is None
            else {k: None if v is None else v.to(self.device).clone() for k, v in h.items()}
        )


class NStepTD(WindowedPrediction):
    """n-step semi-gradient TD prediction (Sutton & Barto 9.4 with 7.1, ``rules.n_step_td``).

    ``w += alpha (G_{t:t+n} - v_hat(S_t)) grad v_hat(S_t)``; a window cut by the truncation
    bootstraps from the state it was cut at. ``n_steps=1`` is semi-gradient TD(0). Linear, it
    converges to the n-step fixed point of these truncated windows
    (``objectives.episodic_fixed_point``).
    """

    name: ClassVar[str] = "n_step_td"
    label: ClassVar[str] = "n-step semi-gradient TD"
    config_class: ClassVar[type[BaseModel]] = NStepTDConfig

    def _window_rule(
        self,
        cells: torch.Tensor,
        rewards: torch.Tensor,
        next_values: torch.Tensor,
        stops: torch.Tensor,
        rho: torch.Tensor | None,
    ) -> torch.Tensor:
        value, x = self._value_and_gradient(self.w, cells)
        alpha = self.step
        self.w, error = rules.n_step_td(
            self.w, x, rewards, next_values, self.gamma, alpha, stops, value
        )
        return error


class GradientMC(WindowedPrediction):
    """Gradient Monte Carlo prediction (Sutton & Barto 9.3, ``rules.gradient_mc``).

    At each episode's end, ``w += alpha (G_t - v_hat(S_t)) grad v_hat(S_t)`` for its states in
    order, ``G_t`` the discounted return to the end of the episode (the truncation: no
    bootstrap). Linear, it converges to the mu-weighted projection of these truncated returns
    (``objectives.episodic_fixed_point`` without bootstrap), which is the best approximation
    of ``v_pi`` only as ``gamma^episode_length`` vanishes: the states late in an episode see
    only its rest.
    """

    name: ClassVar[str] = "gradient_mc"
    label: ClassVar[str] = "Gradient Monte Carlo"
    config_class: ClassVar[type[BaseModel]] = PredictionStepConfig
    n_window = None
    bootstrap_at_end = False

    @classmethod
    def fixed_point(cls, cfg: BaseModel) -> FixedPoint:
        """The projection of the returns to the episode's end."""
        return FixedPoint("monte_carlo")

    def _window_rule(
        self,
        cells: torch.Tensor,
        rewards: torch.Tensor,
        next_values: torch.Tensor,
        stops: torch.Tensor,
        rho: torch.Tensor | None,
    ) -> torch.Tensor:
        value, x = self._value_and_gradient(self.w, cells)
        returns = rules.n_step_return(rewards, next_values, self.gamma, stops)
        self.w, error = rules.gradient_mc(self.w, x, returns, self.step, value)
        return error


# ---------------------------------------------------------------------- least squares
class LSTD(PredictionLearner):
    """Least-squares TD (Sutton & Barto 9.8, ``rules.lstd_accumulate`` / ``lstd_weights``).

    Every transition of a batch adds ``x (x - gamma x')^T`` to ``A`` and ``R x`` to ``b``
    (bootstrapping through a truncation), and the weights are ``(A + ridge I)^-1 b`` after
    each batch: no step size. Linear only; it tends to the TD fixed point under the episodic
    on-policy distribution as the sums grow.
    """

    name: ClassVar[str] = "lstd"
    label: ClassVar[str] = "LSTD"
    config_class: ClassVar[type[BaseModel]] = LSTDConfig
    linear_only: ClassVar[bool] = True
    cfg: LSTDConfig

    @classmethod
    def _own_problems(
        cls, scenario: ScenarioConfig, cfg: PredictionConfig, train: TrainConfig, n_features: int
    ) -> list[str]:
        mib = n_features**2 * 8 / 2**20
        if mib <= train.max_table_mib:
            return []
        return [
            f"agent={cls.name} keeps a {n_features} x {n_features} matrix ({mib:,.0f} MiB) "
            f"per seed, above train.max_table_mib={train.max_table_mib:g}: use fewer features"
        ]

    def __init__(self, cfg: LSTDConfig, sim: NomaSimulator, seeds: int | Sequence[int]):
        super().__init__(cfg, sim, seeds)
        f = self.n_features
        self.a = torch.zeros(self.n_members, f, f, dtype=F64, device=self.device)
        self.b = torch.zeros(self.n_members, f, dtype=F64, device=self.device)

    def _learn(self, data: dict[str, Any], ends: list[bool]) -> list[torch.Tensor]:
        k, b, t = data["reward"].shape
        x = self._x(data["cells"].reshape(k, b * t, -1))
        next_x = self._x(data["next_cells"].reshape(k, b * t, -1))
        reward = data["reward"].reshape(k, b * t)
        cont = data["cont"].reshape(k, b * t)
        delta = rules.td_error(
            reward,
            rules.linear_value(self.w, x),
            rules.linear_value(self.w, next_x),
            self.gamma,
            cont,
        )
        self.a, self.b = rules.lstd_accumulate(self.a, self.b, x, reward, next_x, self.gamma, cont)
        self.w = rules.lstd_weights(self.a, self.b, self.cfg.ridge)
        return [delta]

    def _extra_state(self, member: int) -> dict[str, Any]:
        return {"a": self.a[member].clone(), "b": self.b[member].clone()}

    def _load_extra_state(self, state: dict[str, Any], member: int) -> None:
        self.a[member].copy_(state["a"])
        self.b[member].copy_(state["b"])

    def tables(self, member: int = 0) -> dict[str, torch.Tensor]:
        """``w``, ``values`` and the sums ``a`` ``[F, F]`` and ``b`` ``[F]``."""
        return {**super().tables(member), "a": self.a[member].clone(), "b": self.b[member].clone()}
