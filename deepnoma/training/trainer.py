"""The training loop: TorchRL collector batches in, learner updates, logs and checkpoints out.

The run folder is a ``RunDir`` (``deepnoma.training.run_dir``), which alone knows its layout. A
killed run resumes from its newest loadable checkpoint and, on CPU with the same seed, ends
bit-identical to an uninterrupted one, TensorBoard scalars included: the checkpoint holds the
learner (tables, counters, exploration generator), the env (cells, slots, generator), the
episode bookkeeping and the counters, and every schedule is a function of the env steps
collected. Non-finite losses, rewards or parameters stop a run before they reach a checkpoint
(``TrainingDiverged``); SIGTERM, SIGUSR1, SIGUSR2 and SIGINT make it write a checkpoint at the
end of the current batch and stop (``RunPreempted``), so a requeued job resumes it.

A control learner is scored by the test scenario (its greedy policy's sum-rate); a prediction
learner (``kind = "prediction"``) by its exact objectives (``Agent.objectives``: VE against
``v_pi`` and the rest), logged as ``eval/<name>`` and saved in ``metrics.json`` instead of the
``test_*`` fields.
"""

from __future__ import annotations

import io
import math
import signal
import sys
import threading
import time
from collections.abc import Sequence
from contextlib import nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.collectors import Collector

from deepnoma.agents import AGENTS, Agent, make_agent, trainability_problems
from deepnoma.agents.base import Stream
from deepnoma.config import Config, ConfigError
from deepnoma.envs import UavNomaEnv
from deepnoma.errors import CheckpointError, RunDirError, TrainingDiverged, UserError
from deepnoma.grid import state_number
from deepnoma.progress import progress_bar
from deepnoma.runtime import compile_cache_dir, configure_threads, resolve_device
from deepnoma.test_scenario import common_draws, run_test
from deepnoma.training.checkpoint import atomic_save, atomic_write
from deepnoma.training.logger import FINAL_METRICS, TrainingLogger, make_logger
from deepnoma.training.run_dir import RunDir, check_resumable, config_hash

__all__ = [
    "LOGGED_KEYS",
    "RunInterrupted",
    "RunPreempted",
    "Trainer",
    "accumulate_episodes",
    "check_policy_keys",
    "make_training_env",
    "run_seeds",
    "training_keys",
]

PREEMPTION_SIGNALS = (signal.SIGTERM, signal.SIGUSR1, signal.SIGUSR2, signal.SIGINT)
PROGRESS_EVERY_S = 1.0  # how often a run refreshes its progress.json


def run_seeds(seed: int) -> tuple[int, int]:
    """The seeds of a run's env and learner, from ``seed``.

    Each component seeds its own generators from these (the learner derives its exploration,
    initialization and replay streams from its seed); nothing seeds torch's, numpy's or
    Python's global generators.
    """
    env_seed, agent_seed = np.random.SeedSequence(seed).generate_state(2)
    return int(env_seed), int(agent_seed)


def make_training_env(
    cfg: Config, seed: int, device: torch.device, batch_size: int | None = None
) -> UavNomaEnv:
    """The env a run collects from: ``train.envs`` copies (or ``batch_size``).

    Only what the learner reads (``Agent.reads``; the lean set when it declares nothing) and
    what the training loop logs travel through the collector.
    """
    env = UavNomaEnv(
        cfg.scenario,
        batch_size=cfg.train.envs if batch_size is None else batch_size,
        device=device,
        seed=seed,
        seeding=cfg.env_seeding,
        keys=training_keys(cfg),
    )
    if cfg.runtime.compile:
        env.sim.compile_physics()
    return env


def note_compile(sim: Any, bar: Any) -> bool:
    """Print how long ``runtime.compile`` took, once it has compiled; whether it printed."""
    seconds = sim.compile_seconds
    if seconds is None:
        return False
    bar.write(
        f"runtime.compile: the env's physics compiled in {seconds:.1f} s "
        f"(inductor cache: {compile_cache_dir()})"
    )
    return True


LOGGED_KEYS: tuple[tuple[str, ...], ...] = (("sum_rate",), ("collision",))
"""The env keys the training loop itself reads (its curves and logs)."""


def training_keys(cfg: Config) -> str | tuple[tuple[str, ...], ...]:
    """The env keys of ``cfg``'s training env: the learner's ``reads`` and ``LOGGED_KEYS``."""
    reads = AGENTS[cfg.agent].reads
    return "lean" if reads is None else (*reads, *LOGGED_KEYS)


class RunInterrupted(RuntimeError):
    """Raised by ``Trainer.run(stop_after=...)``: simulates a crash right after a checkpoint."""


class RunPreempted(UserError):
    """A signal stopped the run after a checkpoint; ``signum`` is the signal's number."""

    def __init__(self, message: str, signum: int) -> None:
        super().__init__(message)
        self.signum = signum
        self.exit_code = 128 + signum  # the shell's convention for "stopped by a signal"


@dataclass
class _Progress:
    """Counters and curves that a checkpoint carries."""

    frames: int = 0
    batches: int = 0
    wall_time: float = 0.0
    running_return: torch.Tensor | None = None
    running_collisions: torch.Tensor | None = None
    waves: list[list[float]] = field(default_factory=list)  # per wave: mean, min, max, collisions
    evals: list[list[float]] = field(default_factory=list)  # frames, wall, steady, final
    final: dict[str, Any] | None = None  # the test at the last batch: steady, last, cells
    # A prediction learner's exact objectives: {"frames", "wall_time", <objective>: value}.
    objectives: list[dict[str, float]] = field(default_factory=list)


@dataclass
class _LogClock:
    """Env steps and wall time at the last scalar log, for the logged rate."""

    frames: int
    wall: float


def _postfix(episode_return: float, schedule: dict[str, float]) -> dict[str, str]:
    """The progress bar's last return and, for an epsilon-greedy learner, its epsilon."""
    shown = {"ret": f"{episode_return:.1f}"}
    if "epsilon" in schedule:
        shown["eps"] = f"{schedule['epsilon']:.2f}"
    return shown


def note_rounding(cfg: Config, frames_per_batch: int, frames_done: int, per: str = "") -> None:
    """Say on stderr when ``train.total_frames`` is not whole batches (and is still ahead)."""
    t = cfg.train
    if t.total_frames % frames_per_batch and frames_done < t.total_frames:
        print(
            f"note: train.total_frames={t.total_frames:,} is not a whole number of batches "
            f"of {frames_per_batch:,} env steps (train.envs x train.steps_per_batch): "
            f"training {cfg.planned_frames:,}{per}",
            file=sys.stderr,
        )


def probed_collector(
    env: UavNomaEnv, policy: Any, frames_per_batch: int, generators: Sequence[Stream]
) -> Collector:
    """The trainer's Collector, its probing call kept off the exploration ``generators``.

    The collector runs the policy once to learn its outputs: restoring the generators after
    that call makes a run draw exactly what its seed gives.
    """
    before = [g.get_state() for g in generators]
    collector = Collector(
        env,
        policy,
        frames_per_batch=frames_per_batch,
        total_frames=-1,
        track_traj_ids=False,
        auto_register_policy_transforms=False,
        # One batch buffer, refilled in place: every learner reads a batch within its
        # update (those that keep data, the deep learners' replay, copy it).
        return_same_td=True,
    )
    for generator, state in zip(generators, before, strict=True):
        generator.set_state(state)
    time_major_buffer(collector)
    return collector


def training_collector(
    cfg: Config, env: UavNomaEnv, agent: Agent, frames_per_batch: int, frames: int
) -> Any:
    """What a run collects its batches with.

    A sequential learner: its ``SequentialLoop`` (compiled when it can be), which updates it
    after every slot; otherwise the TorchRL ``Collector`` (``probed_collector``).

    Args:
        cfg: The run's config.
        env: The training env.
        agent: The learner.
        frames_per_batch: Env steps per batch, over every copy.
        frames: Env steps each member has taken (a resumed run's).
    """
    if cfg.sequential:
        from deepnoma.training.sequential import sequential_loop

        return sequential_loop(env, agent, cfg.steps_per_batch, frames)
    return probed_collector(env, agent.policy, frames_per_batch, agent.generators())


def time_major_buffer(collector: Collector) -> bool:
    """Lay the collector's batch buffer out slot-major in memory, its shape kept ``[B, T]``.

    The Collector fills its ``[B, T]`` buffer with one ``[B]`` step at a time. In the default
    layout each key's step lands in T-strided places (many small copies), and the sequential
    learners then read the batch slot by slot (``time_major``), copying it once more. With
    each key stored as ``[T, B, ...]`` and seen through a transposed view, a step is one
    contiguous copy and the learners' slot-major view needs no copy. The values, shapes and
    indexing of the batch are the same; only strides differ.

    The buffer is TorchRL's private ``Collector._final_rollout`` (``tests/test_lean_path.py``
    notices a version where this no longer applies).

    Returns:
        Whether the buffer was laid out so (False when the collector keeps no ``[B, T]``
        buffer, e.g. a TorchRL version that names it otherwise: the batch is then the same,
        in the default layout).
    """
    buffer = getattr(collector, "_final_rollout", None)
    if not isinstance(buffer, TensorDictBase) or buffer.batch_dims != 2:
        return False
    names = buffer.names
    slot_major = buffer.apply(lambda x: x.transpose(0, 1).contiguous().transpose(0, 1))
    assert slot_major is not None  # apply without out= or inplace returns the new tensordict
    slot_major.names = names
    if buffer.is_locked:
        slot_major.lock_()
    collector._final_rollout = slot_major
    return True


def new_progress(batch_size: int) -> _Progress:
    """The counters of a run at step 0, for ``batch_size`` env copies."""
    return _Progress(
        running_return=torch.zeros(batch_size, dtype=torch.float64),
        running_collisions=torch.zeros(batch_size, dtype=torch.long),
    )


def check_policy_keys(agent: Agent, env: UavNomaEnv) -> None:
    """Refuse a learner whose exploring policy reads keys the training env does not emit.

    Raises:
        ConfigError: Naming the learner, the key and the fix (its ``reads``).
    """
    emitted = {*env.key_set, ("agents", "action")}
    for key in getattr(agent.policy, "in_keys", ()):
        key = (key,) if isinstance(key, str) else tuple(key)
        if key not in emitted:
            raise ConfigError(
                f"agent={agent.name}'s policy reads {key!r}, which its training env does not "
                f"emit (it emits {sorted(env.key_set)}): add the key to "
                f"{type(agent).__name__}.reads, or set reads = None for the whole lean set"
            )


def accumulate_episodes(
    p: _Progress, reward: torch.Tensor, done: torch.Tensor, collision: torch.Tensor
) -> None:
    """Add a batch's slots to the running returns; record a wave where episodes end.

    Slot by slot in effect (the sums are sequential, as a loop over the slots would make
    them), with one host read per batch: the slots where some copy's episode ends.

    Args:
        p: The run's counters (``running_return`` ``[B]`` float64, ``running_collisions``
            ``[B]`` int64, ``waves``), updated in place.
        reward: ``[B, T]`` centralized rewards.
        done: ``[B, T]`` bool episode ends.
        collision: ``[B, T]`` bool collisions.
    """
    assert p.running_return is not None and p.running_collisions is not None
    reward = reward.double()
    if reward.shape[0] == 1:  # one copy (a sequential run): the same sums, slot by slot
        _accumulate_one_copy(p, reward[0], done[0], collision[0])
        return
    ends = torch.nonzero(done.any(0)).flatten().tolist()
    start = 0
    for end in [*ends, reward.shape[1] - 1]:
        if end < start:
            break
        part = torch.cat((p.running_return.unsqueeze(1), reward[:, start : end + 1]), dim=1)
        p.running_return.copy_(part.cumsum(1)[:, -1])  # ((r + x_0) + x_1) + ...
        p.running_collisions += collision[:, start : end + 1].long().sum(1)
        if ends and end == ends[0]:
            ends.pop(0)
            ended = done[:, end]
            r = p.running_return[ended]
            c = p.running_collisions[ended].double()
            p.waves.append([r.mean().item(), r.min().item(), r.max().item(), c.mean().item()])
            p.running_return[ended] = 0.0
            p.running_collisions[ended] = 0
        start = end + 1


def _accumulate_one_copy(
    p: _Progress, reward: torch.Tensor, done: torch.Tensor, collision: torch.Tensor
) -> None:
    """``accumulate_episodes`` of one copy's ``[T]`` slots, in Python floats.

    The same additions in the same order as the batched path's cumulative sums (float64), and
    a wave's mean, minimum and maximum over one copy are its return: the same values, without
    a dozen tensor operations per episode end.
    """
    assert p.running_return is not None and p.running_collisions is not None
    running = float(p.running_return[0])
    collisions = int(p.running_collisions[0])
    for x, ended, hit in zip(reward.tolist(), done.tolist(), collision.tolist(), strict=True):
        running += x
        collisions += int(hit)
        if ended:
            p.waves.append([running, running, running, float(collisions)])
            running, collisions = 0.0, 0
    p.running_return[0] = running
    p.running_collisions[0] = collisions


def open_logger(cfg: Config, folder: Path, resume_from: int | None) -> TrainingLogger:
    """The run's logger; a fresh run (``resume_from`` None) logs its config first."""
    logger = make_logger(cfg, folder, resume_from=resume_from)
    if resume_from is None:
        dump = cfg.model_dump()
        logger.log_config({**dump, "agents": {cfg.agent: dump["agents"][cfg.agent]}})
    return logger


def anomaly_guard(cfg: Config) -> Any:
    """``torch.autograd.detect_anomaly`` under ``debug.detect_anomaly``, else a no-op."""
    if cfg.debug.detect_anomaly:
        return torch.autograd.detect_anomaly(check_nan=True)
    return nullcontext()


class Trainer:
    """Trains ``cfg.agent`` on ``cfg.scenario`` into a run folder.

    Args:
        cfg: The resolved config.
        run_dir: The run folder: a ``RunDir`` already claimed or opened by the caller, a path
            (``run()`` claims a new folder there, ``run(resume=True)`` opens it), or None for
            a new ``runs/<scenario>/<agent>/<time>_s<seed>``.
        argv: The command line, recorded in the run's provenance.
        launcher: What started the run ("local", a Hydra launcher, ...), for the provenance.
        env: The env to collect from (default: a new one for ``cfg``; ``StackedTrainer``
            passes one env shared by several runs).
        agent: The learner (default: a new one for ``cfg``, one member); ``StackedTrainer``
            passes one learner whose K members are its runs.
        member: Which member of ``agent`` this run is.
        quiet: Print no notices (the run folder, a resume, the budget's rounding): a sweep
            job, whose sweep reports them once for all its jobs.
    """

    def __init__(
        self,
        cfg: Config,
        run_dir: str | Path | RunDir | None = None,
        argv: list[str] | None = None,
        launcher: str = "local",
        env: UavNomaEnv | None = None,
        agent: Agent | None = None,
        member: int = 0,
        quiet: bool = False,
    ) -> None:
        problems = trainability_problems(cfg)
        if problems:
            raise ConfigError("cannot train this config:\n  " + "\n  ".join(problems))
        if cfg.train.seeds != 1:
            raise ConfigError(
                f"train.seeds={cfg.train.seeds}: a Trainer trains one seed; several train "
                "together through deepnoma.training.stacked.StackedTrainer (python train.py "
                "does so)"
            )
        self.cfg = cfg
        self.folder = run_dir if isinstance(run_dir, RunDir) else None
        self.run_dir = None if run_dir is None else Path(run_dir)
        self.argv = list(argv) if argv is not None else sys.argv[1:]
        self.launcher = launcher
        self.quiet = quiet
        self.device = resolve_device(cfg.runtime.device)
        configure_threads(cfg.runtime.threads)
        env_seed, agent_seed = run_seeds(cfg.seed)
        self.steps_per_batch = cfg.steps_per_batch
        self.env = env if env is not None else make_training_env(cfg, env_seed, self.device)
        self.agent: Agent = (
            agent if agent is not None else make_agent(cfg, self.env.sim, agent_seed)
        )
        self.member = member
        check_policy_keys(self.agent, self.env)
        self.frames_per_batch = cfg.frames_per_batch
        self.draws = common_draws(cfg.scenario, cfg.eval)
        self._signal: int | None = None
        self._progress_written = -math.inf  # time.monotonic() of the last progress.json
        self._pending: dict[str, Any] | None = None  # a checkpoint restored in part

    # ------------------------------------------------------------------ state
    def env_state(self) -> dict[str, Any]:
        """The env state this run's checkpoint holds (``env.state_dict()``)."""
        return self.env.state_dict()

    def _checkpoint(self, run: RunDir, p: _Progress, logger: TrainingLogger) -> None:
        problem = self.agent.nonfinite(self.member)
        if problem is not None:
            self._diverged(run, p, problem)
        logger.flush()  # every point up to this step is on disk before the checkpoint is
        run.save_checkpoint(
            {
                "config": self.cfg.model_dump(),
                "config_hash": config_hash(self.cfg),
                "progress": p.__dict__,
                "agent": self.agent.state_dict(self.member),
                "env": self.env_state(),
            },
            p.frames,
            keep=self.cfg.train.keep_checkpoints,
        )

    def _restore(self, run: RunDir) -> _Progress | None:
        """Restore the newest loadable checkpoint; None when the run has none."""
        if not run.checkpoints():
            return None
        ckpt, path = run.load_checkpoint(set_aside=True)
        try:
            saved = Config.model_validate(ckpt["config"])
            progress = _Progress(**ckpt["progress"])
        except (KeyError, TypeError, ValueError) as exc:
            raise ConfigError(f"{path} is damaged ({type(exc).__name__}: {exc})") from None
        check_resumable(saved, self.cfg, progress.frames)
        try:
            self.agent.load_state_dict(ckpt["agent"], self.member)
        except (KeyError, RuntimeError, TypeError, ValueError) as exc:
            raise ConfigError(
                f"{path} does not fit this learner ({type(exc).__name__}: {exc})"
            ) from None
        # The env is restored once the collector exists: building it resets the env.
        self._pending = ckpt
        self.say(f"resuming {run.path} from {path.name} ({progress.frames:,} env steps)")
        return progress

    def _diverged(self, run: RunDir, p: _Progress, what: str) -> None:
        last = run.checkpoints()
        kept = f"its last good checkpoint is {last[0]}" if last else "it has no checkpoint yet"
        raise TrainingDiverged(
            f"non-finite {what} at env step {p.frames:,} (batch {p.batches}): the run "
            f"{run.path} stopped and {kept}. Lower the step size (e.g. agents.{self.cfg.agent}"
            ".lr or .alpha), check the scenario's physical parameters, or set "
            "debug.detect_anomaly=true to find the operation"
        )

    # ------------------------------------------------------------------ loop
    def _episodes(self, p: _Progress, batch: Any) -> None:
        """Accumulate returns per copy; record a wave when the copies' episodes end."""
        accumulate_episodes(
            p,
            batch["next", "reward"][..., 0],
            batch["next", "done"][..., 0],
            batch["next", "collision"],
        )

    def evaluate(self) -> tuple[float, float, list[list[int]]]:
        """The test scenario with the current greedy policy: steady, last-slot, final cells."""
        policy = self.agent.greedy_policy(self.member)
        result = run_test(policy, self.cfg.scenario, self.cfg.eval, self.draws)
        return result.steady_state, float(result.expected[-1]), result.cells[-1].tolist()

    def say(self, message: str) -> None:
        """Print a notice on standard output, unless the trainer is ``quiet``."""
        if not self.quiet:
            print(message)

    @property
    def predicts(self) -> bool:
        """Whether the learner is a prediction learner (scored by its exact objectives)."""
        return self.agent.kind == "prediction"

    def evaluate_prediction(self) -> dict[str, float]:
        """A prediction learner's exact objectives now (``Agent.objectives``), e.g. its VE."""
        return self.agent.objectives(self.member)

    def _score(self, run: RunDir, p: _Progress, logger: TrainingLogger, last: bool) -> None:
        """The periodic and final evaluation: the sum-rate test, or a prediction's objectives."""
        t = self.cfg.train
        periodic = bool(t.eval_every) and (p.batches % t.eval_every == 0 or last)
        if self.predicts:
            values = self.evaluate_prediction()
            bad = [k for k, v in values.items() if not math.isfinite(v)]
            if bad:
                self._diverged(run, p, f"{bad[0]} ({values[bad[0]]}, an objective)")
            if periodic:
                p.objectives.append({"frames": p.frames, "wall_time": p.wall_time, **values})
                logger.log_scalars({f"eval/{k}": v for k, v in values.items()}, p.frames)
            if last:
                p.final = {"objectives": values}
                logger.log_scalars({f"final/{k}": v for k, v in values.items()}, p.frames)
            return
        steady, last_slot, cells = self.evaluate()
        if not (math.isfinite(steady) and math.isfinite(last_slot)):
            self._diverged(run, p, "test sum-rate")
        if periodic:
            p.evals.append([p.frames, p.wall_time, steady, last_slot])
            logger.log_scalars(
                {
                    "eval/test_steady_sum_rate": steady,
                    "eval/test_last_slot_sum_rate": last_slot,
                },
                p.frames,
            )
        if last:
            p.final = {"steady": steady, "last": last_slot, "cells": cells}
            logger.log_scalars(dict(zip(FINAL_METRICS, (steady, last_slot), strict=True)), p.frames)

    def _open(self, resume: bool) -> tuple[RunDir, _Progress | None]:
        """Claim or open the run folder and restore its checkpoint (config written after)."""
        run = self.folder
        if run is None:
            if resume:
                if self.run_dir is None:
                    raise ValueError("resume=True needs the run folder")
                run = RunDir.open(self.run_dir)
            else:
                run = RunDir.claim(self.cfg, self.run_dir)
                self.say(f"run folder: {run.path}")
            self.folder, self.run_dir = run, run.path
        if not resume:
            return run, None
        run.check_layout(self.cfg.logger.backend)  # before anything is changed or removed
        run.clean_temporaries()
        p = self._restore(run)
        if p is None and run.is_finished():
            raise CheckpointError(
                f"{run.path} has no checkpoint in {run.CHECKPOINTS}/ although it finished: its "
                "checkpoints were removed, so it cannot be resumed; train it again in a new "
                "run_dir="
            )
        if p is None:
            print(
                f"{run.path} has no checkpoint (stopped before its first one): restarting it "
                "from step 0",
                file=sys.stderr,
            )
            run.discard_progress()
        elif self.cfg.train.total_frames > p.frames:
            run.discard_results()  # unfinished again until it reaches the new budget
        run.write_config(self.cfg)
        return run, p

    def _on_signal(self, signum: int, frame: Any) -> None:
        self._signal = signum

    def run(self, resume: bool = False, stop_after: int | None = None) -> dict[str, Any]:
        """Train until ``train.total_frames`` env steps; returns the final metrics.

        Args:
            resume: Continue the run in ``run_dir`` from its newest loadable checkpoint (from
                step 0 if it has none).
            stop_after: Raise ``RunInterrupted`` right after the checkpoint of this batch (a
                crash, for tests).

        Returns:
            The content of ``metrics.json``.

        Raises:
            RunDirError: If the folder cannot be claimed or opened.
            ConfigError: If a resume would change what the run learns or shrink its budget.
            TrainingDiverged: On a non-finite loss, reward or parameter.
            RunPreempted: After a termination signal, once the checkpoint is written.
        """
        handlers = self._install_signal_handlers()
        try:
            run, p = self._open(resume)
            if resume and p is not None and run.is_finished():
                try:
                    metrics = run.read_metrics()
                except RunDirError:
                    # The checkpoint is final (_open kept the results): rebuild them from it.
                    print(
                        f"note: {run.metrics_path} is damaged; rebuilding the run's results "
                        "from its final checkpoint",
                        file=sys.stderr,
                    )
                    run.record_provenance(self.argv, self.launcher)
                    return self._finish(run, p)
                if metrics.get("env_steps") == p.frames:
                    self.say(f"{run.path} has already finished ({p.frames:,} env steps)")
                    return metrics
            run.record_provenance(self.argv, self.launcher)
            return self._train(run, p, stop_after)
        finally:
            for signum, handler in handlers.items():
                signal.signal(signum, handler)
            if self.folder is not None:
                self.folder.release()

    def _train(self, run: RunDir, p: _Progress | None, stop_after: int | None) -> dict[str, Any]:
        cfg, t = self.cfg, self.cfg.train
        if not self.quiet:
            note_rounding(cfg, self.frames_per_batch, 0 if p is None else p.frames)
        collector = training_collector(
            self.cfg,
            self.env,
            self.agent,
            self.frames_per_batch,
            0 if p is None else p.frames,
        )
        fresh = p is None
        if p is None:
            p = new_progress(cfg.train.envs)
        else:
            ckpt, self._pending = self._pending, None
            assert ckpt is not None  # _restore kept it when it returned the progress p
            self.env.load_state_dict(ckpt["env"])
            collector.reset()  # the restored env continues its episodes on this reset
        logger = open_logger(cfg, run.path, resume_from=None if fresh else p.frames)
        bar = progress_bar(
            cfg.planned_frames,
            f"{cfg.scenario.name}/{cfg.agent} s{cfg.seed}",
            initial=min(p.frames, cfg.planned_frames),
            enabled=t.progress,
        )
        anomaly = anomaly_guard(cfg)
        try:
            with anomaly:
                self._loop(run, p, collector, logger, bar, stop_after)
        finally:
            bar.close()
            logger.close()
            collector.shutdown()
        return self._finish(run, p)

    def _install_signal_handlers(self) -> dict[int, Any]:
        """Catch the preemption signals (main thread only: Python delivers signals there)."""
        if threading.current_thread() is not threading.main_thread():
            return {}
        return {s: signal.signal(s, self._on_signal) for s in PREEMPTION_SIGNALS}

    def _loop(
        self,
        run: RunDir,
        p: _Progress,
        collector: Any,
        logger: TrainingLogger,
        bar: Any,
        stop_after: int | None,
    ) -> None:
        batches = iter(collector)
        clock = _LogClock(p.frames, p.wall_time)
        noted = not self.cfg.runtime.compile
        while p.frames < self.cfg.train.total_frames:
            start = time.perf_counter()
            schedule = self.agent.set_progress(p.frames)
            batch = next(batches)
            collected = time.perf_counter()
            if not noted:
                noted = note_compile(self.env.sim, bar)
            if getattr(collector, "learns", False):  # a sequential loop updated after each slot
                metrics = collector.metrics[self.member]
            else:
                metrics = self.learn(run, p, batch)
            now = time.perf_counter()
            self.account(
                run, p, batch, metrics, schedule, now - start, now - collected, logger, clock
            )
            bar.update(batch.numel())
            if p.waves and p.batches % self.cfg.train.log_every == 0:
                bar.set_postfix(_postfix(p.waves[-1][0], schedule))
            self.stop_if_asked(run, p, stop_after)

    def learn(self, run: RunDir, p: _Progress, batch: Any) -> dict[str, float]:
        """One update of the learner on ``batch`` ``[B, T]``; returns its metrics."""
        return self.learn_all(run, p, batch)[0]

    def learn_all(self, run: RunDir, p: _Progress, batch: Any) -> list[dict[str, float]]:
        """One update of every member of the learner on ``batch``; their metrics."""
        try:
            return self.agent.update(batch)
        except RuntimeError as exc:
            if not self.cfg.debug.detect_anomaly:
                raise
            # detect_anomaly's report: the backward operation that produced the NaN.
            self._diverged(run, p, f"gradient ({str(exc).splitlines()[0]})")
            raise  # not reached: _diverged raises

    def account(
        self,
        run: RunDir,
        p: _Progress,
        batch: Any,
        metrics: dict[str, float],
        schedule: dict[str, float],
        elapsed: float,
        update_time: float,
        logger: TrainingLogger,
        clock: _LogClock,
    ) -> None:
        """Everything after an update: counters, divergence checks, logs, tests, checkpoint.

        Args:
            run: The run folder.
            p: The run's counters and curves.
            batch: The batch the learner saw, ``[B, T]``.
            metrics: The update's scalar metrics.
            schedule: The schedules' values for this batch (e.g. epsilon).
            elapsed: Seconds this batch took, collection and update (the run's wall time).
            update_time: Seconds of the update alone.
            logger: The run's logger.
            clock: Where the last scalars were logged, for the env-steps rate.
        """
        t = self.cfg.train
        p.wall_time += elapsed
        p.frames += batch.numel()
        p.batches += 1
        bad = [k for k, v in metrics.items() if not math.isfinite(v)]
        if bad:
            self._diverged(run, p, f"{bad[0]} ({metrics[bad[0]]})")
        if not torch.isfinite(batch["next", "reward"]).all():
            self._diverged(run, p, "reward")
        self._episodes(p, batch)
        last = p.frames >= t.total_frames
        self._note_progress(run, p.frames, last)
        if p.batches % t.log_every == 0 or last:
            rate = (p.frames - clock.frames) / max(p.wall_time - clock.wall, 1e-9)
            clock.frames, clock.wall = p.frames, p.wall_time
            logs = {f"train/{k}": v for k, v in {**schedule, **metrics}.items()}
            logs["train/slot_sum_rate"] = batch["next", "sum_rate"].double().mean().item()
            logs["perf/env_steps_per_s"] = rate
            logs["perf/updates_per_s"] = batch.numel() / max(update_time, 1e-9)
            if p.waves:
                logs["train/episode_return"] = p.waves[-1][0]
                logs["train/collisions_per_episode"] = p.waves[-1][3]
            logger.log_scalars(logs, p.frames)
        if (t.eval_every and p.batches % t.eval_every == 0) or last:
            self._score(run, p, logger, last)
        if p.batches % t.checkpoint_every == 0 or last or self._signal is not None:
            self._checkpoint(run, p, logger)

    def _note_progress(self, run: RunDir, frames: int, now_anyway: bool) -> None:
        """``progress.json`` about once a second (and at the end): what a sweep's bar reads."""
        now = time.monotonic()
        if not now_anyway and now - self._progress_written < PROGRESS_EVERY_S:
            return
        try:
            run.record_progress(frames)
        except OSError:
            return  # a display aid only: a full disk is the checkpoint's to report
        self._progress_written = now

    def stop_if_asked(self, run: RunDir, p: _Progress, stop_after: int | None) -> None:
        """After a batch's checkpoint: stop on a caught signal or at ``stop_after`` batches.

        Raises:
            RunPreempted: After a termination signal.
            RunInterrupted: At ``stop_after`` batches.
        """
        if self._signal is not None:
            name = signal.Signals(self._signal).name
            raise RunPreempted(
                f"{name} received: checkpoint written at env step {p.frames:,}; continue "
                f"with {self.resume_command(run)}",
                self._signal,
            )
        if stop_after is not None and p.batches >= stop_after:
            raise RunInterrupted(f"stopped after batch {p.batches} (checkpoint written)")

    def resume_command(self, run: RunDir) -> str:
        """The command that continues this run."""
        return f"python train.py resume={run.path}"

    def _finish(self, run: RunDir, p: _Progress) -> dict[str, Any]:
        if p.final is None and self.predicts:
            p.final = {"objectives": self.evaluate_prediction()}
        elif p.final is None:  # a checkpoint from before the final test (older format)
            steady, last, cells = self.evaluate()
            p.final = {"steady": steady, "last": last, "cells": cells}
        tables = self.agent.tables(self.member)
        atomic_save({k: v.clone() for k, v in tables.items()}, run.path / run.TABLES)
        waves = np.asarray(p.waves, dtype=np.float64).reshape(-1, 4)
        evals = np.asarray(p.evals, dtype=np.float64).reshape(-1, 4)
        curves = io.BytesIO()
        np.savez(
            curves,
            episode=np.arange(1, len(waves) + 1),
            episode_return=waves[:, 0],
            episode_return_min=waves[:, 1],
            episode_return_max=waves[:, 2],
            collisions=waves[:, 3],
            eval_frames=evals[:, 0],
            eval_wall_time=evals[:, 1],
            eval_steady=evals[:, 2],
            eval_last=evals[:, 3],
            # mypy checks a str-keyed ** dict against savez's allow_pickle: bool too; these
            # keys are curve names (objective_*).
            **objective_curves(p.objectives),  # type: ignore[arg-type]
        )
        atomic_write(run.path / run.CURVES, lambda f: f.write(curves.getvalue()))
        metrics = {
            "scenario": self.cfg.scenario.name,
            "agent": self.cfg.agent,
            "seed": self.cfg.seed,
            "env_steps": p.frames,
            "total_frames_requested": self.cfg.train.total_frames,
            "batches": p.batches,
            "wall_time_s": p.wall_time,
            "env_steps_per_s": p.frames / max(p.wall_time, 1e-9),
            "episodes": len(waves) * self.cfg.train.envs,
            "last_episode_return": float(waves[-1, 0]) if len(waves) else None,
            "kind": self.agent.kind,
            **self._result_metrics(p.final),
            "checkpoint": run.checkpoints()[0].name,
            "config_hash": config_hash(self.cfg),
            "complete": True,
        }
        if self.env.sim.compile_seconds is not None:  # runtime.compile, this process's compile
            metrics["env_compile_time_s"] = self.env.sim.compile_seconds
        run.write_json(run.METRICS, metrics)
        return metrics

    def _result_metrics(self, final: dict[str, Any]) -> dict[str, Any]:
        """The score of ``metrics.json``: the test's (control) or the objectives (prediction).

        A control run has ``test_steady_sum_rate``, ``test_last_slot_sum_rate``,
        ``test_final_cells`` and ``test_final_states``; a prediction run has none of them, but
        ``objectives`` (its final exact objectives, ``Agent.objectives``) and ``reference``
        (what they are measured against, ``Agent.prediction_reference``).
        """
        if self.predicts:
            return {
                "objectives": final["objectives"],
                "reference": self.agent.prediction_reference(),
            }
        cells = final["cells"]
        ny = self.cfg.scenario.grid.ny
        return {
            "test_steady_sum_rate": final["steady"],
            "test_last_slot_sum_rate": final["last"],
            "test_final_cells": cells,
            "test_final_states": state_number(torch.tensor(cells), ny).tolist(),
        }


def objective_curves(points: list[dict[str, float]]) -> dict[str, np.ndarray]:
    """A prediction run's objective curves for ``curves.npz`` (none for a control run).

    Returns:
        ``objective_frames``, ``objective_wall_time`` and ``objective_<name>`` (e.g.
        ``objective_value_error``) ``[E]`` float64, one entry per evaluation; a name missing
        at some evaluation is NaN there.
    """
    if not points:
        return {}
    names = list(dict.fromkeys(k for point in points for k in point))
    out = {}
    for name in names:
        out[f"objective_{name}"] = np.asarray(
            [point.get(name, math.nan) for point in points], dtype=np.float64
        )
    return out
