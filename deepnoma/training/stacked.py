"""Several seeds of one config trained in one process: their env copies stepped as one batch.

``train.seeds=K`` trains seeds ``seed .. seed + K - 1``. The K runs share one env of ``K x B``
copies whose random streams are the K runs' own: under the default ``train.env_seeding=shared``
rows ``k B .. (k + 1) B - 1`` draw from a generator of their own seeded as run k's env
(``NomaSimulator.set_block_seeds``), and per copy (``per_copy``) the copies' streams are the
concatenation of the K runs' own ``copy_seeds``; either way slice k of every batch is exactly
what run k alone would collect. Each run keeps its own learner (tables or networks,
generators), run folder, logger, curves and checkpoints.

Every run folder is an ordinary run: its ``config.yaml`` is the single-seed config
(``seed = seed + k``, ``train.seeds = 1``), and its checkpoints hold the env slice of its own
copies in the layout a single run saves, so ``resume=<run>`` continues one seed alone and
``evaluate.py`` reads the runs as any others. On CPU each run ends bit-identical to training
that seed by itself, tables, curves and TensorBoard scalars included (wall times aside).

What is shared is the env step, one call for the K x B copies instead of K calls of B, and
the learner: one ``Agent`` with K members (``deepnoma.agents.make_agent`` with the K seeds).
The tabular and linear learners hold their K members' tables in tensors with a leading member
axis, so one policy call and one update serve every seed; a learner written for one seed
(``SeedLearner``: the deep ones) acts on its slices and updates one member after another,
unless ``train.fuse_networks`` asks the deep learners to run their K networks as one vmapped
ensemble (``deepnoma.agents.fused_deep``), whose runs equal their runs alone only within float
rounding.
"""

from __future__ import annotations

import signal
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from deepnoma.agents import make_agent, trainability_problems
from deepnoma.config import Config
from deepnoma.envs.simulator import copy_seeds
from deepnoma.errors import ConfigError, RunDirError
from deepnoma.progress import progress_bar
from deepnoma.runtime import resolve_device
from deepnoma.training.logger import TrainingLogger
from deepnoma.training.run_dir import RunDir, learning_differences, result_differences
from deepnoma.training.trainer import (
    PREEMPTION_SIGNALS,
    RunPreempted,
    Trainer,
    _LogClock,
    _Progress,
    anomaly_guard,
    make_training_env,
    new_progress,
    note_compile,
    note_rounding,
    open_logger,
    run_seeds,
    training_collector,
)

__all__ = [
    "StackedTrainer",
    "member_configs",
    "merge_env_states",
    "plan_stack",
    "slice_env_state",
    "train_stacked",
]

# A simulator state's tensors with the copies first (copy_seeds and draws under per_copy only).
_PER_COPY = ("index", "slot", "copy_seeds", "draws")


def member_configs(cfg: Config) -> list[Config]:
    """The K single-seed configs of ``cfg``: seeds ``seed .. seed + K - 1``, ``train.seeds=1``."""
    return [
        cfg.model_copy(
            update={
                "seed": cfg.seed + k,
                "train": cfg.train.model_copy(update={"seeds": 1}),
            }
        )
        for k in range(cfg.train.seeds)
    ]


def slice_env_state(
    state: dict[str, Any], k: int, batch_size: int, env_seed: int, device: torch.device
) -> dict[str, Any]:
    """Run k's part of a stacked env's ``state_dict``, as its own single-run env would save it.

    Per-copy tensors (cells, slots, copy seeds and draw counters, the user model's state, all
    with the copies first) are cut to copies ``k B .. (k + 1) B - 1``. The generator is run k's
    block generator under shared seeding; per copy, whose streams never draw from it, the
    freshly seeded one a single run holds.
    """
    extra = dict(state["_extra_state"])
    rows = slice(k * batch_size, (k + 1) * batch_size)
    for key in _PER_COPY:
        if key in extra:
            extra[key] = extra[key][rows].clone()
    if "users" in extra:
        extra["users"] = {name: v[rows].clone() for name, v in extra["users"].items()}
    blocks = extra.pop("block_generators", None)
    if blocks is not None:
        extra["generator"] = blocks[k]
    else:
        generator = torch.Generator(device=device)
        generator.manual_seed(env_seed)
        extra["generator"] = generator.get_state()
    return {**state, "_extra_state": extra}


def merge_env_states(states: list[dict[str, Any]]) -> dict[str, Any]:
    """The stacked env's ``state_dict`` from its runs' own (``slice_env_state``'s inverse)."""
    first = dict(states[0]["_extra_state"])
    parts = [s["_extra_state"] for s in states]
    for key in _PER_COPY:
        if key in first:
            first[key] = torch.cat([p[key] for p in parts])
    if first.get("seeding", "shared") == "shared":  # each run's generator serves its block
        first["block_generators"] = [p["generator"] for p in parts]
    if "users" in first:
        first["users"] = {
            name: torch.cat([p["users"][name] for p in parts]) for name in first["users"]
        }
    return {**states[0], "_extra_state": first}


class _Member(Trainer):
    """One run of a stack: a ``Trainer`` whose env is a slice of the stack's."""

    def __init__(
        self,
        cfg: Config,
        run_dir: str | Path | RunDir | None,
        argv: list[str],
        launcher: str,
        env: Any,
        agent: Any,
        index: int,
        quiet: bool = False,
    ) -> None:
        super().__init__(
            cfg, run_dir, argv, launcher, env=env, agent=agent, member=index, quiet=quiet
        )
        self.index = index
        self.env_seed = run_seeds(cfg.seed)[0]

    def env_state(self) -> dict[str, Any]:
        """This run's copies of the stacked env, in a single run's layout."""
        return slice_env_state(
            self.env.state_dict(), self.index, self.cfg.train.envs, self.env_seed, self.device
        )


@dataclass
class _Opened:
    """A member's run folder, opened, and its restored counters (None: a fresh run)."""

    run: RunDir
    progress: _Progress | None


@dataclass
class _Slot:
    """A member's run folder, counters, logger and log clock while the stack trains."""

    run: RunDir
    progress: _Progress
    logger: TrainingLogger
    clock: _LogClock


class StackedTrainer:
    """Trains the K seeds of ``cfg`` (``train.seeds = K``) as one batch, one folder per seed.

    Args:
        cfg: The resolved config, ``train.seeds = K``.
        run_dirs: One entry per seed, as ``Trainer``'s ``run_dir`` (None: the default folder).
        resume: Per seed, whether to continue the run in its folder.
        argv: The command line, recorded in each run's provenance.
        launcher: What started the runs, for the provenance.
        quiet: Print no notices (as ``Trainer``'s ``quiet``: a sweep job).

    Raises:
        ConfigError: If ``cfg`` cannot be trained or its seeds cannot be stacked.
    """

    def __init__(
        self,
        cfg: Config,
        run_dirs: list[str | Path | RunDir | None] | None = None,
        resume: list[bool] | None = None,
        argv: list[str] | None = None,
        launcher: str = "local",
        quiet: bool = False,
    ) -> None:
        configs = member_configs(cfg)
        k, b = len(configs), cfg.train.envs
        self.cfg = cfg
        self.batch_size = b
        self.resume = list(resume) if resume is not None else [False] * k
        dirs = list(run_dirs) if run_dirs is not None else [None] * k
        if len(dirs) != k or len(self.resume) != k:
            raise ValueError(f"give one run folder and one resume flag per seed ({k})")
        device = resolve_device(cfg.runtime.device)
        env_seeds = [run_seeds(c.seed)[0] for c in configs]
        self.env = make_training_env(cfg, env_seeds[0], device, batch_size=k * b)
        if cfg.env_seeding == "per_copy":
            self.env.sim.set_copy_seeds(torch.cat([copy_seeds(s, b, device) for s in env_seeds]))
        else:
            self.env.sim.set_block_seeds(env_seeds)
        argv = list(argv) if argv is not None else sys.argv[1:]
        problems = trainability_problems(configs[0])
        if problems:
            raise ConfigError("cannot train this config:\n  " + "\n  ".join(problems))
        agent_seeds = [run_seeds(c.seed)[1] for c in configs]
        self.agent = make_agent(configs[0], self.env.sim, agent_seeds, batch_size=b)
        self.members = [
            _Member(c, d, argv, launcher, self.env, self.agent, i, quiet)
            for i, (c, d) in enumerate(zip(configs, dirs, strict=True))
        ]
        self.argv, self.launcher, self.quiet = argv, launcher, quiet
        self._signal: int | None = None

    @property
    def seeds(self) -> list[int]:
        """The runs' seeds, in stacking order."""
        return [m.cfg.seed for m in self.members]

    def _on_signal(self, signum: int, frame: Any) -> None:
        self._signal = signum

    def run(self, stop_after: int | None = None) -> list[dict[str, Any]]:
        """Train every seed to ``train.total_frames``; returns their final metrics, in order.

        Raises:
            RunDirError: If resumed runs stand at different env steps (resume them alone).
            RunDirError, ConfigError, TrainingDiverged, RunPreempted: As ``Trainer.run``.
        """
        handlers = (
            {s: signal.signal(s, self._on_signal) for s in PREEMPTION_SIGNALS}
            if threading.current_thread() is threading.main_thread()
            else {}
        )
        opened: list[_Opened] = []
        try:
            # Before any folder changes (a resume may discard a finished run's results).
            self._check_same_progress(
                [
                    (m.run_dir, checkpoint_frames(m.run_dir) if r else 0)
                    for m, r in zip(self.members, self.resume, strict=True)
                ]
            )
            for member, resume in zip(self.members, self.resume, strict=True):
                opened.append(_Opened(*member._open(resume)))
            # Again as restored: a damaged newest checkpoint falls back to the one before.
            self._check_same_progress(
                [(o.run.path, o.progress.frames if o.progress else 0) for o in opened]
            )
            for o in opened:
                o.run.record_provenance(self.argv, self.launcher)
            return self._train(opened, stop_after)
        finally:
            for signum, handler in handlers.items():
                signal.signal(signum, handler)
            for member in self.members:
                if member.folder is not None:
                    member.folder.release()

    @staticmethod
    def _check_same_progress(progress: list[tuple[Path | None, int]]) -> None:
        if len({frames for _, frames in progress}) > 1:
            shown = ", ".join(f"{path or 'new run'} at {frames:,}" for path, frames in progress)
            raise RunDirError(
                f"cannot train these runs together: they stand at different env steps "
                f"({shown}); resume each alone with python train.py resume=<run>"
            )

    def _train(self, opened: list[_Opened], stop_after: int | None) -> list[dict[str, Any]]:
        cfg, b = self.cfg, self.batch_size
        members = self.members
        lead = members[0]
        t = cfg.train
        fresh = opened[0].progress is None
        collector = training_collector(
            cfg,
            self.env,
            self.agent,
            lead.frames_per_batch * len(members),
            0 if fresh else opened[0].progress.frames,  # type: ignore[union-attr]
        )
        if not fresh:
            pending = [m._pending for m in members]
            for m in members:
                m._pending = None
            self.env.load_state_dict(merge_env_states([c["env"] for c in pending if c]))
            collector.reset()
        slots = []
        for m, o in zip(members, opened, strict=True):
            p = o.progress or new_progress(b)
            logger = open_logger(m.cfg, o.run.path, resume_from=None if fresh else p.frames)
            slots.append(_Slot(o.run, p, logger, _LogClock(p.frames, p.wall_time)))
        if not self.quiet:
            note_rounding(cfg, lead.frames_per_batch, slots[0].progress.frames, " per seed")
        seeds = self.seeds
        planned = lead.cfg.planned_frames
        bar = progress_bar(
            planned * len(members),
            f"{cfg.scenario.name}/{cfg.agent} s{seeds[0]}-s{seeds[-1]}",
            initial=sum(min(s.progress.frames, planned) for s in slots),
            enabled=t.progress,
        )
        anomaly = anomaly_guard(cfg)
        try:
            with anomaly:
                self._loop(slots, collector, bar, stop_after)
        finally:
            bar.close()
            for slot in slots:
                slot.logger.close()
            collector.shutdown()
        return [m._finish(s.run, s.progress) for m, s in zip(members, slots, strict=True)]

    def _loop(self, slots: list[_Slot], collector: Any, bar: Any, stop_after: int | None) -> None:
        b, members = self.batch_size, self.members
        batches = iter(collector)
        total = self.cfg.train.total_frames
        noted = not self.cfg.runtime.compile
        while slots[0].progress.frames < total:
            start = time.perf_counter()
            schedules = [
                m.agent.set_progress(s.progress.frames) for m, s in zip(members, slots, strict=True)
            ]
            batch = next(batches)
            if not noted:
                noted = note_compile(self.env.sim, bar)
            parts = [batch[k * b : (k + 1) * b] for k in range(len(members))]
            began = time.perf_counter()
            if getattr(collector, "learns", False):  # a sequential loop updated after each slot
                results = collector.metrics
            else:
                results = members[0].learn_all(slots[0].run, slots[0].progress, batch)
            # Each member's share of the one update, for its updates/s scalar.
            update_times = [(time.perf_counter() - began) / len(members)] * len(members)
            elapsed = time.perf_counter() - start
            caught = self._signal  # the same decision for every run of this batch
            for k, (m, s) in enumerate(zip(members, slots, strict=True)):
                m._signal = caught
                m.account(
                    s.run,
                    s.progress,
                    parts[k],
                    results[k],
                    schedules[k],
                    elapsed,
                    update_times[k],
                    s.logger,
                    s.clock,
                )
            bar.update(batch.numel())
            p0 = slots[0].progress
            if p0.waves and p0.batches % self.cfg.train.log_every == 0:
                bar.set_postfix({"ret": f"{p0.waves[-1][0]:.1f}"})
            if caught is not None:
                raise RunPreempted(
                    f"{signal.Signals(caught).name} received: checkpoints written at env step "
                    f"{p0.frames:,} of seeds {self.seeds}; continue them together with the same "
                    "command and reuse=true, or each alone with python train.py resume=<run>",
                    caught,
                )
            for m, s in zip(members, slots, strict=True):
                m.stop_if_asked(s.run, s.progress, stop_after)


def checkpoint_frames(folder: str | Path | None) -> int:
    """Env steps of a run's newest checkpoint, from its name (0 without one or a folder)."""
    if folder is None:
        return 0
    checkpoints = RunDir(folder).checkpoints()
    return int(checkpoints[0].stem.split("_")[-1]) if checkpoints else 0


def plan_stack(
    cfg: Config,
    run_dir: str | Path | None,
    reuse: bool,
    runs_root: str | Path = "runs",
    continue_own: bool | None = None,
    quiet: bool = False,
) -> tuple[list[dict[str, Any] | None], list[Path | None], list[bool]]:
    """What each seed of ``cfg`` needs: its finished metrics, or a folder and a resume flag.

    With ``run_dir`` the runs go to ``<run_dir>/s<seed>``. A run already there is continued
    when ``continue_own`` (default: ``reuse``; a requeued sweep job always continues its own);
    it may differ from ``cfg`` only in its budget, which then grows. ``reuse`` also takes a
    finished run of the same result found under ``runs_root`` as it is (saying so unless
    ``quiet``), and continues an unfinished one.

    Returns:
        Per seed: the metrics of a finished run to reuse (else None), the folder to train in
        (None: the default), and whether to resume it.

    Raises:
        RunDirError: If a ``<run_dir>/s<seed>`` folder holds a run that is not to be
            continued, or a run of a config that learns differently.
    """
    own = reuse if continue_own is None else continue_own
    finished: list[dict[str, Any] | None] = []
    folders: list[Path | None] = []
    resume: list[bool] = []
    for member in member_configs(cfg):
        path = None if run_dir is None else Path(run_dir) / f"s{member.seed}"
        found: RunDir | None = None
        if path is not None and (path / RunDir.CONFIG).is_file():
            if not own:
                raise RunDirError(
                    f"{path} already holds a run: give another run_dir=, or reuse=true to "
                    "continue it (a finished run is reported as it is)"
                )
            found = RunDir(path)
            diff = learning_differences(found.read_config(), member)
            if diff:
                raise RunDirError(
                    f"{path} holds a run of another config (it differs in "
                    f"{', '.join(diff[:4])}): give another run_dir="
                )
        elif path is not None and path.exists() and any(path.iterdir()):
            raise RunDirError(f"{path} exists and is not empty: give another run_dir=")
        if found is None and reuse:
            found = RunDir.find(member, runs_root)
        done = (
            found is not None
            and found.is_finished()
            and not result_differences(found.read_config(), member)
        )
        if done:
            assert found is not None
            if not quiet:
                print(f"reusing the finished run {found.path}")
            finished.append(found.read_metrics())
            folders.append(found.path)
            resume.append(False)
        else:
            finished.append(None)
            folders.append(found.path if found is not None else path)
            resume.append(found is not None)
    return finished, folders, resume


def train_stacked(
    cfg: Config,
    run_dir: str | Path | None,
    reuse: bool,
    argv: list[str],
    launcher: str = "local",
    runs_root: str | Path = "runs",
    continue_own: bool | None = None,
    quiet: bool = False,
    reused: list[Path] | None = None,
) -> list[tuple[Path, dict[str, Any]]]:
    """Train (or reuse) the K seeds of ``cfg`` (see ``plan_stack`` for the arguments).

    The seeds that need training stack together when they stand at the same env steps and
    are consecutive; otherwise (a stack resumed beside new seeds, or some seeds reused) each
    such group trains as its own stack, in turn.

    Args:
        cfg: The resolved config, ``train.seeds = K``.
        run_dir: The folder whose ``s<seed>`` folders hold the runs (None: the defaults).
        reuse: Report finished runs of the same result as they are, continue unfinished ones.
        argv: The command line, recorded in each run's provenance.
        launcher: What started the runs, for the provenance.
        runs_root: Where ``reuse`` looks for runs.
        continue_own: Continue a run already in ``<run_dir>/s<seed>`` (default: ``reuse``).
        quiet: Print no notices (a sweep job, see ``Trainer``).
        reused: A list that receives the folder of every finished run reported as it is.

    Returns:
        Per seed, in seed order: its run folder and final metrics.
    """
    finished, folders, resume = plan_stack(cfg, run_dir, reuse, runs_root, continue_own, quiet)
    if reused is not None:
        reused.extend(
            Path(f) for f, m in zip(folders, finished, strict=True) if m is not None and f
        )
    groups: dict[int, list[int]] = {}
    for k, metrics in enumerate(finished):
        if metrics is None:
            groups.setdefault(checkpoint_frames(folders[k]) if resume[k] else 0, []).append(k)
    results: list[tuple[Path, dict[str, Any]] | None] = [
        None if m is None else (Path(folders[k] or ""), m) for k, m in enumerate(finished)
    ]
    for ks in groups.values():
        for run in _consecutive(ks):
            sub = cfg.model_copy(
                update={
                    "seed": cfg.seed + run[0],
                    "train": cfg.train.model_copy(update={"seeds": len(run)}),
                }
            )
            trainer = StackedTrainer(
                sub, [folders[k] for k in run], [resume[k] for k in run], argv, launcher, quiet
            )
            for k, member, metrics in zip(run, trainer.members, trainer.run(), strict=True):
                assert member.run_dir is not None
                results[k] = (member.run_dir, metrics)
    return [r for r in results if r is not None]


def _consecutive(ks: list[int]) -> list[list[int]]:
    """``ks`` (ascending) cut into runs of consecutive numbers."""
    runs: list[list[int]] = []
    for k in ks:
        if runs and runs[-1][-1] == k - 1:
            runs[-1].append(k)
        else:
            runs.append([k])
    return runs
