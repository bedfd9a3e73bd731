"""Many runs at once: ``train.py -m`` through Hydra's sweepers and launchers.

``python train.py -m config=tiny_2uav agent=central_q,decentral_q seed=range(3)`` expands the
sweep with Hydra's override grammar (comma lists, ``range()``, ``glob()``, and ``interval()`` for
sweepers such as Optuna), validates every job's config with deepnoma's own strict loader first
(a typo in any job exits 2 before anything runs or any folder exists), then hands the jobs to the
launcher chosen with ``hydra/launcher=``: ``joblib`` (default: local processes, as many at once
as ``runtime.jobs``, default the core count), ``submitit_local``, ``submitit_slurm`` (or the
example ``slurm`` config) and ``ray`` (``pip install deepnoma[ray]``).

Each job trains one run in its own folder ``<sweep dir>/<job number>`` (a ``RunDir``): a job
requeued after preemption finds its run there and resumes it. With ``reuse=true`` a job whose
result already exists under ``runs/`` (same learning keys, budget and test) reports that run
instead of training, and resumes an unfinished one. At the end ``summary.json`` and
``summary.md`` in the sweep folder list every job; ``evaluate.py <sweep dir>`` compares them.

With ``stack_seeds=true`` a swept list of consecutive seeds (``seed=range(5)``) becomes one
stacked job per combination of the other keys (``seed=0 train.seeds=5``, see
``deepnoma.training.stacked``): the same runs, bit for bit, in fewer processes.
"""

from __future__ import annotations

import itertools
import json
import os
import signal
import sys
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any

from deepnoma.errors import CliError, ConfigError, UserError, check_unique_keys, parse_bool

if TYPE_CHECKING:
    from omegaconf import DictConfig

    from deepnoma.config import Config

__all__ = [
    "HYDRA_PREFIXES",
    "MULTIRUN_FLAGS",
    "SUMMARY",
    "Job",
    "check_hydra_overrides",
    "expand_sweep",
    "hydra_main",
    "is_multirun",
    "note_sweep_rounding",
    "read_summary",
    "run_sweep",
    "single_run_hydra",
    "split_hydra_args",
    "stack_seed_sweep",
    "sweep",
    "sweep_jobs",
    "train_job",
    "write_summary",
]

MULTIRUN_FLAGS = ("-m", "--multirun")
HYDRA_PREFIXES = ("hydra.", "hydra/", "+hydra", "++hydra", "~hydra")
"""How Hydra's own overrides begin: ``hydra.sweep.dir=...``, ``hydra/launcher=...``, ..."""
# Keys of a sweep job that are not config keys: how runs are found, not what they learn.
_JOB_SELECTORS = ("reuse", "runs")
SUMMARY = "summary.json"
# Hydra keys that only a sweep uses: a single run ignores them, as Hydra's own run mode does.
_SWEEP_ONLY = (
    "hydra/launcher",
    "hydra/sweeper",
    "hydra.launcher.",
    "hydra.sweeper.",
    "hydra.sweep.",
)
STOP = ".stop"
"""A sweep folder's stop request: written when a signal preempts the sweep; a job that has not
started yet finds it and stops at once (launchers in other processes too)."""
# The stop signals a sweep's main process catches while its jobs run (a job's trainer catches
# them itself while it trains, see deepnoma.training.trainer).
_STOP_SIGNALS = (signal.SIGTERM, signal.SIGUSR1, signal.SIGUSR2, signal.SIGINT)


def is_multirun(argv: Sequence[str]) -> bool:
    """Whether ``argv`` asks for a Hydra multirun."""
    return any(a in MULTIRUN_FLAGS for a in argv)


@dataclass
class Job:
    """One job of a sweep: its overrides (deepnoma's, no Hydra keys) and resolved config."""

    overrides: list[str]
    cfg: Config

    @property
    def frames(self) -> int:
        """Env steps it trains: ``train.total_frames`` rounded up to whole batches, per seed."""
        return self.cfg.planned_frames * self.cfg.train.seeds

    def run_folders(self, folder: Path) -> list[Path]:
        """Where its runs go in job folder ``folder``: itself, or ``s<seed>`` per stacked seed."""
        k = self.cfg.train.seeds
        if k == 1:
            return [folder]
        return [folder / f"s{self.cfg.seed + i}" for i in range(k)]

    def member_configs(self) -> list[Config]:
        """The single-seed config of each of its runs (one, unless ``train.seeds`` stacks)."""
        from deepnoma.training.stacked import member_configs

        return member_configs(self.cfg) if self.cfg.train.seeds > 1 else [self.cfg]


def split_hydra_args(args: Sequence[str]) -> tuple[list[str], list[str]]:
    """(Hydra's own overrides, the others) of a command line whose ``--options`` are out.

    A deepnoma override loses a leading ``+`` or ``++``: Hydra adds a key with them, and every
    deepnoma key exists already (with its default), so adding one is setting it.

    Raises:
        CliError: For ``~key`` (Hydra's deletion) of a deepnoma key.
    """
    hydra_args, ours = [], []
    for arg in args:
        if arg.startswith(HYDRA_PREFIXES):
            hydra_args.append(arg)
        elif arg.startswith("~"):
            raise CliError(
                f"{arg}: a deepnoma key cannot be deleted; every key has a default, which a "
                "config without it takes: leave the key out of your YAML file, or set "
                f"{arg[1:].partition('=')[0]}=VALUE"
            )
        else:
            ours.append(arg.lstrip("+") if "=" in arg else arg)
    return hydra_args, ours


def _split(argv: Sequence[str]) -> tuple[list[str], list[str], list[str]]:
    """(Hydra's own arguments, deepnoma overrides, other flags) of a multirun command line."""
    flags = [a for a in argv if a.startswith("-") and a not in MULTIRUN_FLAGS]
    hydra_args, ours = split_hydra_args(
        [a for a in argv if a not in MULTIRUN_FLAGS and a not in flags]
    )
    for arg in ours:
        if "=" not in arg:
            raise CliError(
                f"unexpected argument {arg!r}: arguments are key=value (see python train.py --help)"
            )
    return hydra_args, ours, flags


def check_hydra_overrides(hydra_args: Sequence[str]) -> DictConfig:
    """Hydra's config composed with ``hydra_args`` (deepnoma's Hydra settings, as a sweep).

    Raises:
        CliError: With Hydra's message (e.g. the launchers there are), for an override Hydra
            refuses: an unknown launcher or key, a value of the wrong type.
    """
    from hydra import compose, initialize_config_module
    from hydra.core.global_hydra import GlobalHydra
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    if GlobalHydra.instance().is_initialized():
        GlobalHydra.instance().clear()  # left by an earlier Hydra run in this process
    try:
        with initialize_config_module("deepnoma.hydra_conf", version_base="1.3"):
            return compose("train", overrides=list(hydra_args), return_hydra_config=True)
    except (HydraException, OmegaConfBaseException) as exc:
        text = str(exc).strip()
        for name, extra in (("ray", "ray"), ("optuna", "optuna")):
            if f"/{name}'" in text:
                text += f"\n(hydra/...={name} needs its plugin: pip install 'deepnoma[{extra}]')"
        raise CliError(f"Hydra refuses {' '.join(hydra_args)}: {text}") from None


def single_run_hydra(hydra_args: Sequence[str]) -> tuple[str | None, list[str]]:
    """What Hydra's overrides mean for a single run (no ``-m``): its folder, and notes.

    ``hydra.run.dir=PATH`` is the run folder (``run_dir=PATH``; Hydra's interpolations such
    as ``${now:%Y-%m-%d}`` resolve). The launcher and sweep keys only apply to a sweep: a
    single run ignores them, as Hydra's run mode does, with a note. The other Hydra keys
    (job logging, ``hydra.job.chdir``, output subfolders, ...) have nothing to act on, since
    the run folder, its logs and its provenance are deepnoma's (``RunDir``): refused.

    Returns:
        ``(run_dir, notes)``: the folder ``hydra.run.dir`` names (None without it) and one
        note per ignored override.

    Raises:
        CliError: For an override Hydra refuses, or one a single run cannot honour.
    """
    if not hydra_args:
        return None, []
    check_unique_keys(hydra_args)  # each key once, as every other key
    composed = check_hydra_overrides(hydra_args)
    run_dir, notes = None, []
    for arg in hydra_args:
        key = arg.lstrip("+~").partition("=")[0]
        if key == "hydra.run.dir":
            from omegaconf import OmegaConf

            run_dir = str(OmegaConf.select(composed, "hydra.run.dir"))
        elif key.startswith(_SWEEP_ONLY):
            notes.append(f"note: {arg} applies to sweeps (-m); this single run ignores it")
        else:
            raise CliError(
                f"{arg}: a single run has no use for it (deepnoma's run folder holds the run, "
                "its logs and its provenance); a single run takes hydra.run.dir=PATH (its run "
                "folder, as run_dir=), and the launcher and sweep keys apply with -m"
            )
    return run_dir, notes


def hydra_main(argv: Sequence[str]) -> None:
    """Hydra's own ``@hydra.main`` program on ``argv``, with ``train_job`` as its task.

    What a sweep launches through (``-m``), and what answers ``--cfg hydra``, ``--info`` and
    ``--hydra-help`` (Hydra's own output). deepnoma overrides in ``argv`` must be force-added
    (``++key=value``): Hydra's side of the config has none of deepnoma's keys.
    """
    import hydra

    saved = sys.argv
    sys.argv = [saved[0] if saved else "train.py", *argv]
    try:
        hydra.main(
            config_path="pkg://deepnoma.hydra_conf", config_name="train", version_base="1.3"
        )(train_job)()
    finally:
        sys.argv = saved


def stack_seed_sweep(overrides: Sequence[str]) -> list[str]:
    """A sweep's overrides with its swept consecutive seeds as one stack (``stack_seeds=true``).

    ``seed=range(3, 8)`` (or ``seed=3,4,5,6,7``) becomes ``seed=3 train.seeds=5``: one job per
    combination of the other keys, training the same runs (``train.seeds`` stacks them in one
    process, each bit-identical to its seed alone).

    Raises:
        CliError: If the seeds are not consecutive and increasing, or ``train.seeds`` is given
            too.
    """
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.errors import HydraException

    out, seeds = [], None
    for item in overrides:
        key = item.partition("=")[0]
        if key == "train.seeds":
            raise CliError(
                f"{item}: stack_seeds=true sets train.seeds from the swept seeds; drop one of them"
            )
        if key != "seed":
            out.append(item)
            continue
        try:
            (parsed,) = OverridesParser.create().parse_overrides([item])
        except HydraException as exc:
            raise CliError(f"cannot parse the sweep: {exc}") from None
        values = _values(parsed)
        if not all(v.lstrip("-").isdigit() for v in values):
            raise CliError(f"{item}: stack_seeds=true needs integer seeds")
        seeds = [int(v) for v in values]
    if seeds is None:
        return out
    if seeds != list(range(seeds[0], seeds[0] + len(seeds))):
        raise CliError(
            f"seed={','.join(map(str, seeds))}: stack_seeds=true stacks consecutive increasing "
            "seeds, e.g. seed=range(5); sweep the others without stack_seeds"
        )
    return [*out, f"seed={seeds[0]}", f"train.seeds={len(seeds)}"]


def _values(override: Any) -> list[str]:
    """The values a sweep override takes, as override strings (interval sweeps: its start)."""
    from hydra.core.override_parser.types import ValueType

    if not override.is_sweep_override():
        return [override.get_value_element_as_str()]
    if override.value_type == ValueType.INTERVAL_SWEEP:
        # A sweeper (e.g. Optuna) samples inside the interval: validate the config at its ends.
        interval = override.value()
        return [str(interval.start), str(interval.end)]
    if override.value_type == ValueType.GLOB_CHOICE_SWEEP:
        raise CliError(f"{override.input_line}: glob() sweeps are not supported; list the values")
    return list(override.sweep_string_iterator())


def expand_sweep(overrides: Sequence[str]) -> list[list[str]]:
    """Every combination of a sweep's override values (Hydra's grammar), in Hydra's order.

    Raises:
        CliError: For an override Hydra's grammar cannot parse.
    """
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.errors import HydraException

    try:
        parsed = OverridesParser.create().parse_overrides(list(overrides))
    except HydraException as exc:
        raise CliError(f"cannot parse the sweep: {exc}") from None
    keys = [o.key_or_group for o in parsed]
    values = [_values(o) for o in parsed]
    for override, choices in zip(parsed, values, strict=True):
        if not choices:
            raise CliError(
                f"{override.input_line}: the sweep gives {override.key_or_group} no value, so "
                "it would run no job; give at least one (e.g. seed=range(3))"
            )
    combos = itertools.product(*values)
    return [[f"{k}={v}" for k, v in zip(keys, combo, strict=True)] for combo in combos]


def _validate(jobs: list[list[str]]) -> list[Job]:
    """Each job's config through deepnoma's loader; all problems at once."""
    from deepnoma.agents import trainability_problems
    from deepnoma.config import DEFAULT_PRESET, load_config
    from deepnoma.runtime import resolve_device

    out, problems = [], []
    for overrides in jobs:
        preset = DEFAULT_PRESET
        rest = []
        for item in overrides:
            key, _, value = item.partition("=")
            if key == "config":
                preset = value
            elif key == "reuse":
                parse_bool(key, value)  # a typo stops the sweep before it launches
            elif key in _JOB_SELECTORS:
                continue
            elif key in ("resume", "run_dir"):
                raise CliError(
                    f"{key}= cannot be swept: each job of a multirun has its own folder in the "
                    "sweep folder (use reuse=true to continue an earlier study)"
                )
            else:
                rest.append(item)
        try:
            cfg = load_config(preset, rest)
            issues = trainability_problems(cfg)
            if issues:
                raise ConfigError("cannot train this config:\n  " + "\n  ".join(issues))
            resolve_device(cfg.runtime.device)
        except UserError as err:
            problems.append(f"job {' '.join(overrides) or '(defaults)'}:\n  {err}")
            continue
        out.append(Job(overrides, cfg))
    if problems:
        raise ConfigError(
            f"{len(problems)} of {len(jobs)} jobs are invalid:\n" + "\n".join(problems)
        )
    return out


def sweep_jobs(overrides: Sequence[str]) -> tuple[list[str], list[Job]]:
    """A sweep's deepnoma overrides as Hydra is to launch them, and their validated jobs.

    ``stack_seeds=`` is taken out, and where it says true the swept seeds are stacked
    (``stack_seed_sweep``).

    Raises:
        CliError, ConfigError: For an override that cannot be parsed or stacked, or any
            invalid job (all of them named at once).
    """
    stack = [a for a in overrides if a.partition("=")[0] == "stack_seeds"]
    ours = [a for a in overrides if a not in stack]
    if stack and parse_bool("stack_seeds", stack[-1].partition("=")[2]):
        ours = stack_seed_sweep(ours)
    return ours, _validate(expand_sweep(ours))


def _flag(overrides: Sequence[str], key: str, default: str) -> str:
    for item in overrides:
        k, _, v = item.partition("=")
        if k == key:
            return v
    return default


def run_sweep(argv: Sequence[str]) -> int:
    """``train.py -m``: validate and launch a multirun; returns the exit status.

    The status is 0 when every job finished and 2 when a job failed (each job's error is in
    the summary); 128 + the signal when a stop signal preempted the sweep (its jobs are
    recorded as preempted, and the same command with ``hydra.sweep.dir=`` that folder
    continues them).
    """
    folder, rows = sweep(argv)
    for row in rows:
        print(f"  job {row['job']}: {row['status']:9s} {row['overrides']}  {row.get('run', '')}")
    print(f"summary: {folder / 'summary.md'}; compare with python evaluate.py {folder}")
    signum = stop_signal(folder)
    if signum is not None:
        again = [a for a in argv if not a.lstrip("+").startswith("hydra.sweep.dir=")]
        print(
            f"{signal.Signals(signum).name} received: the sweep stopped; its preempted jobs "
            f"continue with python train.py {' '.join(again)} hydra.sweep.dir={folder}",
            file=sys.stderr,
        )
        return 128 + signum
    return 2 if any(r["status"] != "finished" for r in rows) else 0


def sweep(
    argv: Sequence[str],
    sweep_dir: str | Path | None = None,
    on_launch: Callable[[list[Job]], None] | None = None,
) -> tuple[Path, list[dict[str, Any]]]:
    """Validate every job of a sweep, launch them, and summarize; returns (folder, rows).

    Args:
        argv: Overrides in Hydra's grammar (``-m`` optional): deepnoma keys, ``reuse=``,
            ``runs=``, and Hydra's own ``hydra.*`` / ``hydra/launcher=...``.
        sweep_dir: Where the sweep folder goes (default ``<runs>/multirun/<time>``, or
            ``hydra.sweep.dir=`` from ``argv``).
        on_launch: Called with the validated jobs right before they launch (e.g. to start
            work that needs their configs but not their runs).

    Raises:
        ConfigError: If any job's config is invalid (nothing is launched).
    """
    hydra_args, ours, flags = _split(argv)
    if flags:
        raise CliError(f"unknown option {flags[0]!r} with -m (options: -m/--multirun, --help)")
    check_unique_keys([*hydra_args, *ours])
    ours, jobs = sweep_jobs(ours)
    if "optuna" not in " ".join(hydra_args):  # _optuna_trials names the missing plugin
        check_hydra_overrides(hydra_args)
    from deepnoma.config import check_learner_overrides

    check_learner_overrides([job.cfg.agent for job in jobs], ours)
    given = {a.split("=")[0].lstrip("+") for a in hydra_args}
    root = Path(_flag(ours, "runs", "runs"))
    if "hydra.sweep.dir" in given:
        folder = Path(_flag([a.lstrip("+") for a in hydra_args], "hydra.sweep.dir", ""))
    else:
        folder = Path(sweep_dir or root / "multirun" / datetime.now().strftime("%Y%m%d-%H%M%S-%f"))
        hydra_args.append(f"hydra.sweep.dir={folder}")
    groups = [a.lstrip("+").removeprefix("hydra/") for a in hydra_args]
    launcher = _flag(groups, "launcher", "joblib")
    sweeper = _flag(groups, "sweeper", "basic")
    if sweeper == "optuna":
        jobs = _optuna_trials(jobs, hydra_args)
        # deepnoma's objective is a sum-rate, and a study is reproducible from its seed.
        for key, value in (("direction", "maximize"), ("sampler.seed", "0")):
            if f"hydra.sweeper.{key}" not in given:
                hydra_args.append(f"hydra.sweeper.{key}={value}")
    _check_sweep_folder(folder)
    if sweeper == "basic":
        _check_job_folders(folder, jobs)
    if launcher == "joblib" and "hydra.launcher.n_jobs" not in given:
        n_jobs = jobs[0].cfg.runtime.jobs or os.cpu_count() or 1
        hydra_args.append(f"hydra.launcher.n_jobs={min(n_jobs, len(jobs))}")
    print(f"sweep: {len(jobs)} jobs on launcher {launcher}, sweeper {sweeper}, in {folder}")
    note_sweep_rounding(jobs)
    if on_launch is not None:
        on_launch(jobs)
    (folder / STOP).unlink(missing_ok=True)  # a repeated command continues a stopped sweep
    monitor = _Progress(folder, jobs)
    monitor.start()
    handlers = _catch_stop_signals(folder)
    try:
        _launch(hydra_args, ours)
    except Exception:
        if stop_signal(folder) is None:
            raise
        # A launcher whose workers the signal ended: the summary says what each job did.
    finally:
        for signum, handler in handlers.items():
            signal.signal(signum, handler)
        monitor.stop()
    return folder, write_summary(folder, jobs)


def note_sweep_rounding(jobs: Sequence[Job]) -> None:
    """Say once, on stderr, which budgets of a sweep are not whole batches (the jobs do not).

    A run trains whole batches of ``train.envs x train.steps_per_batch`` env steps, so a
    ``train.total_frames`` between two is rounded up (``Config.planned_frames``); one line per
    distinct rounding, with the number of runs it concerns.
    """
    rounded: dict[tuple[int, int, int], int] = {}
    runs = 0
    for job in jobs:
        for member in job.member_configs():
            runs += 1
            total, per_batch = member.train.total_frames, member.frames_per_batch
            if total % per_batch:
                key = (total, per_batch, member.planned_frames)
                rounded[key] = rounded.get(key, 0) + 1
    for (total, per_batch, planned), count in rounded.items():
        print(
            f"note: train.total_frames={total:,} is not a whole number of batches of "
            f"{per_batch:,} env steps (train.envs x train.steps_per_batch): {count} of the "
            f"{runs} runs train {planned:,}",
            file=sys.stderr,
        )


def _catch_stop_signals(folder: Path) -> dict[int, Any]:
    """While the jobs run: a stop signal writes the stop request instead of killing the sweep.

    The jobs running then are preempted by their own trainers (a signal sent to the sweep's
    process group, as Ctrl-C, ``scancel`` or a batch system's preemption do, reaches them);
    the jobs not started yet stop at once. Main thread only (Python delivers signals there).
    """
    if threading.current_thread() is not threading.main_thread():
        return {}

    def stop(signum: int, frame: Any) -> None:
        request_stop(folder, signum)

    return {s: signal.signal(s, stop) for s in _STOP_SIGNALS}


def request_stop(folder: Path, signum: int) -> None:
    """Ask every job of the sweep in ``folder`` that has not started to stop (``STOP``)."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        (folder / STOP).write_text(json.dumps({"signal": int(signum)}))
    except OSError:
        pass  # the jobs' own checkpoints still stop them; the sweep exits 128 + the signal


def stop_signal(folder: Path) -> int | None:
    """The signal that stopped the sweep in ``folder`` (None when it was not stopped)."""
    try:
        signum = json.loads((folder / STOP).read_text())["signal"]
    except (OSError, ValueError, KeyError, TypeError):
        return None
    return signum if isinstance(signum, int) and signum > 0 else None


def _check_sweep_folder(folder: Path) -> None:
    """Refuse a sweep folder that is a file, lies below a file or cannot be written.

    Raises:
        CliError: Naming the path in the way.
    """
    for path in (*reversed(folder.parents), folder):
        if path.exists() and not path.is_dir():
            raise CliError(
                f"hydra.sweep.dir={folder}: {path} is a file, not a folder; give a folder "
                "(it is created)"
            )
    existing = next(p for p in (folder, *folder.parents) if p.exists())
    if not os.access(existing, os.W_OK | os.X_OK):
        raise CliError(f"hydra.sweep.dir={folder}: {existing} is not writable")


def _check_job_folders(folder: Path, jobs: list[Job]) -> None:
    """Refuse a sweep folder whose job folders hold other jobs' runs (nothing is launched).

    Hydra names job folders by job number, so a sweep with other values or in another order
    than the one that wrote ``folder`` would send job ``k`` into a folder holding a different
    run. A requeued or repeated sweep finds its own runs there and continues them.

    Raises:
        CliError: Naming the first clashing job folders, and the fix.
    """
    from deepnoma.training.run_dir import RunDir, learning_differences

    clashes = []
    for k, job in enumerate(jobs):
        stacked = job.cfg.train.seeds > 1
        if stacked and (folder / str(k) / RunDir.CONFIG).is_file():
            clashes.append(
                f"{folder / str(k)} holds a single run but is where job {k} "
                f"({' '.join(job.overrides)}) would stack {job.cfg.train.seeds} seeds"
            )
        for path, member in zip(
            job.run_folders(folder / str(k)), job.member_configs(), strict=True
        ):
            run = RunDir(path)
            if not run.config_path.is_file():
                continue  # an empty folder, or a job that reused a run found elsewhere
            try:
                saved = run.read_config()
            except UserError:
                clashes.append(f"{run.path}: its config.yaml cannot be read")
                continue
            differs = learning_differences(saved, member)
            if differs:
                clashes.append(
                    f"{run.path} holds another run (differs in {', '.join(differs[:3])}) but "
                    f"is where job {k} ({' '.join(job.overrides)}) would go"
                )
    if clashes:
        shown = "\n  ".join(clashes[:5]) + ("\n  ..." if len(clashes) > 5 else "")
        raise CliError(
            f"the sweep folder {folder} holds runs of another sweep (Hydra numbers job folders "
            f"by position in the sweep):\n  {shown}\nchoose a new hydra.sweep.dir=; with "
            "reuse=true the finished runs of the earlier sweep are still found and reused"
        )


def _optuna_trials(checked: list[Job], hydra_args: list[str]) -> list[Job]:
    """The jobs an Optuna sweep will run: ``hydra.sweeper.n_trials`` of them, sampled later.

    The configs at the ends of every ``interval()`` and at every ``choice()`` value have been
    validated; each trial is planned with the largest of their budgets (for the progress bar),
    and its real overrides are those the job records in its folder.
    """
    try:
        from hydra_plugins.hydra_optuna_sweeper import optuna_sweeper  # noqa: F401
    except ImportError:
        raise CliError(
            "hydra/sweeper=optuna needs the Optuna sweeper: pip install 'deepnoma[optuna]'"
        ) from None
    text = _flag([a.lstrip("+") for a in hydra_args], "hydra.sweeper.n_trials", "20")
    try:
        n_trials = int(text)
    except ValueError:
        n_trials = 0
    if n_trials < 1:
        raise CliError(f"hydra.sweeper.n_trials={text!r}: give a whole number of trials >= 1")
    largest = max(checked, key=lambda j: j.frames)
    return [Job(["(sampled by optuna)"], largest.cfg) for _ in range(n_trials)]


def _launch(hydra_args: list[str], ours: list[str]) -> None:
    """Run Hydra's multirun with our overrides force-added (the loader has validated them)."""
    hydra_main(["-m", *hydra_args, *(f"++{o}" for o in ours)])


def train_job(_: Any) -> dict[str, Any] | float:
    """Hydra's task: train (or reuse, or resume) the run of one job; never raises a UserError.

    The job's config is rebuilt from its overrides by deepnoma's loader, exactly as a single
    ``train.py`` run would be; the run folder is Hydra's job folder. Under an optimizing
    sweeper (Optuna) the task returns the objective instead of the job's record: the run's
    final test steady-state sum-rate (NaN for a failed job, which Optuna marks failed); for a
    prediction learner, its final exact value error (give the sweeper direction=minimize).
    """
    from hydra.core.hydra_config import HydraConfig

    record = _train_job()
    if "optuna" not in str(HydraConfig.get().sweeper.get("_target_", "")):
        return record
    if record["status"] != "finished":
        return float("nan")
    from deepnoma.training.run_dir import RunDir

    # A trial of stacked seeds (train.seeds=K) is scored by its seeds' mean.
    runs = record.get("runs", [record.get("run")])
    scores = [_objective(RunDir(r).read_metrics()) for r in runs]
    return float(sum(scores) / len(scores))


def _objective(metrics: dict[str, Any]) -> float:
    """An optimizing sweeper's score of a run: its test sum-rate, or a prediction's VE."""
    if "test_steady_sum_rate" in metrics:
        return float(metrics["test_steady_sum_rate"])
    return float(metrics["objectives"]["value_error"])


def _train_job() -> dict[str, Any]:
    """``train_job``'s work: the job's record, ``{"status": ..., "run" or "error": ...}``."""
    from hydra.core.hydra_config import HydraConfig

    from deepnoma.plugins import load_plugins
    from deepnoma.training.run_dir import RunDir
    from deepnoma.training.trainer import RunPreempted, Trainer

    hc = HydraConfig.get()
    overrides = [o.lstrip("+") for o in hc.overrides.task]
    folder = RunDir(hc.runtime.output_dir)
    launcher = str(hc.launcher.get("_target_", "?")).rsplit(".", 1)[-1]
    sweep_dir = Path(hc.sweep.dir)
    if stop_signal(sweep_dir) is not None:  # the sweep was preempted before this job began
        folder.path.mkdir(parents=True, exist_ok=True)
        folder.record_outcome({"status": "preempted", "overrides": overrides})
        return {"status": "preempted"}
    folder.record_outcome({"status": "running", "overrides": overrides})
    # The sweep reports the run folders, the roundings and the failures once, above its bar;
    # the jobs say nothing on the terminal they share with it.
    quiet = True
    try:
        load_plugins()  # a job in a fresh process (loky, submitit, SLURM) imports them anew
        (job,) = _validate([overrides])
        cfg = job.cfg.model_copy(
            update={"train": job.cfg.train.model_copy(update={"progress": False})}
        )
        reuse = parse_bool("reuse", _flag(overrides, "reuse", "false"))
        if cfg.train.seeds > 1:
            from deepnoma.training.stacked import train_stacked

            # Runs in <job>/s<seed>; a requeued job continues its own, reuse= finds others.
            reused: list[Path] = []
            runs = [
                str(path.resolve())
                for path, _ in train_stacked(
                    cfg,
                    folder.path,
                    reuse,
                    overrides,
                    launcher,
                    runs_root=_flag(overrides, "runs", "runs"),
                    continue_own=True,
                    quiet=quiet,
                    reused=reused,
                )
            ]
            folder.record_outcome(
                {
                    "status": "finished",
                    "runs": runs,
                    "reused": [str(p.resolve()) for p in reused],
                    "overrides": overrides,
                }
            )
            return {"status": "finished", "runs": runs}
        if reuse:
            found = RunDir.find(cfg, Path(_flag(overrides, "runs", "runs")))
            if found is not None and found.path.resolve() != folder.path.resolve():
                # An earlier run: reported as it is when finished (and intact), else continued
                # (resume finishes it, or rebuilds its results).
                intact = found.is_finished() and _intact(found, say=not quiet)
                status = "reused" if intact else "continued"
                folder.record_outcome(
                    {"status": status, "run": str(found.path.resolve()), "overrides": overrides}
                )
                if not intact:
                    Trainer(cfg, found.path, argv=overrides, launcher=launcher, quiet=quiet).run(
                        resume=True
                    )
                return {"status": "finished", "run": str(found.path.resolve())}
        resume = (folder.path / RunDir.CONFIG).is_file()  # a requeued job: its run is here
        Trainer(cfg, folder.path, argv=overrides, launcher=launcher, quiet=quiet).run(resume=resume)
        return {"status": "finished", "run": str(folder.path.resolve())}
    except RunPreempted as err:
        # Checkpointed: the sweep stops (no later job starts) and this job continues when the
        # same sweep runs again.
        print(f"job {hc.job.num} ({' '.join(overrides)}): {err}", file=sys.stderr)
        request_stop(sweep_dir, err.signum)
        folder.record_outcome({"status": "preempted", "error": str(err), "overrides": overrides})
        return {"status": "preempted", "error": str(err)}
    except UserError as err:
        if not _on_terminal(sys.stderr):  # a log file (SLURM, submitit) keeps its error
            print(f"error in job {hc.job.num} ({' '.join(overrides)}): {err}", file=sys.stderr)
        folder.record_outcome({"status": "failed", "error": str(err), "overrides": overrides})
        return {"status": "failed", "error": str(err)}


def _on_terminal(stream: Any) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):
        return False


def _intact(run: Any, say: bool = True) -> bool:
    """Whether a finished run's metrics and final checkpoint agree and load (``say`` why not)."""
    try:
        run.read_final()
    except UserError as err:
        if say:
            print(f"note: the finished run {run.path} cannot be reused as it is ({err}); resuming")
        return False
    return True


def read_summary(folder: str | Path) -> list[dict[str, Any]]:
    """The rows of a sweep's ``summary.json`` (as ``write_summary`` wrote them).

    Raises:
        RunDirError: If the file is missing or damaged.
    """
    from deepnoma.errors import RunDirError

    path = Path(folder) / SUMMARY
    try:
        rows = json.loads(path.read_text())
        if not isinstance(rows, list) or not all("run" in r and "status" in r for r in rows):
            raise ValueError("not a list of job rows")
    except (OSError, ValueError) as exc:
        raise RunDirError(f"{path} is damaged ({exc}); run the sweep again to rewrite it") from None
    return rows


def _origin(outcome: dict[str, Any], run: Any, job_dir: Any) -> str:
    """Where a job's run came from: ``trained`` here, ``reused`` or ``continued`` (earlier)."""
    path = run.path.resolve()
    if path.is_relative_to(job_dir.path.resolve()):
        return "trained"  # in the job's folder (a requeued job continues its own run)
    if "runs" in outcome:  # stacked seeds: the reused ones are listed
        return "reused" if str(path) in outcome.get("reused", []) else "continued"
    return "continued" if outcome.get("status") == "continued" else "reused"


def write_summary(folder: Path, jobs: list[Job]) -> list[dict[str, Any]]:
    """``summary.json`` and ``summary.md``: one row per run (status, origin, folder, metrics).

    A row's ``reused`` is true when the job reported a finished earlier run as it is
    (``reuse=true``) instead of training, and ``continued`` when it resumed an unfinished
    earlier run; ``summary.md`` says which in its "origin" column.
    """
    from deepnoma.training.run_dir import RunDir

    rows = []
    for num, job in enumerate(jobs):
        job_dir = RunDir(folder / str(num))
        outcome = job_dir.read_outcome()
        if "runs" in outcome:  # stacked seeds: one row per run
            runs = [RunDir(r) for r in outcome["runs"]]
        elif "run" in outcome:
            runs = [RunDir(outcome["run"])]
        else:
            runs = [RunDir(p) for p in job.run_folders(job_dir.path)]
        # The job's own record of its overrides (the launcher numbered it), else the expansion.
        recorded = [o for o in outcome.get("overrides", job.overrides) if not o.startswith("runs=")]
        for run in runs:
            origin = _origin(outcome, run, job_dir)
            row: dict[str, Any] = {
                "job": num,
                "overrides": " ".join(recorded),
                "run": str(run.path.resolve()),
                "reused": origin == "reused",
                "continued": origin == "continued",
            }
            if run.is_finished():
                try:
                    m = run.read_metrics()
                    row.update(
                        status="finished",
                        agent=m["agent"],
                        seed=m["seed"],
                        env_steps=m["env_steps"],
                        wall_time_s=m["wall_time_s"],
                    )
                    # A control run's test score, or a prediction run's exact value error.
                    if "test_steady_sum_rate" in m:
                        row["test_steady_sum_rate"] = m["test_steady_sum_rate"]
                    if "value_error" in m.get("objectives", {}):
                        row["value_error"] = m["objectives"]["value_error"]
                except UserError as err:
                    row.update(status="damaged", error=str(err))
            else:
                status = outcome.get("status", "unfinished")
                if status in ("running", "reused", "continued"):
                    status = "unfinished"
                row.update(status=status, error=outcome.get("error", ""))
            rows.append(row)
    folder.mkdir(parents=True, exist_ok=True)
    (folder / SUMMARY).write_text(json.dumps(rows, indent=1))
    lines = [
        "| job | overrides | status | origin | steady sum-rate | env steps | train time (s) | run |"
    ]
    if any("value_error" in r for r in rows):  # prediction runs: their VE in that column
        lines[0] = lines[0].replace("steady sum-rate", "steady sum-rate or VE")
    lines.append("|---|---|---|---|---:|---:|---:|---|")
    for r in rows:
        rate = f"{r['test_steady_sum_rate']:.3f}" if "test_steady_sum_rate" in r else "-"
        if "value_error" in r:
            rate = f"VE {r['value_error']:.4g}"
        steps = f"{r['env_steps']:,}" if "env_steps" in r else "-"
        wall = f"{r['wall_time_s']:.1f}" if "wall_time_s" in r else "-"
        origin = "reused" if r["reused"] else "continued" if r["continued"] else "trained"
        cells = [str(r["job"]), r["overrides"], r["status"], origin, rate, steps, wall, r["run"]]
        lines.append("| " + " | ".join(cells) + " |")
    lines += [
        "",
        "origin: trained (by this sweep), reused (a finished earlier run found by reuse=true, "
        "reported as it is) or continued (an unfinished earlier run, resumed to its budget).",
    ]
    (folder / "summary.md").write_text("\n".join(lines) + "\n")
    return rows


class _Progress:
    """A sweep's overall progress: env steps over all jobs, runs done, and each job's events.

    Reads only what the jobs write anyway (their ``progress.json``, newest checkpoint's step,
    ``metrics.json`` and ``outcome.json``), so it works with every launcher whose jobs share
    the file system. A line per job event (its run folder once it runs, its result, a
    reuse, a failure) is written above the bar, which the jobs themselves leave alone (they
    print nothing there): on a terminal a live bar, elsewhere plain lines
    (``deepnoma.progress``).
    """

    def __init__(self, folder: Path, jobs: list[Job], every: float = 1.0, file: Any = None) -> None:
        self.folder, self.jobs, self.every, self.file = folder, jobs, every, file
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._watch, daemon=True)
        self._said: dict[int, str] = {}

    def start(self) -> None:
        """Start watching in a background thread."""
        self._thread.start()

    def stop(self) -> None:
        """Stop watching (after a last look) and close the bar."""
        self._stop.set()
        self._thread.join(timeout=5)

    def _job_state(self, num: int, job: Job) -> tuple[int, str, str]:
        """(env steps done, state, what to say about it) of job ``num``.

        The state is ``waiting``, ``running``, ``done``, ``failed`` or ``preempted``.
        """
        from deepnoma.training.run_dir import RunDir

        job_dir = RunDir(self.folder / str(num))
        outcome = job_dir.read_outcome() if job_dir.path.is_dir() else {}
        label = f"job {num} ({' '.join(job.overrides) or 'defaults'})"
        status = outcome.get("status")
        if status == "failed":
            first = str(outcome.get("error", "")).strip().splitlines()[:1]
            return job.frames, "failed", f"{label}: failed: {first[0] if first else '?'}"
        if status == "preempted":  # stopped by a signal; the same sweep again continues it
            return 0, "preempted", f"{label}: preempted"
        paths = [outcome["run"]] if "run" in outcome else job.run_folders(job_dir.path)
        if "runs" in outcome:
            paths = outcome["runs"]
        runs = [RunDir(p) for p in paths]
        finished = (status == "finished" and "runs" in outcome) or all(
            run.is_finished() for run in runs
        )
        if finished:
            rates = []
            for run in runs:
                try:
                    rates.append(f"{run.read_metrics()['test_steady_sum_rate']:.3f}")
                except (UserError, KeyError, TypeError):
                    rates.append("?")
            how = "reused" if status == "reused" else "finished"
            where = ", ".join(str(r.path) for r in runs)
            return (
                job.frames,
                "done",
                f"{label}: {how}, steady sum-rate {', '.join(rates)}: {where}",
            )
        frames = 0
        for run in runs:
            newest = run.checkpoints()
            saved = int(newest[0].stem.removeprefix("step_")) if newest else 0
            frames += max(saved, run.read_progress())
        if status is None and frames == 0:
            return 0, "waiting", ""
        where = ", ".join(str(r.path) for r in runs)
        how = "continues the earlier run" if status == "continued" else "runs in"
        return frames, "running", f"{label}: {how} {where}"

    def _look(self, bar: Any) -> tuple[int, int]:
        """Env steps done and jobs finished; writes each job's new events above ``bar``."""
        frames = finished = 0
        for num, job in enumerate(self.jobs):
            done, state, line = self._job_state(num, job)
            frames += done
            finished += state in ("done", "failed")
            if state != "waiting" and self._said.get(num) != state:
                self._said[num] = state
                bar.write(line)
        return frames, finished

    def _watch(self) -> None:
        from deepnoma.progress import progress_bar

        total = sum(j.frames for j in self.jobs)
        with progress_bar(total, "sweep", file=self.file) as bar:
            while True:
                stopping = self._stop.wait(self.every)
                try:
                    frames, finished = self._look(bar)
                except OSError:
                    continue
                bar.n = min(frames, total)
                bar.set_postfix_str(f"runs {finished}/{len(self.jobs)}")
                bar.refresh()
                if stopping:
                    return
