"""The typed schema of every deepnoma config; presets in ``configs/*.yaml`` are instances of it.

Each section is a frozen, strict pydantic model: unknown keys, wrong types and impossible values
are rejected with the key path before anything runs (``deepnoma.config.load_config`` turns those
errors into one readable message).
"""

from __future__ import annotations

from typing import Annotated, Literal

import torch
from pydantic import BaseModel, ConfigDict, Field, model_validator

from deepnoma.physics import ChannelParams

__all__ = [
    "AGENT_NAMES",
    "DQN_MAX_JOINT_ACTIONS",
    "LINEAR_SARSA_MAX_JOINT_ACTIONS",
    "AgentsConfig",
    "Cluster",
    "Config",
    "DeepQConfig",
    "DqnConfig",
    "EpsilonSchedule",
    "EvalConfig",
    "GridConfig",
    "IdqnConfig",
    "LinearSarsaConfig",
    "QmixConfig",
    "RuntimeConfig",
    "ScenarioConfig",
    "TabularQConfig",
    "TrainConfig",
    "UserModel",
    "VdnConfig",
]

Probability = Annotated[float, Field(ge=0.0, le=1.0, allow_inf_nan=False)]
Cell = Annotated[list[int], Field(min_length=2, max_length=2)]


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)


class GridConfig(_Section):
    """Grid size, eq. (2).

    Attributes:
        nx: Cells along x.
        ny: Cells along y.
    """

    nx: int = Field(20, gt=0)
    ny: int = Field(10, gt=0)

    @property
    def n_cells(self) -> int:
        """Number of cells ``Nx * Ny``."""
        return self.nx * self.ny


class Cluster(_Section):
    """A rectangle of cells where a user appears each slot with probability ``p``.

    Attributes:
        x: Inclusive 1-based range ``[x_min, x_max]``.
        y: Inclusive 1-based range ``[y_min, y_max]``.
        p: Per-cell, per-slot presence probability.
    """

    x: Cell
    y: Cell
    p: Probability = 0.7

    @model_validator(mode="after")
    def _ordered(self) -> Cluster:
        for name in ("x", "y"):
            lo, hi = getattr(self, name)
            if lo > hi:
                raise ValueError(f"{name}=[{lo}, {hi}] is empty: write it as [min, max]")
        return self


class UserModel(_Section):
    """Where users appear: a list of clusters, or a full per-cell probability map (not both).

    Attributes:
        clusters: Rectangular clusters, each with its own presence probability.
        prob_map: ``Nx`` rows of ``Ny`` probabilities; ``prob_map[x-1][y-1]`` is cell (x, y).
    """

    clusters: list[Cluster] = Field(default_factory=list)
    prob_map: list[list[Probability]] | None = None

    @model_validator(mode="after")
    def _one_kind(self) -> UserModel:
        if self.prob_map is not None and self.clusters:
            raise ValueError("give either `clusters` or `prob_map`, not both")
        return self


class ScenarioConfig(_Section):
    """One uplink NOMA scenario: grid, channel, users, UAVs and episodes.

    Attributes:
        name: Label used in run folders and plots.
        grid: Grid size.
        n_uavs: Number of UAVs N.
        channel: Channel and penalty parameters (eqs. 7-11, 20).
        users: User presence model.
        hover: Add a fifth "hover" action (the paper has only the four moves).
        episode_length: Slots per episode; episodes end by truncation only (continuing task).
        start: Fixed start cells, one ``[x, y]`` per UAV; random distinct cells when None.
        test_start: Start cells of the evaluation scenario (the paper: UAVs on the right edge).
    """

    name: str = "paper_2uav"
    grid: GridConfig = Field(default_factory=GridConfig)
    n_uavs: int = Field(2, gt=0)
    channel: ChannelParams = Field(default_factory=ChannelParams)
    users: UserModel = Field(default_factory=UserModel)
    hover: bool = False
    episode_length: int = Field(40, gt=0)
    start: list[Cell] | None = None
    test_start: list[Cell] | None = None

    @property
    def n_actions(self) -> int:
        """Actions per UAV: 4 moves, plus hover if enabled."""
        return 5 if self.hover else 4

    @model_validator(mode="after")
    def _fits_grid(self) -> ScenarioConfig:
        nx, ny = self.grid.nx, self.grid.ny
        if self.n_uavs > self.grid.n_cells:
            raise ValueError(
                f"n_uavs={self.n_uavs} is more than the {self.grid.n_cells} cells of the "
                f"{nx}x{ny} grid: UAVs need distinct cells"
            )
        seen: dict[tuple[int, int], int] = {}
        for i, c in enumerate(self.users.clusters):
            if not (1 <= c.x[0] and c.x[1] <= nx and 1 <= c.y[0] and c.y[1] <= ny):
                raise ValueError(
                    f"users.clusters.{i} (x={c.x}, y={c.y}) lies off the {nx}x{ny} grid: "
                    f"x must be within [1, {nx}] and y within [1, {ny}]"
                )
            for x in range(c.x[0], c.x[1] + 1):
                for y in range(c.y[0], c.y[1] + 1):
                    if (x, y) in seen:
                        raise ValueError(
                            f"users.clusters.{i} overlaps users.clusters.{seen[(x, y)]} at cell "
                            f"({x}, {y}): a cell holds at most one user, clusters must not overlap"
                        )
                    seen[(x, y)] = i
        pm = self.users.prob_map
        if pm is not None and (len(pm) != nx or any(len(row) != ny for row in pm)):
            shape = f"{len(pm)}x{sorted({len(r) for r in pm})}"
            raise ValueError(f"users.prob_map has shape {shape}; it must be {nx} rows of {ny}")
        for key in ("start", "test_start"):
            cells = getattr(self, key)
            if cells is None:
                continue
            if len(cells) != self.n_uavs:
                raise ValueError(
                    f"{key} gives {len(cells)} cells for n_uavs={self.n_uavs}: give one per UAV"
                )
            for j, (x, y) in enumerate(cells):
                if not (1 <= x <= nx and 1 <= y <= ny):
                    raise ValueError(f"{key}.{j}=[{x}, {y}] is off the 1-based {nx}x{ny} grid")
            if len({tuple(c) for c in cells}) != len(cells):
                raise ValueError(
                    f"{key}={cells} puts two UAVs in one cell: start cells must differ"
                )
        return self

    def probability_map(self, dtype: torch.dtype = torch.float64) -> torch.Tensor:
        """Per-cell user presence probability, ``[Nx, Ny]`` with ``[x-1, y-1]`` for cell (x, y)."""
        if self.users.prob_map is not None:
            return torch.tensor(self.users.prob_map, dtype=dtype)
        pmap = torch.zeros(self.grid.nx, self.grid.ny, dtype=dtype)
        for c in self.users.clusters:
            pmap[c.x[0] - 1 : c.x[1], c.y[0] - 1 : c.y[1]] = c.p
        return pmap


class RuntimeConfig(_Section):
    """Where and how the computation runs.

    Attributes:
        threads: torch intra-op threads. 1 by default: small-tensor env stepping stalls with 2
            threads on a 2-core machine (measured 30x slower); see the README before raising it.
        device: torch device of the env and learners ("cpu", "cuda", "cuda:1", ...).
    """

    threads: int = Field(1, gt=0)
    device: str = "cpu"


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
    decay_frames: int = Field(2_000_000, gt=0)
    kind: Literal["linear", "exponential"] = "linear"

    @model_validator(mode="after")
    def _decreasing(self) -> EpsilonSchedule:
        if self.end > self.start:
            raise ValueError(f"end={self.end} is above start={self.start}: epsilon must decay")
        if self.kind == "exponential" and self.end == 0:
            raise ValueError("end=0 with kind=exponential never arrives: use end > 0 or linear")
        return self


class TabularQConfig(_Section):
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


LINEAR_SARSA_MAX_JOINT_ACTIONS = 5**4
"""Most joint actions ``A^N`` of ``linear_sarsa`` (N <= 4, hover included): one weight row each."""


class LinearSarsaConfig(_Section):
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
    alpha: float = Field(0.1, gt=0.0, le=1.0)
    beta: float = Field(0.01, gt=0.0, le=1.0)
    gamma: float = Field(0.9, ge=0.0, lt=1.0)
    epsilon: EpsilonSchedule = Field(default_factory=EpsilonSchedule)
    features: Literal["onehot", "tiles"] = "onehot"
    relative_clip: int = Field(2, ge=0)
    tile_width: int = Field(4, gt=0)
    n_tilings: int = Field(4, gt=0)
    pair_regions: int = Field(5, ge=0)
    batch_step: Literal["repeat_aware", "sum"] = "repeat_aware"
    mode: Literal["batched", "sequential"] = "batched"
    dtype: Literal["float32", "float64"] = "float32"

    @model_validator(mode="after")
    def _distinct_tilings(self) -> LinearSarsaConfig:
        if self.n_tilings > self.tile_width:
            raise ValueError(
                f"n_tilings={self.n_tilings} > tile_width={self.tile_width}: on a grid of whole "
                "cells tilings t and t + tile_width coincide; use n_tilings <= tile_width"
            )
        return self


DQN_MAX_JOINT_ACTIONS = 4**4
"""Most joint-action outputs ``A^N`` the centralized ``dqn`` accepts (N <= 4 with four moves)."""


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
    """

    gamma: float = Field(0.9, ge=0.0, lt=1.0)
    lr: float = Field(1e-3, gt=0.0)
    hidden: list[Annotated[int, Field(gt=0)]] = Field(
        default_factory=lambda: [128, 128], min_length=1
    )
    activation: Literal["relu", "tanh", "elu"] = "relu"
    batch_size: int = Field(256, gt=0)
    buffer_size: int = Field(100_000, gt=0)
    learning_starts: int = Field(2_000, ge=0)
    updates_per_batch: int = Field(32, gt=0)
    target_update: Literal["soft", "hard"] = "soft"
    tau: float = Field(0.01, gt=0.0, le=0.5)
    hard_update_interval: int = Field(250, gt=0)
    max_grad_norm: float | None = Field(10.0, gt=0.0)
    loss: Literal["l2", "smooth_l1"] = "l2"
    n_steps: int = Field(1, gt=0)
    epsilon: EpsilonSchedule = Field(default_factory=_default_deep_epsilon)
    reward_norm: Literal["running", "fixed"] = "running"
    reward_shift: float = Field(0.0, allow_inf_nan=False)
    reward_scale: float = Field(1.0, gt=0.0, allow_inf_nan=False)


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

    mixing_embed_dim: int = Field(32, gt=0)


class AgentsConfig(_Section):
    """Hyper-parameters of every learner; ``Config.agent`` picks the one a run trains.

    Attributes:
        central_q: Centralized joint Q-learning (section II).
        decentral_q: Decentralized Q-learning with the frequency-scaled reward (section III).
        independent_q: Decentralized Q-learning on the eq. (20) reward without eq. (21).
        linear_sarsa: Centralized linear semi-gradient Sarsa (section II-C).
        dqn: Centralized DQN over the joint action (section II-C, function approximation).
        idqn: Independent DQN per UAV, shared parameters, agent id in the observation.
        vdn: Value decomposition networks on the team reward.
        qmix: QMIX (monotonic mixing conditioned on the global state) on the team reward.
    """

    central_q: TabularQConfig = Field(default_factory=TabularQConfig)
    decentral_q: TabularQConfig = Field(default_factory=TabularQConfig)
    independent_q: TabularQConfig = Field(default_factory=TabularQConfig)
    linear_sarsa: LinearSarsaConfig = Field(default_factory=LinearSarsaConfig)
    dqn: DqnConfig = Field(default_factory=DqnConfig)
    idqn: IdqnConfig = Field(default_factory=IdqnConfig)
    vdn: VdnConfig = Field(default_factory=VdnConfig)
    qmix: QmixConfig = Field(default_factory=QmixConfig)


AGENT_NAMES = tuple(AgentsConfig.model_fields)


class TrainConfig(_Section):
    """How long and how a run trains, logs and checkpoints.

    Attributes:
        envs: Parallel env copies B.
        steps_per_batch: Slots each copy advances per collector batch (T); a batch holds
            ``envs * steps_per_batch`` transitions. Sequential mode forces 1.
        total_frames: Env steps to train for, summed over the copies.
        log_every: Log scalars every this many batches.
        eval_every: Run the test scenario (greedy, expected over ``eval.draws``) every this many
            batches; 0 disables it.
        checkpoint_every: Write a checkpoint every this many batches (and at the end).
        max_table_mib: Refuse tabular runs whose tables exceed this size.
        progress: Show a progress bar.
    """

    envs: int = Field(256, gt=0)
    steps_per_batch: int = Field(40, gt=0)
    total_frames: int = Field(5_000_000, gt=0)
    log_every: int = Field(10, gt=0)
    eval_every: int = Field(100, ge=0)
    checkpoint_every: int = Field(200, gt=0)
    max_table_mib: float = Field(2048.0, gt=0)
    progress: bool = True


class EvalConfig(_Section):
    """The paper's test: greedy from ``scenario.test_start`` on common user draws.

    Attributes:
        slots: Slots of the test episode (the paper's figures show 40).
        draws: User-draw realizations the expectation is taken over.
        steady_slots: The steady-state sum-rate is the mean over the last this many slots.
        seed: Seed of the common user draws (the same for every method).
    """

    slots: int = Field(40, gt=0)
    draws: int = Field(256, gt=0)
    steady_slots: int = Field(20, gt=0)
    seed: int = Field(12345, ge=0)

    @model_validator(mode="after")
    def _steady_within(self) -> EvalConfig:
        if self.steady_slots > self.slots:
            raise ValueError(f"steady_slots={self.steady_slots} exceeds slots={self.slots}")
        return self


class Config(_Section):
    """A whole deepnoma config: what ``configs/<preset>.yaml`` plus overrides resolve to.

    Attributes:
        scenario: The scenario.
        agent: The learner a run trains (a key of ``agents``).
        agents: Hyper-parameters of every learner.
        train: Training budget, logging and checkpoints.
        eval: The test scenario.
        runtime: Threads and device.
        seed: Seed of every random stream of a run.
    """

    scenario: ScenarioConfig = Field(default_factory=ScenarioConfig)
    agent: str = "central_q"
    agents: AgentsConfig = Field(default_factory=AgentsConfig)
    train: TrainConfig = Field(default_factory=TrainConfig)
    eval: EvalConfig = Field(default_factory=EvalConfig)
    runtime: RuntimeConfig = Field(default_factory=RuntimeConfig)
    seed: int = Field(0, ge=0)

    @property
    def agent_config(self) -> BaseModel:
        """Hyper-parameters of the selected learner."""
        return getattr(self.agents, self.agent)

    @model_validator(mode="after")
    def _consistent(self) -> Config:
        names = list(AgentsConfig.model_fields)
        if self.agent not in names:
            import difflib

            close = difflib.get_close_matches(self.agent, names, n=1, cutoff=0.6)
            hint = f"did you mean '{close[0]}'? " if close else ""
            raise ValueError(f"agent={self.agent!r} is not a learner; {hint}choose from {names}")
        a, t = self.agent_config, self.train
        if getattr(a, "mode", "batched") == "sequential" and t.envs != 1:
            raise ValueError(
                f"agents.{self.agent}.mode=sequential runs one copy step by step: "
                f"set train.envs=1 (got {t.envs}) or use mode=batched"
            )
        return self

    def trainability_problems(self) -> list[str]:
        """Why this config cannot be trained as it stands (empty when it can).

        Checked by ``train.py`` before anything runs, not at load time, so that a scenario can
        be loaded for env work whatever learner its preset names.
        """
        s, a, t = self.scenario, self.agent_config, self.train
        problems = []
        if self.agent == "central_q":
            assert isinstance(a, TabularQConfig)
            entries = s.grid.n_cells**s.n_uavs * s.n_actions**s.n_uavs
            mib = entries * (4 if a.dtype == "float32" else 8) / 2**20
            if mib > t.max_table_mib:
                problems.append(
                    f"agent=central_q needs a joint table of {entries:.3g} entries ({mib:,.0f} "
                    f"MiB) for {s.n_uavs} UAVs on {s.grid.nx}x{s.grid.ny}, above "
                    f"train.max_table_mib={t.max_table_mib:g}: use agent=decentral_q"
                )
        if self.agent == "dqn" and s.n_actions**s.n_uavs > DQN_MAX_JOINT_ACTIONS:
            problems.append(
                f"agent=dqn needs {s.n_actions}^{s.n_uavs} = {s.n_actions**s.n_uavs} "
                f"joint-action outputs, above {DQN_MAX_JOINT_ACTIONS} (N <= 4): use "
                "agent=idqn, vdn or qmix"
            )
        joint = s.n_actions**s.n_uavs
        if self.agent == "linear_sarsa" and joint > LINEAR_SARSA_MAX_JOINT_ACTIONS:
            problems.append(
                f"agent=linear_sarsa keeps one weight vector per joint action: "
                f"{s.n_actions}^{s.n_uavs} = {joint}, above {LINEAR_SARSA_MAX_JOINT_ACTIONS} "
                "(N <= 4): use agent=decentral_q, idqn, vdn or qmix"
            )
        if s.test_start is None:
            problems.append(
                "scenario.test_start is null: the test scenario needs start cells, e.g. "
                "scenario.test_start=[[20,5],[20,6]]"
            )
        return problems
