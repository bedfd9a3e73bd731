"""The typed schema of every deepnoma config; the presets ``configs/*.yaml`` are instances.

Each section is a frozen, strict pydantic model: unknown keys, wrong types and impossible values
are rejected with the key path before anything runs (``deepnoma.config.load_config`` turns those
errors into one readable message).

Strict, with two deliberate exceptions:

* Integer counts (frames, envs, sizes, seeds: the ``Count`` type) accept a float that is a whole
  number, so ``train.total_frames=2e7`` works (YAML reads ``2e7`` as a float, in a file and on
  the command line alike); 2.5, a string "5", a bool and a float of 2^53 or more (which may
  have been rounded: 9007199254740993.0 reads as 2^53) are still refused. Cell coordinates stay
  strict integers. Seeds (``seed``, ``eval.seed``) are in ``0 .. 2^63 - 1`` (``MAX_SEED``).
* Every float must be finite.

Ranges that keep the float32 rewards finite: the channel (``deepnoma.physics.ChannelModel``)
bounds the cell size and altitude to [1e-3, 1e5] m, the transmit power to [-100, 100] dBm, the
noise to [-200, 100] dBm and the penalties to [-1e6, 0] (free space: the path-loss exponent to
(0, 10]), and checks their combination: ``P / sigma^2`` times the model's own peak mean gain
times the most users a grid may hold (``ChannelModel.MAX_USERS`` = 2^20 cells, enforced by
``GridConfig``) stays below half the float32 maximum, so ``log2(1 + P / sigma^2 * sum h)`` is
finite for every placement; the scenario checks that peak over its grid's own distances. Names
used in run-folder paths (``scenario.name``) are plain names.
"""

from __future__ import annotations

import math
import re
from typing import TYPE_CHECKING, Annotated, Any, Literal

import torch
from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    ModelWrapValidatorHandler,
    SerializeAsAny,
    field_validator,
    model_validator,
)

from deepnoma.config import memory
from deepnoma.config.base import Count, Section
from deepnoma.config.learners import (
    DeepQConfig,
    DqnConfig,
    EpsilonSchedule,
    GradientTDConfig,
    GreedyGQConfig,
    IdqnConfig,
    LinearQConfig,
    LinearSarsaConfig,
    LSTDConfig,
    NStepTDConfig,
    OffPolicyConfig,
    OffPolicyNStepConfig,
    PredictionConfig,
    PredictionStepConfig,
    QmixConfig,
    TabularQConfig,
    VdnConfig,
)
from deepnoma.config.sections import SequentialMode, agent_names, sections_model
from deepnoma.physics import ChannelModel, FreeSpaceChannel
from deepnoma.scenario import (
    CHANNEL_MODELS,
    USER_MODELS,
    Cluster,
    MovingUsers,
    TimeVaryingUsers,
    UserModel,
    UserModelBase,
)

__all__ = [
    "AGENT_NAMES",
    "MAX_SEED",
    "AgentsConfig",
    "Cluster",
    "Config",
    "Count",
    "DebugConfig",
    "DeepQConfig",
    "DqnConfig",
    "EpsilonSchedule",
    "EvalConfig",
    "GradientTDConfig",
    "GreedyGQConfig",
    "GridConfig",
    "IdqnConfig",
    "LSTDConfig",
    "LinearQConfig",
    "LinearSarsaConfig",
    "LoggerConfig",
    "MovingUsers",
    "NStepTDConfig",
    "ObservationConfig",
    "OffPolicyConfig",
    "OffPolicyNStepConfig",
    "PredictionConfig",
    "PredictionStepConfig",
    "QmixConfig",
    "RuntimeConfig",
    "ScenarioConfig",
    "Seed",
    "TabularQConfig",
    "TimeVaryingUsers",
    "TrainConfig",
    "UserModel",
    "UserModelBase",
    "VdnConfig",
]


MAX_SEED = 2**63 - 1
"""The largest seed: every seed seeds a torch generator, which takes 64-bit signed values."""
Seed = Annotated[Count, Field(ge=0, le=MAX_SEED)]
"""A seed: a whole number in ``0 .. MAX_SEED``."""
Cell = Annotated[list[int], Field(min_length=2, max_length=2)]
_PLAIN_NAME = re.compile(r"[A-Za-z0-9_-][A-Za-z0-9_.-]{0,63}")


_Section = Section  # the base of every section (deepnoma.config.base)


class GridConfig(_Section):
    """Grid size, eq. (2).

    Attributes:
        nx: Cells along x.
        ny: Cells along y.
    """

    nx: Count = Field(20, gt=0)
    ny: Count = Field(10, gt=0)

    @property
    def n_cells(self) -> int:
        """Number of cells ``Nx * Ny``."""
        return self.nx * self.ny

    @model_validator(mode="after")
    def _bounded(self) -> GridConfig:
        # The float32 finiteness bound of the channel covers this many users (one per cell).
        if self.n_cells > ChannelModel.MAX_USERS:
            raise ValueError(
                f"nx={self.nx} x ny={self.ny} = {self.n_cells} cells is above "
                f"{ChannelModel.MAX_USERS}: use a smaller grid (or larger cells)"
            )
        return self


# Cluster and UserModel (the paper's static users) live in deepnoma.scenario.users, beside the
# other user models; they are imported above and stay importable from here.


class ObservationConfig(_Section):
    """Optional extra observations of the env.

    Attributes:
        demand: ``"none"`` (the paper), ``"presence"`` (the users of the slot just played) or
            ``"probability"`` (the presence probability of the coming slot), published by
            ``UavNomaEnv`` as ``"demand"`` ``[B, Nx, Ny]`` float32.
    """

    demand: Literal["none", "presence", "probability"] = "none"


def _paper_users() -> UserModel:
    """The paper's users: two 3x5 clusters with presence probability 0.7 (section III-A)."""
    return UserModel(
        clusters=[Cluster(x=[4, 6], y=[3, 7], p=0.7), Cluster(x=[14, 16], y=[3, 7], p=0.7)]
    )


class ScenarioConfig(_Section):
    """One uplink NOMA scenario: grid, channel, users, UAVs and episodes.

    Attributes:
        name: Label used in run folders and plots: a plain name (letters, digits, ``_``, ``-``
            and ``.``, not leading; at most 64 characters), since it becomes a folder name.
        grid: Grid size.
        n_uavs: Number of UAVs N.
        channel: Channel and penalty parameters (eqs. 7-11, 20); ``channel.model`` picks a
            registered channel model (``free_space``, the default, or ``los``), see
            ``deepnoma.scenario``.
        users: User presence model (default: the paper's two static clusters);
            ``users.model`` picks a registered user model (``static``, the default when not
            given, ``moving`` or ``time_varying``).
        hover: Add a fifth "hover" action (the paper has only the four moves).
        episode_length: Slots per episode; episodes end by truncation only (continuing task).
        start: Fixed start cells, one ``[x, y]`` per UAV; random distinct cells when None.
        test_start: Start cells of the evaluation scenario (the paper: UAVs on the right edge).
        observation: Optional extra observations (the demand map).
    """

    name: str = "paper_2uav"
    grid: GridConfig = Field(default_factory=GridConfig)
    n_uavs: Count = Field(2, gt=0)
    channel: Annotated[SerializeAsAny[ChannelModel], BeforeValidator(CHANNEL_MODELS.coerce)] = (
        Field(default_factory=FreeSpaceChannel)
    )
    users: Annotated[SerializeAsAny[UserModel], BeforeValidator(USER_MODELS.coerce)] = Field(
        default_factory=_paper_users
    )
    hover: bool = False
    episode_length: Count = Field(40, gt=0)
    start: list[Cell] | None = None
    test_start: list[Cell] | None = None
    observation: ObservationConfig = Field(default_factory=ObservationConfig)

    @property
    def n_actions(self) -> int:
        """Actions per UAV: 4 moves, plus hover if enabled."""
        return 5 if self.hover else 4

    @field_validator("name")
    @classmethod
    def _plain_name(cls, name: str) -> str:
        if not _PLAIN_NAME.fullmatch(name):
            raise ValueError(
                f"name={name!r} is not a plain name; it names the run folder, so use only "
                "letters, digits, '_', '-' and '.' (not first), at most 64 characters "
                "(e.g. name=my_scenario)"
            )
        return name

    @model_validator(mode="after")
    def _users_fit_grid(self) -> ScenarioConfig:
        # A user model's own grid checks (a custom model without clusters, for instance).
        problems = self.users.grid_problems(self.grid.nx, self.grid.ny)
        if problems:
            raise ValueError(f"users: {'; '.join(problems)}")
        return self

    @model_validator(mode="after")
    def _channel_finite_on_grid(self) -> ScenarioConfig:
        # The channel checked its gain directly below a UAV (the peak of a gain falling with
        # distance); a gain of another shape peaks elsewhere: its largest on this grid counts.
        nx, ny = self.grid.nx, self.grid.ny
        dx, dy = torch.meshgrid(torch.arange(nx), torch.arange(ny), indexing="ij")
        gains = self.channel.mean_gain((dx.square() + dy.square()).reshape(-1), torch.float64)
        peak = float(gains.max()) if bool(torch.isfinite(gains).all()) else math.inf
        problem = self.channel.float32_problem(peak, f" on the {nx}x{ny} grid")
        if problem:
            raise ValueError(f"channel: {problem}")
        return self

    @model_validator(mode="after")
    def _fits_grid(self) -> ScenarioConfig:
        nx, ny = self.grid.nx, self.grid.ny
        if self.n_uavs > self.grid.n_cells:
            raise ValueError(
                f"n_uavs={self.n_uavs} is more than the {self.grid.n_cells} cells of the "
                f"{nx}x{ny} grid: UAVs need distinct cells"
            )
        seen: dict[tuple[int, int], int] = {}
        # Every user model with clusters (static, moving, time_varying) is checked the same way.
        for i, c in enumerate(self.users.clusters):
            if not (1 <= c.x[0] and c.x[1] <= nx and 1 <= c.y[0] and c.y[1] <= ny):
                if "users" not in self.model_fields_set:
                    raise ValueError(
                        "users is not given, and the default users (the paper's two clusters) "
                        f"lie off the {nx}x{ny} grid: give users.clusters for this grid"
                    )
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
        """Per-cell user presence probability, ``[Nx, Ny]`` with ``[x-1, y-1]`` for cell (x, y).

        The user model's map (``users.probability_map``): for the static model, the map of
        every slot; for the dynamic ones, the map of slot 0 of an episode.
        """
        return self.users.probability_map(self.grid.nx, self.grid.ny, dtype)


class RuntimeConfig(_Section):
    """Where and how the computation runs.

    Attributes:
        threads: torch intra-op threads. 1 by default: small-tensor env stepping stalls with 2
            threads on a 2-core machine (measured 30x slower); see docs/training.md before
            raising it.
        device: torch device of the env and learners ("cpu", "cuda", "cuda:1", ...).
        jobs: Jobs a local multirun (``train.py -m``, joblib launcher) runs at once; None: the
            number of cores. Each job uses ``threads`` threads.
        compile: Run the training env's per-slot physics (from the association to the
            rewards) through ``torch.compile`` (inductor: C++ on CPU, Triton on CUDA). The
            first slot compiles (its time is printed and saved as ``env_compile_time_s`` in
            ``metrics.json``); inductor's on-disk cache (``TORCHINDUCTOR_CACHE_DIR``, by
            default in the temporary directory) shortens later runs' compiles. Rates and rewards
            then agree with eager's within float rounding, not bit for bit, and on the
            project's 2-core CPU it is slower than eager (docs/benchmarks.md): off by default.
    """

    threads: Count = Field(1, gt=0)
    device: str = "cpu"
    jobs: Count | None = Field(None, gt=0)
    compile: bool = False


# The learners' sections (EpsilonSchedule, TabularQConfig, ..., QmixConfig) and their
# registration live in deepnoma.config.learners (torch-free, for --help); imported above.


class AgentsConfig(_Section):
    """Hyper-parameters of every registered learner: one section ``agents.<name>`` each.

    The sections are those of the registry ``deepnoma.config.sections`` (filled by
    ``deepnoma.agents.register_agent``), each validated by its learner's config class: an
    unknown section or key is refused, a section not given takes its class's defaults, and
    ``agents.<name>`` is the section. The built-in ones:

    Attributes:
        central_q: Centralized joint Q-learning (section II).
        decentral_q: Decentralized Q-learning with the frequency-scaled reward (section III).
        independent_q: Decentralized Q-learning on the eq. (20) reward without eq. (21).
        linear_sarsa: Centralized linear semi-gradient (n-step) Sarsa (section II-C).
        linear_q: Centralized semi-gradient Q-learning with linear features (off-policy).
        greedy_gq: Centralized Greedy-GQ with linear features (off-policy, gradient TD).
        dqn: Centralized DQN over the joint action (section II-C, function approximation).
        idqn: Independent DQN per UAV, shared parameters, agent id in the observation.
        vdn: Value decomposition networks on the team reward.
        qmix: QMIX (monotonic mixing conditioned on the global state) on the team reward.
        gradient_mc: Gradient Monte Carlo prediction (Sutton & Barto 9.3).
        semi_gradient_td: Semi-gradient TD(0) prediction (9.3).
        n_step_td: n-step semi-gradient TD prediction (9.4 with 7.1).
        lstd: Least-squares TD prediction (9.8).
        off_policy_td: Semi-gradient off-policy TD(0) with importance sampling (11.1).
        off_policy_n_step_td: n-step off-policy TD with per-decision importance sampling.
        gtd2: GTD2, a gradient-TD learner (11.7).
        tdc: TDC (GTD(0)), a gradient-TD learner (11.7).
        emphatic_td: Emphatic TD(0) (11.8).
    """

    # The sections are held as pydantic "extra" attributes, each already validated by the
    # registry's model: a field list fixed when this class is defined could not grow when a
    # learner registers later. Attribute access, equality, dumps and freezing treat them as
    # fields.
    model_config = ConfigDict(extra="allow")

    @model_validator(mode="wrap")
    @classmethod
    def _registered_sections(
        cls, data: Any, handler: ModelWrapValidatorHandler[AgentsConfig]
    ) -> AgentsConfig:
        if isinstance(data, dict):
            sections = sections_model().model_validate(data)
            data = {name: getattr(sections, name) for name in type(sections).model_fields}
        return handler(data)  # an instance passes as it is; anything else is refused here

    if TYPE_CHECKING:

        def __getattr__(self, name: str) -> Any: ...


AGENT_NAMES = agent_names()
"""The built-in learners' names (registered above); ``agent_names()`` gives every registered one."""


class TrainConfig(_Section):
    """How long and how a run trains, logs and checkpoints.

    Attributes:
        envs: Parallel env copies B.
        steps_per_batch: Slots each copy advances per collector batch (T); a batch holds
            ``envs * steps_per_batch`` transitions. In sequential mode the learner updates
            after every one of them (a batch is then only the unit of logging, tests and
            checkpoints).
        total_frames: Env steps to train for, summed over the copies.
        log_every: Log scalars every this many batches.
        eval_every: Run the test scenario (greedy, expected over ``eval.draws``) every this many
            batches; 0 disables it.
        checkpoint_every: Write a checkpoint every this many batches (and at the end).
        max_table_mib: Refuse tabular runs whose tables exceed this size (at most 2^20 MiB,
            1 TiB: a bound, never a way to disable the check).
        env_seeding: How the env copies draw their random numbers: "shared" (one stream for
            all B copies, so a copy's draws depend on B), "per_copy" (copy b draws as a
            one-copy env seeded with its own seed would, whatever B) or "auto" (the default:
            "per_copy" for a sequential learner, whose compiled loop draws those streams,
            "shared" otherwise). ``Config.env_seeding`` is the layout it resolves to.
        keep_checkpoints: Checkpoints kept in the run folder (the newest); when the newest
            fails to load, a resume falls back to the one before.
        progress: Show a progress bar.
        seeds: Train this many seeds, ``seed .. seed + seeds - 1``, in one process with their
            env copies stepped as one batch (one run folder each, every run as it would be
            alone, under either ``env_seeding``). See ``deepnoma.training.stacked``.
        fuse_networks: With ``seeds > 1`` and a deep learner, train the seeds' networks as one
            vmapped ensemble (one forward and backward pass for every seed; see
            ``deepnoma.agents.fused_deep``). Faster, but each seed then equals its run alone
            only within float rounding (its first update agrees within rounding; the runs
            drift apart after), where the default keeps every seed bit-identical on CPU.
            The tabular and linear learners always fuse exactly and ignore it.
    """

    envs: Count = Field(256, gt=0)
    steps_per_batch: Count = Field(40, gt=0)
    total_frames: Count = Field(5_000_000, gt=0)
    log_every: Count = Field(10, gt=0)
    eval_every: Count = Field(100, ge=0)
    checkpoint_every: Count = Field(200, gt=0)
    max_table_mib: float = Field(2048.0, gt=0, le=2.0**20)
    env_seeding: Literal["auto", "shared", "per_copy"] = "auto"
    keep_checkpoints: Count = Field(2, gt=0, le=100)
    progress: bool = True
    seeds: Count = Field(1, gt=0, le=1024)
    fuse_networks: bool = False


class DebugConfig(_Section):
    """Debugging aids, off by default (they slow training down).

    Attributes:
        detect_anomaly: Run the deep learners' backward passes under
            ``torch.autograd.detect_anomaly``, which names the operation that produced a NaN.
    """

    detect_anomaly: bool = False


class EvalConfig(_Section):
    """The paper's test: greedy from ``scenario.test_start`` on common user draws.

    Attributes:
        slots: Slots of the test episode (the paper's figures show 40).
        draws: User-draw realizations the expectation is taken over.
        steady_slots: The steady-state sum-rate is the mean over the last this many slots.
        seed: Seed of the common user draws (the same for every method).
        figure_width: Width of the report's figures: ``"single"`` (an IEEE column, 3.5 in),
            ``"double"`` (both columns, 7.16 in) or a width in inches from 2.5 to 20. Fonts are
            8 pt at that size. It changes no number of the test (runs that differ only in it
            are the same results).
    """

    slots: Count = Field(40, gt=0)
    draws: Count = Field(256, gt=0)
    steady_slots: Count = Field(20, gt=0)
    seed: Seed = 12345
    figure_width: Literal["single", "double"] | float = "double"

    @field_validator("figure_width", mode="before")
    @classmethod
    def _width(cls, value: Any) -> Any:
        if value in ("single", "double"):
            return value
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            if math.isfinite(value) and 2.5 <= value <= 20.0:
                return float(value)
        raise ValueError(
            f"figure_width={value!r}: give single (an IEEE column, 3.5 in), double (a page, "
            "7.16 in) or a width in inches from 2.5 to 20, e.g. eval.figure_width=single"
        )

    def test_only(self) -> EvalConfig:
        """This test with the presentation keys (``figure_width``) at their defaults.

        Two configs with equal ``test_only()`` give the same numbers.
        """
        return self.model_copy(update={"figure_width": "double"})

    @model_validator(mode="after")
    def _steady_within(self) -> EvalConfig:
        if self.steady_slots > self.slots:
            raise ValueError(f"steady_slots={self.steady_slots} exceeds slots={self.slots}")
        return self


class LoggerConfig(_Section):
    """Where a run's scalars go, through TorchRL's own loggers.

    On the command line ``logger=csv`` is short for ``logger.backend=csv``. These keys do not
    change what a run learns, so a resume may change them; a backend chosen at a resume then
    holds only the part of the run trained after it.

    Attributes:
        backend: ``tensorboard`` (``<run>/tb``), ``csv`` (``<run>/csv``: one
            ``scalars/<tag>.csv`` of ``step,value`` rows per tag), ``wandb`` or ``mlflow``
            (each needs its package: ``pip install wandb`` or ``pip install mlflow``).
            TensorBoard and CSV resume exactly: a killed-and-resumed run logs what the
            uninterrupted run logs.
        project: The wandb project and the MLflow experiment the run is logged to.
        wandb_offline: wandb writes ``<run>/wandb`` only (upload it later with ``wandb sync``);
            false logs online, which needs ``wandb login``.
        mlflow_tracking_uri: The MLflow tracking store; None: a SQLite store in the run
            folder, ``sqlite:///<run>/mlflow/mlflow.db`` (``mlflow ui --backend-store-uri`` it).
    """

    backend: Literal["tensorboard", "csv", "wandb", "mlflow"] = "tensorboard"
    project: str = Field("deepnoma", min_length=1)
    wandb_offline: bool = True
    mlflow_tracking_uri: str | None = Field(None, min_length=1)

    def missing_package(self) -> str | None:
        """Why ``backend`` cannot log here (its package is not installed), or None."""
        import importlib.util

        package = {"wandb": "wandb", "mlflow": "mlflow"}.get(self.backend)
        if package is None or importlib.util.find_spec(package) is not None:
            return None
        return (
            f"logger.backend={self.backend} needs the {package} package, which is not "
            f"installed: pip install {package}, or choose logger=tensorboard or logger=csv"
        )


class Config(_Section):
    """A whole deepnoma config: what a preset (or YAML file) plus overrides resolve to.

    Attributes:
        scenario: The scenario.
        agent: The learner a run trains (a key of ``agents``).
        agents: Hyper-parameters of every learner.
        train: Training budget, logging and checkpoints.
        eval: The test scenario.
        runtime: Threads and device.
        debug: Debugging aids.
        logger: Where the run's scalars are logged.
        seed: Seed of every random stream of a run.
    """

    scenario: ScenarioConfig = Field(default_factory=ScenarioConfig)
    agent: str = "central_q"
    agents: AgentsConfig = Field(default_factory=AgentsConfig)
    train: TrainConfig = Field(default_factory=TrainConfig)
    eval: EvalConfig = Field(default_factory=EvalConfig)
    runtime: RuntimeConfig = Field(default_factory=RuntimeConfig)
    debug: DebugConfig = Field(default_factory=DebugConfig)
    logger: LoggerConfig = Field(default_factory=LoggerConfig)
    seed: Seed = 0

    @property
    def steps_per_batch(self) -> int:
        """Slots each copy advances per batch: T (``train.steps_per_batch``)."""
        return self.train.steps_per_batch

    @property
    def env_seeding(self) -> Literal["shared", "per_copy"]:
        """The env's random-stream layout: ``train.env_seeding``, with "auto" resolved.

        "auto" is "per_copy" for a sequential learner (its one copy's counter-based stream,
        which the compiled sequential loop draws too) and "shared" otherwise.
        """
        seeding = self.train.env_seeding
        if seeding == "auto":
            return "per_copy" if self.sequential else "shared"
        return seeding

    @property
    def sequential(self) -> bool:
        """Whether the learner runs step by step (a ``SequentialMode`` section in that mode)."""
        a = self.agent_config
        return isinstance(a, SequentialMode) and a.sequential

    @property
    def frames_per_batch(self) -> int:
        """Env steps of one collector batch: ``train.envs * steps_per_batch``."""
        return self.train.envs * self.steps_per_batch

    @property
    def planned_frames(self) -> int:
        """Env steps a run trains: ``train.total_frames`` rounded up to whole batches."""
        per_batch = self.frames_per_batch
        return -(-self.train.total_frames // per_batch) * per_batch

    @property
    def agent_config(self) -> BaseModel:
        """Hyper-parameters of the selected learner."""
        return getattr(self.agents, self.agent)

    @model_validator(mode="after")
    def _consistent(self) -> Config:
        names = list(agent_names())
        if self.agent not in names:
            import difflib

            close = difflib.get_close_matches(self.agent, names, n=1, cutoff=0.6)
            hint = f"did you mean '{close[0]}'? " if close else ""
            raise ValueError(
                f"agent={self.agent!r} is not a registered learner; {hint}choose from {names} "
                "(a learner of your own registers with deepnoma.agents.register_agent)"
            )
        t = self.train
        if self.seed + t.seeds - 1 > MAX_SEED:
            raise ValueError(
                f"seed={self.seed} with train.seeds={t.seeds} trains seeds up to "
                f"{self.seed + t.seeds - 1}, above the largest seed {MAX_SEED} (2^63 - 1)"
            )
        if self.sequential and t.envs != 1:
            raise ValueError(
                f"agents.{self.agent}.mode=sequential runs one copy step by step: "
                f"set train.envs=1 (got {t.envs}) or use mode=batched"
            )
        return self

    def scenario_problems(self) -> list[str]:
        """Why this config cannot be trained whatever the learner (empty when it can).

        The test scenario needs start cells, the chosen logger its package, and the training
        batch and the test must fit in memory (``deepnoma.config.memory``). The learner's
        own problems come from its ``check``: ``deepnoma.agents.trainability_problems(cfg)``
        gives both, and is what the programs ask before anything runs.
        """
        problems = []
        if self.scenario.test_start is None:
            problems.append(
                "scenario.test_start is null: the test scenario needs start cells, e.g. "
                "scenario.test_start=[[20,5],[20,6]]"
            )
        missing = self.logger.missing_package()
        if missing:
            problems.append(missing)
        return problems + self.memory_problems()

    def memory_problems(self, available: int | None = None, train: bool = True) -> list[str]:
        """Why the training batch or the test cannot fit in memory (empty when they may).

        From lower bounds of their tensors' bytes, computed from the config alone
        (``deepnoma.config.memory``), against the memory of ``runtime.device``.

        Args:
            available: Bytes of memory to compare with; the device's when None.
            train: Check the training batch too (False: the test only, as ``evaluate.py``).

        Returns:
            One message per problem, naming the key (``train.envs``, ``eval.draws``), the
            estimate and the memory.
        """
        device = self.runtime.device
        available = memory.device_memory(device) if available is None else available
        t, e = self.train, self.eval
        found = [
            memory.train_memory_problem(
                t.envs, t.seeds, self.steps_per_batch, self.batch_bytes(), device, available
            )
            if train
            else None,
            memory.eval_memory_problem(e.draws, e.slots, self.test_bytes(), device, available),
        ]
        return [problem for problem in found if problem]

    def batch_bytes(self) -> int:
        """A lower bound of the bytes of one collector batch (``memory.train_bytes``)."""
        s = self.scenario
        copies = self.train.envs * self.train.seeds
        return memory.train_bytes(copies, self.steps_per_batch, s.n_uavs, s.n_actions)

    def test_bytes(self) -> int:
        """A lower bound of the bytes of the test (``memory.eval_bytes``)."""
        s = self.scenario
        part = s.users.build(s.grid.nx, s.grid.ny, 1, torch.device("cpu"))  # its candidate cells, C
        cells = int(part.candidate_index.numel())
        return memory.eval_bytes(self.eval.draws, self.eval.slots, s.n_uavs, s.n_actions, cells)
