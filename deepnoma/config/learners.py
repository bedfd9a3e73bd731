"""The built-in learners' config sections (``agents.<name>``) and their registration.

Torch-free, so that the learners' names and keys are known without importing a learner (or
torch): ``deepnoma.config.sections.agent_sections()`` lists them once this module is imported,
which is what the programs' ``--help`` reads. ``deepnoma.config.schema`` re-exports every class
here; ``deepnoma.agents`` checks each learner's ``config_class`` against its section.
"""

from __future__ import annotations

import struct
import sys
from typing import Annotated, Literal

from pydantic import Field, model_validator

from deepnoma.config.base import Count, Probability
from deepnoma.config.base import Section as _Section
from deepnoma.config.sections import SequentialMode, register_agent_section

__all__ = [
    "BUILTIN_SECTIONS",
    "DTYPE_MAX",
    "DeepQConfig",
    "DqnConfig",
    "EpsilonSchedule",
    "GradientTDConfig",
    "GreedyGQConfig",
    "IdqnConfig",
    "LSTDConfig",
    "LinearQConfig",
    "LinearSarsaConfig",
    "NStepTDConfig",
    "OffPolicyConfig",
    "OffPolicyNStepConfig",
    "PredictionConfig",
    "PredictionStepConfig",
    "QmixConfig",
    "TabularQConfig",
    "VdnConfig",
]


DTYPE_MAX = {
    "float32": struct.unpack("<f", bytes.fromhex("ffff7f7f"))[0],
    "float64": sys.float_info.max,
}
"""The largest finite value of each table dtype (IEEE 754; ``torch.finfo(dtype).max``, without
importing torch)."""


def _check_tilings(n_tilings: int, tile_width: int) -> None:
    """Refuse tilings that coincide: on whole cells, tiling t and t + tile_width are one."""
    if n_tilings > tile_width:
        raise ValueError(
            f"n_tilings={n_tilings} > tile_width={tile_width}: on a grid of whole "
            "cells tilings t and t + tile_width coincide; use n_tilings <= tile_width"
        )


class EpsilonSchedule(_Section):
    """Exploration rate as a function of the env steps collected so far.

    Attributes:
        start: Epsilon at step 0.
        end: Epsilon after ``decay_frames`` env steps (and from then on).
        decay_frames: Env steps (summed over the parallel copies) over which epsilon decays.
        kind: "linear" or "exponential" (geometric from ``start`` to ``end``).
    """

    start: Probability = 1.0
    end: Probability = 0.05
    decay_frames: Count = Field(2_000_000, gt=0)
    kind: Literal["linear", "exponential"] = "linear"

    @model_validator(mode="after")
    def _decreasing(self) -> EpsilonSchedule:
        if self.end > self.start:
            raise ValueError(f"end={self.end} is above start={self.start}: epsilon must decay")
        if self.kind == "exponential" and self.end == 0:
            raise ValueError("end=0 with kind=exponential never arrives: use end > 0 or linear")
        return self


class TabularQConfig(_Section, SequentialMode):
    """Hyper-parameters of the tabular Q-learners (the paper gives none).

    Attributes:
        alpha: Step size of the Q-learning update (eqs. 6 and 22); with
            ``alpha_schedule=visits`` the step size of an entry's first update.
        alpha_schedule: "constant", or "visits": the n-th update of an entry takes
            ``max(alpha_min, alpha * n^-alpha_power)``, which satisfies the Robbins-Monro
            conditions for ``alpha_power`` in (0.5, 1] and so converges despite noisy rewards.
        alpha_power: Decay exponent of the "visits" schedule.
        alpha_min: Floor of the "visits" schedule.
        gamma: Discount factor; the task is continuing, so it must be < 1.
        epsilon: Exploration schedule of the epsilon-greedy behaviour policy.
        init_q: Initial value of every table entry.
        mode: "batched" (B copies share the table, one vectorized update per collector batch,
            repeats of a (state, action) pair applied as sequential updates would) or
            "sequential" (B = 1 and one update per env step: the paper's algorithm step for step).
        dtype: Table dtype.
    """

    alpha: float = Field(0.1, gt=0.0, le=1.0)
    alpha_schedule: Literal["constant", "visits"] = "constant"
    alpha_power: float = Field(1.0, gt=0.5, le=1.0)
    alpha_min: float = Field(0.0, ge=0.0, le=1.0)
    gamma: float = Field(0.9, ge=0.0, lt=1.0)
    epsilon: EpsilonSchedule = Field(default_factory=EpsilonSchedule)
    init_q: float = Field(0.0, allow_inf_nan=False)
    mode: Literal["batched", "sequential"] = "batched"
    dtype: Literal["float32", "float64"] = "float32"

    @model_validator(mode="after")
    def _init_q_fits_the_table(self) -> TabularQConfig:
        largest = DTYPE_MAX[self.dtype]
        if abs(self.init_q) > largest:
            raise ValueError(
                f"init_q={self.init_q!r} does not fit the {self.dtype} table (its largest "
                f"value is {largest:.4g}): give a smaller init_q, or dtype=float64"
            )
        return self


class _LinearConfig(_Section, SequentialMode):
    """The keys every linear learner of joint actions shares.

    ``linear_sarsa``, ``linear_q`` and ``greedy_gq``: their sections say what each key means.
    """

    alpha: float = Field(0.1, gt=0.0, le=1.0)
    gamma: float = Field(0.9, ge=0.0, lt=1.0)
    epsilon: EpsilonSchedule = Field(default_factory=EpsilonSchedule)
    features: Literal["onehot", "tiles"] = "onehot"
    relative_clip: Count = Field(2, ge=0)
    tile_width: Count = Field(4, gt=0)
    n_tilings: Count = Field(4, gt=0)
    pair_regions: Count = Field(5, ge=0)
    batch_step: Literal["repeat_aware", "sum"] = "repeat_aware"
    mode: Literal["batched", "sequential"] = "batched"
    dtype: Literal["float32", "float64"] = "float32"

    @model_validator(mode="after")
    def _distinct_tilings(self) -> _LinearConfig:
        _check_tilings(self.n_tilings, self.tile_width)
        return self


class LinearSarsaConfig(_LinearConfig):
    """Hyper-parameters of centralized linear semi-gradient Sarsa (``agents.linear_sarsa``).

    Attributes:
        variant: "differential" (Sutton & Barto 10.3, average reward: the task is continuing)
            or "discounted" (10.1's semi-gradient Sarsa with discount ``gamma``).
        alpha: Step size of ``q(s, a)`` per transition; each of the ``n_active`` active weights
            moves by ``alpha / n_active * delta``.
        beta: Step size of the average-reward estimate (differential only).
        gamma: Discount factor (discounted only; also the discount the report's value-iteration
            oracle uses for this learner).
        epsilon: Exploration schedule of the epsilon-greedy behaviour policy (joint actions).
        n_steps: n of the n-step return (Sutton & Barto 10.2 and 10.5): 1 is one-step Sarsa
            (10.1, 10.3); a window is cut where an episode ends inside it.
        features: "onehot" (each UAV's cell) or "tiles" (tile coding of each UAV's cell).
        relative_clip: Pair features: one-hot of each UAV pair's offset clipped to
            ``[-K, K]^2``; 0 disables them. ``K >= 2`` resolves every one-move collision.
        tile_width: Tile side in cells ("tiles" only).
        n_tilings: Tilings, shifted by ``(t, 3t) mod tile_width`` cells ("tiles" only).
        pair_regions: Pair-region features: one-hot of each UAV pair's coarse regions (squares
            of this many cells), so one UAV's move can depend on where the others are; 0
            disables them.
        batch_step: How a weight touched by several transitions of one batch moves:
            "repeat_aware" (a geometric mix of their corrections, bounded like sequential steps)
            or "sum" (the plain synchronous semi-gradient sum; diverges with many copies).
        mode: "batched" (B copies, one synchronous step per collector batch) or "sequential"
            (B = 1 and one step per env step: the textbook algorithm step for step).
        dtype: Weight dtype.
    """

    variant: Literal["differential", "discounted"] = "differential"
    beta: float = Field(0.01, gt=0.0, le=1.0)
    n_steps: Count = Field(1, gt=0, le=64)


class LinearQConfig(_LinearConfig):
    """Hyper-parameters of semi-gradient Q-learning with linear features (``agents.linear_q``).

    Off-policy control with function approximation and bootstrapping: Sutton & Barto's deadly
    triad (11.3). The values, features and exploration are ``linear_sarsa``'s.

    Attributes:
        alpha: Step size of ``q(s, a)`` per transition; each of the ``n_active`` active weights
            moves by ``alpha / n_active * delta``.
        gamma: Discount factor (also the report's value-iteration discount for this learner).
        epsilon: Exploration schedule of the epsilon-greedy behaviour policy (joint actions).
        features: "onehot" (each UAV's cell) or "tiles" (tile coding of each UAV's cell).
        relative_clip: Pair offset features clipped to ``[-K, K]^2`` (0: none).
        tile_width: Tile side in cells ("tiles" only).
        n_tilings: Tilings, shifted by ``(t, 3t) mod tile_width`` cells ("tiles" only).
        pair_regions: Pair-region features, squares of this many cells (0: none).
        batch_step: How a weight touched by several transitions of one batch moves:
            "repeat_aware" (a geometric mix of their corrections, bounded like sequential steps)
            or "sum" (the plain synchronous semi-gradient sum; diverges with many copies).
        mode: "batched" (B copies, one synchronous step per collector batch) or "sequential"
            (B = 1 and one step per env step: the textbook algorithm step for step).
        dtype: Weight dtype.
    """


class GreedyGQConfig(_LinearConfig):
    """Hyper-parameters of Greedy-GQ (Maei, Szepesvari, Bhatnagar & Sutton 2010; ``greedy_gq``).

    The gradient-TD control method of Sutton & Barto 11.7's family: linear, off-policy, with
    secondary weights ``u`` that estimate the expected TD error given the features. The values,
    features and exploration are ``linear_sarsa``'s. Maei et al.'s convergence proof puts ``u``
    on the faster of two decreasing step-size schedules; with constant steps ``beta = alpha =
    0.1`` reaches the tiny optimum on every seed tried, larger ``beta`` less reliably.

    Attributes:
        alpha: Step size of the values ``w``: each of the ``n_active`` active weights of
            ``x(s, a)`` moves by ``alpha / n_active * delta`` (and those of the greedy next
            feature vector by ``-alpha / n_active * gamma * u . x(s, a)``).
        beta: Step size of ``u``, applied the same way (``beta / n_active`` per active weight).
        gamma: Discount factor (also the report's value-iteration discount for this learner).
        epsilon: Exploration schedule of the epsilon-greedy behaviour policy (joint actions).
        features: "onehot" (each UAV's cell) or "tiles" (tile coding of each UAV's cell).
        relative_clip: Pair offset features clipped to ``[-K, K]^2`` (0: none).
        tile_width: Tile side in cells ("tiles" only).
        n_tilings: Tilings, shifted by ``(t, 3t) mod tile_width`` cells ("tiles" only).
        pair_regions: Pair-region features, squares of this many cells (0: none).
        batch_step: How a weight touched by several transitions of one batch moves
            ("repeat_aware" or "sum", as for ``linear_q``; a transition's two corrections of
            one weight are added first).
        mode: "batched" or "sequential" (B = 1 and one step per env step).
        dtype: Weight dtype.
    """

    beta: float = Field(0.1, gt=0.0, le=1.0)


class PredictionConfig(_Section):
    """What every prediction learner of Sutton & Barto's chapters 9 and 11 shares.

    A prediction learner estimates the values ``v_pi`` of a fixed target policy from the data
    of the policy it acts by, and is scored by its exact value error against ``v_pi`` on the
    joint MDP (``deepnoma.approx.targets``), or beyond the joint MDP's bound by a Monte Carlo
    estimate of it with a 95% interval (the ``mc_*`` keys). Each feature setting below belongs
    to one value of ``features`` and is ignored by the others.

    Attributes:
        gamma: Discount of the values learned; the task is continuing, so it must be < 1.
        target: The policy whose values are learned: "uniform" (every UAV uniformly among its
            allowed moves), "greedy" or "epsilon_greedy" (around the greedy joint action of
            ``target_run``'s learner, or of value iteration's Q* without a run) or "optimal"
            (greedy of Q*). On-policy learners act by it.
        target_epsilon: Exploration probability of ``target=epsilon_greedy``: a uniform joint
            action among the allowed ones instead of the greedy one.
        target_run: A finished run folder of this scenario, of a control learner, whose greedy
            policy ``target=greedy`` or ``epsilon_greedy`` is built around (read from its final
            checkpoint); null: value iteration's Q*.
        features: The value function: "aggregation" (state aggregation: each UAV's cell in
            blocks of ``block_width x block_height`` cells, one feature per joint group; 1 x 1
            is the table lookup), "tiles" (tile coding of each UAV's cell, plus a bias),
            "polynomial" or "fourier" (bases of ``order`` on the UAVs' normalized
            coordinates), "rbf" (Gaussian radial basis functions on them) or "network" (a
            small tanh perceptron on them; ``hidden``).
        block_width: Aggregation block width in cells, along x ("aggregation" only).
        block_height: Aggregation block height in cells, along y ("aggregation" only).
        tile_width: Tile side in cells ("tiles" only).
        n_tilings: Tilings, shifted by ``(t, 3t) mod tile_width`` cells ("tiles" only).
        relative_clip: Pair-offset features of the tile coding: each UAV pair's offset clipped
            to ``[-K, K]^2``, one-hot; 0: none ("tiles" only).
        pair_regions: Pair-region features of the tile coding (squares of this many cells);
            0: none ("tiles" only).
        order: Largest exponent or frequency per coordinate ("polynomial", "fourier").
        max_degree: Keep the terms whose exponents or frequencies sum to at most this; null:
            all ``(order + 1)^(2N)`` ("polynomial", "fourier").
        rbf_per_axis: Centers per normalized coordinate, on a regular grid ("rbf" only).
        rbf_sigma: Width of the radial basis functions; null: the centers' spacing.
        hidden: Hidden layer widths of the network ("network" only).
        oracle_draws: User draws (seed 0) behind the joint MDP's expected rewards, from which
            the exact targets (and Q*) are computed.
        mc_states: Beyond the presets whose joint MDP fits memory (``G^N x A^N > 5e7``, e.g.
            n4_uav), VE is a Monte Carlo estimate with a 95% interval
            (``deepnoma.approx.monte_carlo``): the states sampled from the data's episodic
            distribution mu, one training episode each (>= 2; unused where VE is exact).
        mc_rollouts: Rollouts of the target policy from each sampled state, whose mean
            discounted return labels it (>= 2: their variance is subtracted).
        mc_tolerance: The largest truncation bias of a label: the rollouts last the least
            horizon H with ``gamma^H r_max / (1 - gamma) <= mc_tolerance`` (``r_max`` a bound
            on every slot's reward), in the values' units.
        mc_seed: Seed of the Monte Carlo estimate's own streams (the same for every run and
            seed by default: every learner is scored on the same states and labels).
    """

    gamma: float = Field(0.9, ge=0.0, lt=1.0)
    target: Literal["uniform", "greedy", "epsilon_greedy", "optimal"] = "uniform"
    target_epsilon: Probability = 0.1
    target_run: str | None = Field(None, min_length=1)
    features: Literal["aggregation", "tiles", "polynomial", "fourier", "rbf", "network"] = "tiles"
    block_width: Count = Field(1, gt=0)
    block_height: Count = Field(1, gt=0)
    tile_width: Count = Field(4, gt=0)
    n_tilings: Count = Field(4, gt=0)
    relative_clip: Count = Field(0, ge=0)
    pair_regions: Count = Field(0, ge=0)
    order: Count = Field(2, ge=0, le=20)
    max_degree: Count | None = Field(None, ge=0)
    rbf_per_axis: Count = Field(3, gt=0)
    rbf_sigma: float | None = Field(None, gt=0.0)
    hidden: list[Annotated[Count, Field(gt=0)]] = Field(default_factory=lambda: [32], min_length=1)
    oracle_draws: Count = Field(1024, gt=0)
    mc_states: Count = Field(256, ge=2, le=65536)
    mc_rollouts: Count = Field(16, ge=2, le=4096)
    mc_tolerance: float = Field(0.01, gt=0.0, allow_inf_nan=False)
    mc_seed: Count = Field(0, ge=0, le=2**63 - 1)

    @model_validator(mode="after")
    def _consistent_prediction(self) -> PredictionConfig:
        if self.features == "tiles":
            _check_tilings(self.n_tilings, self.tile_width)
        if self.target_run is not None and self.target not in ("greedy", "epsilon_greedy"):
            raise ValueError(
                f"target_run={self.target_run!r} is read only by target=greedy or "
                f"epsilon_greedy, not target={self.target}: set one of them, or target_run=null"
            )
        return self


class PredictionStepConfig(PredictionConfig):
    """A semi-gradient prediction learner (``gradient_mc``, ``semi_gradient_td``).

    Every ``PredictionConfig`` field, and:

    Attributes:
        alpha: Step size. With linear features it is in units of ``1 / max_s ||x(s)||^2``
            (Sutton & Barto 9.6's ``1 / E[x^T x]``): a state's value moves by at most
            ``alpha`` of its error per update, whatever the features; with
            ``features=network`` it is the raw step of the parameters.
        alpha_decay_frames: With a value ``tau``, the step size after ``f`` env steps (per
            seed) is ``alpha * tau / (tau + f)``: a harmonic decay, which meets the
            stochastic-approximation conditions (Sutton & Barto 2.7, 9.4) so that the weights
            settle at the fixed point instead of fluctuating around it; null: constant.
        initial_value: ``v_hat`` at the start, as nearly as the features allow: the
            least-squares weights of this constant over the joint states (exact for features
            that span a constant: aggregation, tiles with their bias, polynomial, Fourier;
            the network's output bias). Starting near the values' level spares the slow mode
            of a discounted task (its mean value converges at a rate of ``1 - gamma``).
    """

    alpha: float = Field(0.1, gt=0.0, le=1.0)
    alpha_decay_frames: Count | None = Field(None, gt=0)
    initial_value: float = Field(0.0, allow_inf_nan=False)


class NStepTDConfig(PredictionStepConfig):
    """n-step semi-gradient TD (``n_step_td``).

    Every ``PredictionStepConfig`` field, and:

    Attributes:
        n_steps: n, the steps of each window (1: TD(0)); a window is cut at the episode's
            truncation and bootstraps there.
    """

    n_steps: Count = Field(4, gt=0, le=1000)


class LSTDConfig(PredictionConfig):
    """Least-squares TD (``lstd``), linear features only.

    Every ``PredictionConfig`` field, and:

    Attributes:
        ridge: The ``epsilon`` of ``(A + epsilon I)^-1 b``: keeps the early ``A`` invertible;
            its pull on the weights fades as the sums grow.
    """

    ridge: float = Field(1.0, gt=0.0)


class OffPolicyConfig(PredictionStepConfig):
    """An off-policy prediction learner (``off_policy_td``, ``emphatic_td``).

    Every ``PredictionStepConfig`` field (the target defaults to the optimal policy), and:

    Attributes:
        behaviour: The policy that acts: "uniform" or "epsilon_greedy" (around the target's
            greedy joint action, with ``behaviour_epsilon``). The importance ratios
            ``pi(a|s) / b(a|s)`` correct for it.
        behaviour_epsilon: Exploration probability of ``behaviour=epsilon_greedy`` (> 0, so
            that it takes every action the target may take).
    """

    target: Literal["uniform", "greedy", "epsilon_greedy", "optimal"] = "optimal"
    behaviour: Literal["uniform", "epsilon_greedy"] = "epsilon_greedy"
    behaviour_epsilon: float = Field(0.5, gt=0.0, le=1.0)

    @model_validator(mode="after")
    def _behaviour_around_a_table(self) -> OffPolicyConfig:
        if self.behaviour == "epsilon_greedy" and self.target == "uniform":
            raise ValueError(
                "behaviour=epsilon_greedy explores around the target's greedy action, and "
                "target=uniform has none: set behaviour=uniform or another target"
            )
        return self


class OffPolicyNStepConfig(OffPolicyConfig):
    """Per-decision off-policy n-step TD (``off_policy_n_step_td``).

    Every ``OffPolicyConfig`` field, and:

    Attributes:
        n_steps: n, the steps of each window (1: off-policy TD(0)); cut at the truncation,
            bootstrapping there.
    """

    n_steps: Count = Field(4, gt=0, le=1000)


class GradientTDConfig(OffPolicyConfig):
    """The gradient-TD learners GTD2 and TDC (``gtd2``, ``tdc``), linear features only.

    Every ``OffPolicyConfig`` field, and:

    Attributes:
        beta: Step size of the secondary weights ``v`` (in the units of ``alpha``).
    """

    beta: float = Field(0.05, gt=0.0, le=1.0)


def _default_deep_epsilon() -> EpsilonSchedule:
    return EpsilonSchedule(start=1.0, end=0.05, decay_frames=100_000)


class DeepQConfig(_Section):
    """Hyper-parameters shared by the deep Q-learners (``dqn``, ``idqn``, ``vdn``, ``qmix``).

    Reward normalization: next to the -50 collision penalty, the per-slot sum-rate differs
    little between good and poor cells (``tiny_1uav``: 20.69 to 20.93 bit/s/Hz, so raw Q-values
    near 209 differ by about 0.2 between actions). The loss therefore sees rewards mapped by
    ``r -> (r - loc) * scale``: with ``reward_norm="running"`` ``loc`` and ``1 / scale`` are the
    mean and standard deviation of every reward collected so far (cumulative statistics, part
    of the checkpoint, so the targets settle as data accumulates); with ``"fixed"``,
    ``loc = -reward_shift`` and ``scale = reward_scale`` (``reward_shift=0, reward_scale=1``:
    raw rewards). The map is applied to the sampled transitions at the loss input (to n-step
    sums with the matching discounted shift); the replay buffer stores raw rewards. Because
    the task never terminates, a shift and a positive scale of every reward leave the optimal
    policy unchanged.

    Attributes:
        gamma: Discount factor; the task is continuing, so it must be < 1.
        lr: Adam step size.
        hidden: Hidden layer widths of the Q-network (per agent for idqn, vdn and qmix).
        activation: Hidden activation: "relu", "tanh" or "elu".
        batch_size: Transitions per gradient step.
        buffer_size: Replay capacity in single transitions (oldest overwritten first).
        learning_starts: Env steps (summed over the copies) collected before the first
            gradient step.
        updates_per_batch: Gradient steps per collector batch of ``train.envs *
            train.steps_per_batch`` env steps.
        target_update: "soft" (Polyak averaging with ``tau`` after every gradient step) or
            "hard" (copy every ``hard_update_interval`` gradient steps).
        tau: Soft update rate: ``target <- (1 - tau) * target + tau * online``.
        hard_update_interval: Gradient steps between two hard copies.
        max_grad_norm: Clip the global L2 norm of the gradient to this; None disables.
        loss: TD loss: "l2" or "smooth_l1" (Huber).
        n_steps: n of the n-step return (1: one-step Q-learning). A window stops at an
            episode's truncation and bootstraps there with ``gamma^m``.
        epsilon: Exploration schedule of the epsilon-greedy behaviour policy.
        reward_norm: "running" (standardize by running statistics) or "fixed" (the affine
            map below), see above.
        reward_shift: Added to every reward when ``reward_norm="fixed"``.
        reward_scale: Multiplies every shifted reward when ``reward_norm="fixed"``.
        encoder: How the demand map enters the network when the scenario publishes one
            (``scenario.observation.demand``): "mlp" (the flattened map through one layer) or
            "cnn" (two 3x3 convolutions, the second of stride 2, then one layer). Its
            features are appended to every UAV's observation (to the state for dqn). Unused
            without a demand map; the replay stores the map of every transition.
        encoder_features: Width of the encoder's output.
    """

    gamma: float = Field(0.9, ge=0.0, lt=1.0)
    lr: float = Field(1e-3, gt=0.0)
    hidden: list[Annotated[Count, Field(gt=0)]] = Field(
        default_factory=lambda: [128, 128], min_length=1
    )
    activation: Literal["relu", "tanh", "elu"] = "relu"
    batch_size: Count = Field(256, gt=0)
    buffer_size: Count = Field(100_000, gt=0)
    learning_starts: Count = Field(2_000, ge=0)
    updates_per_batch: Count = Field(32, gt=0)
    target_update: Literal["soft", "hard"] = "soft"
    tau: float = Field(0.01, gt=0.0, le=0.5)
    hard_update_interval: Count = Field(250, gt=0)
    max_grad_norm: float | None = Field(10.0, gt=0.0)
    loss: Literal["l2", "smooth_l1"] = "l2"
    n_steps: Count = Field(1, gt=0)
    epsilon: EpsilonSchedule = Field(default_factory=_default_deep_epsilon)
    reward_norm: Literal["running", "fixed"] = "running"
    reward_shift: float = Field(0.0, allow_inf_nan=False)
    reward_scale: float = Field(1.0, gt=0.0, allow_inf_nan=False)
    encoder: Literal["mlp", "cnn"] = "mlp"
    encoder_features: Count = Field(32, gt=0)


class DqnConfig(DeepQConfig):
    """Centralized DQN over the joint action (``agents.dqn``).

    Every ``DeepQConfig`` field, and:

    Attributes:
        double_dqn: Double DQN target: the online net picks the next joint action, the target
            net values it.
        dueling: Dueling head (state value + mean-centred advantages) instead of a plain MLP.
    """

    double_dqn: bool = True
    dueling: bool = False


class IdqnConfig(DeepQConfig):
    """Independent DQN per UAV with shared parameters (``agents.idqn``).

    Every ``DeepQConfig`` field, and:

    Attributes:
        reward: "per_uav" (each UAV learns from its eq. (20) reward) or "team" (every UAV
            learns from the eq. (7) team reward).
        double_dqn: Double DQN target (per UAV).
    """

    reward: Literal["per_uav", "team"] = "per_uav"
    double_dqn: bool = True


class VdnConfig(DeepQConfig):
    """Value decomposition networks (``agents.vdn``): the ``DeepQConfig`` fields, no others.

    The team value is the sum of the per-UAV values; trained on the team reward (eq. 7).
    """


class QmixConfig(DeepQConfig):
    """QMIX (``agents.qmix``).

    Every ``DeepQConfig`` field, and:

    Attributes:
        mixing_embed_dim: Width of the monotonic mixing network conditioned on ``"state"``.
    """

    mixing_embed_dim: Count = Field(32, gt=0)


# The built-in learners' sections, registered here, in the config layer, so that a config names
# them without importing deepnoma.agents (which checks each learner's config_class against
# them). A learner defined anywhere else gets its section from deepnoma.agents.register_agent.
BUILTIN_SECTIONS: tuple[tuple[str, type[_Section]], ...] = (
    ("central_q", TabularQConfig),
    ("decentral_q", TabularQConfig),
    ("independent_q", TabularQConfig),
    ("linear_sarsa", LinearSarsaConfig),
    ("dqn", DqnConfig),
    ("idqn", IdqnConfig),
    ("vdn", VdnConfig),
    ("qmix", QmixConfig),
    ("linear_q", LinearQConfig),
    ("greedy_gq", GreedyGQConfig),
    ("gradient_mc", PredictionStepConfig),
    ("semi_gradient_td", PredictionStepConfig),
    ("n_step_td", NStepTDConfig),
    ("lstd", LSTDConfig),
    ("off_policy_td", OffPolicyConfig),
    ("off_policy_n_step_td", OffPolicyNStepConfig),
    ("gtd2", GradientTDConfig),
    ("tdc", GradientTDConfig),
    ("emphatic_td", OffPolicyConfig),
)
"""The built-in learners' names and config classes, in the order ``agent=`` lists them."""

for _name, _section in BUILTIN_SECTIONS:
    register_agent_section(_name, _section)
