"""Train a deepnoma learner.

Usage:
    python train.py [config=PRESET] [agent=NAME] [seed=N] [key.sub=value ...] [run_dir=PATH]
    python train.py resume=RUN_DIR [train.total_frames=N ...]
    python train.py -m [hydra/launcher=NAME] agent=A,B 'seed=range(5)' [key.sub=v1,v2 ...]
    python train.py [config=PRESET] [key.sub=value ...] --cfg job|hydra|all
    eval "$(python train.py --shell-completion bash)"    (tab completion in this shell)

Arguments (all key=value, Hydra style; the options below go anywhere on the line):
    config=PRESET     a preset name (default: paper_2uav, the paper's scenario), or the path
                      of your own YAML file
    agent=NAME        a registered learner: {learners} (default: the preset's)
    seed=N            seed of every random stream of the run (default 0)
    key.sub=value     any config key, e.g. agents.central_q.alpha=0.2 train.envs=512
                      scenario.hover=true train.total_frames=2e7 runtime.threads=1
                      (+key=value and ++key=value set it too: every key exists)
    logger=NAME       tensorboard (default) | csv (one table per run: csv/scalars.csv) |
                      wandb | mlflow (offline by default; wandb and mlflow must be
                      installed); logger.KEY=VALUE for its options
    run_dir=PATH      write the run here, a new or empty folder (default
                      runs/<scenario>/<agent>/<time>_s<seed>); an existing run is refused;
                      hydra.run.dir=PATH is the same
    reuse=true        report a finished run of the same config found under runs/ instead
                      of training (an unfinished one is resumed)
    resume=RUN_DIR    continue a killed, preempted or finished run from its newest loadable
                      checkpoint (from step 0 if it stopped before its first); only budgets
                      (train.total_frames, never below what is done), logging, checkpoint and
                      runtime keys may change
    train.seeds=K     train seeds seed..seed+K-1 in this one process, their env copies stepped
                      as one batch (any train.env_seeding); one run folder per seed
                      (<run_dir>/s<seed> with run_dir=, <job>/s<seed> in a sweep), each
                      exactly the run that seed trains alone; reuse=true continues or reports
    train.fuse_networks=true
                      with train.seeds=K and a deep learner: its K networks as one vmapped
                      ensemble, faster, each seed equal to its run alone within rounding only
    runtime.compile=true
                      the env's per-slot physics through torch.compile (opt-in; slower than
                      eager on small CPUs, meant for GPUs; rewards equal within rounding)
Each key may be given once: a repeated key (seed=0 seed=1, like config=a config=b) is refused,
naming the key and both values.

Options (Hydra's, before, between or after the arguments):
    -h, --help        this text;  --version: deepnoma's version
    -m, --multirun    a sweep (below)
    -c, --cfg job|hydra|all
                      print, and train nothing: job, the resolved config the run would train
                      (every key; with -m every job's); hydra, Hydra's side (its launcher and
                      sweep settings; hydra.run.dir is the run folder); all, both.
                      -p/--package KEY prints one section, --resolve resolves Hydra's
    -i, --info [all|config|defaults|defaults-tree|plugins|searchpath]
                      Hydra's information on its config: search path, plugins, defaults
    --hydra-help      Hydra's own help;  -cn/--config-name PRESET is config=PRESET
    --shell-completion bash
                      print a bash script that completes presets, learners, launchers, every
                      config key and the values of keys with fixed choices, for train.py,
                      evaluate.py and reproduce.py (print it again after adding a plugin)

Learners and their keys (agents.NAME.KEY=VALUE; --cfg job agent=NAME shows their values):
{learner_keys}

Presets: {presets} (the YAML files of configs/, or of $DEEPNOMA_CONFIG_DIR when set).

Sweeps (-m/--multirun, Hydra): a comma list or range() in any override gives one job per
combination; every job's config is validated first. Launchers (hydra/launcher=...): joblib
(default; runtime.jobs jobs at once, default the core count), submitit_local, submitit_slurm,
slurm (an example SLURM config), ray (pip install 'deepnoma[ray]'); hydra.launcher.KEY=VALUE
sets a launcher option, hydra.sweep.dir=PATH the sweep folder (default runs/multirun/<time>).
Each job trains into <sweep folder>/<job number>; summary.json and summary.md list them (a
run reused or continued by reuse=true is marked so), and python evaluate.py <sweep folder>
compares them. stack_seeds=true makes a swept list of consecutive seeds (seed=range(5)) one
stacked job (seed=0 train.seeds=5) per combination of the other keys: the same runs, fewer
processes. A single run ignores the launcher and sweep keys (with a note), as Hydra does.

Progress: a bar on a terminal; when the output is a file or a pipe, a plain line every 30 s
and at the end. A sweep shows one bar for all its jobs, with a line per job above it.

A run folder holds config.yaml, provenance.json, checkpoints/ (the train.keep_checkpoints
newest), tb/ (TensorBoard: tensorboard --logdir runs; csv/, wandb/ or mlflow/ with another
logger), and at the end tables.pt, curves.npz
and metrics.json. Bad keys, values or files exit with status 2 and a message naming the key or
file, the value and the fix, before a run folder is created. A non-finite loss, reward or
parameter stops the run at its last good checkpoint (status 2). SIGTERM, SIGUSR1, SIGUSR2 or
Ctrl-C write a checkpoint at the end of the current batch and exit with 128 + the signal number;
resume= continues the run. More in docs/cli.md.
"""

from __future__ import annotations

import json
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

from pydantic import BaseModel

from deepnoma.cli import (
    COMMON_FLAGS,
    CliError,
    Flag,
    check_paths_given,
    fill_help,
    main_guard,
    parse_bool,
    parse_flags,
    split_args,
)
from deepnoma.config.presets import DEFAULT_PRESET, available_presets

if TYPE_CHECKING:
    from deepnoma.config import Config

# Only what --help needs is imported above (no torch): the rest when main() runs.

__all__ = ["FLAGS", "INFO", "cli", "learner_keys_text", "main", "usage"]

INFO = ("all", "config", "defaults", "defaults-tree", "plugins", "searchpath")
FLAGS: tuple[Flag, ...] = (
    *COMMON_FLAGS,
    Flag(("--multirun", "-m")),
    Flag(("--run", "-r")),
    Flag(("--cfg", "-c"), "value", ("job", "hydra", "all")),
    Flag(("--package", "-p"), "value", metavar="KEY"),
    Flag(("--resolve",)),
    Flag(("--info", "-i"), "optional", INFO),
    Flag(("--hydra-help",)),
    Flag(("--config-name", "-cn"), "value", metavar="PRESET"),
    Flag(("--shell-completion", "-sc"), "value", metavar="bash"),
    Flag(
        ("--config-path", "-cp"),
        "value",
        refused="give config=PATH/NAME.yaml (a YAML file of your own), or "
        "DEEPNOMA_CONFIG_DIR=FOLDER for a folder of presets",
    ),
    Flag(
        ("--config-dir", "-cd"),
        "value",
        refused="set DEEPNOMA_CONFIG_DIR=FOLDER (a folder of presets), or give "
        "config=PATH/NAME.yaml",
    ),
    Flag(
        ("--experimental-rerun",),
        "value",
        refused="continue a run with resume=RUN_DIR (its config.yaml and checkpoints)",
    ),
)
"""The options of ``train.py``: Hydra's, anywhere on the line (see ``docs/cli.md``)."""

_SELECTORS = ("config", "resume", "run_dir", "reuse")
_RESUMABLE = (
    "train.total_frames",
    "train.log_every",
    "train.eval_every",
    "train.checkpoint_every",
    "train.keep_checkpoints",
    "train.progress",
    "runtime.",
    "debug.",
    "logger.",
    "logger=",
)


def main(argv: list[str]) -> int:
    """Parse ``argv``, train (one run, or a sweep with ``-m``), print the final metrics."""
    flags, args = parse_flags(argv, FLAGS, "train.py")
    if "--shell-completion" in flags:
        return _shell_completion(flags["--shell-completion"] or "", args)
    _check_flags(flags)
    if "--config-name" in flags:
        if any(a.partition("=")[0].lstrip("+") == "config" for a in args):
            raise CliError("--config-name and config= both choose the preset: give one of them")
        args = [f"config={flags['--config-name']}", *args]
    from deepnoma.sweep import split_hydra_args

    hydra_args, args = split_hydra_args(args)
    if "--hydra-help" in flags:
        return _hydra_show(["--hydra-help"], hydra_args, [])
    if "--info" in flags:
        return _hydra_show(["--info", flags["--info"] or "all"], hydra_args, args)
    if "--multirun" in flags:
        if flags.get("--cfg"):
            return _show_sweep_cfg(flags, hydra_args, args)
        from deepnoma.sweep import run_sweep

        return run_sweep([*hydra_args, *args])
    return _single(flags, hydra_args, args, argv)


def _check_flags(flags: dict[str, str | None]) -> None:
    """Refuse the combinations of options Hydra refuses too."""
    if "--run" in flags and "--multirun" in flags:
        raise CliError("--run and -m/--multirun: give one (a single run is the default)")
    if flags.get("--cfg") and "--info" in flags:
        raise CliError("--cfg and --info: give one of them")
    for name in ("--resolve", "--package"):
        if name in flags and not flags.get("--cfg"):
            raise CliError(f"{name} goes with --cfg job|hydra|all (what to print)")


def _shell_completion(shell: str, args: list[str]) -> int:
    from deepnoma.completion import shell_completion

    # Hydra writes -sc install=bash; deepnoma --shell-completion bash. Both work.
    print(shell_completion([shell.removeprefix("install="), *args]), end="")
    return 0


def _hydra_show(what: list[str], hydra_args: list[str], ours: list[str]) -> int:
    """Hydra's own ``--info``/``--cfg hydra``/``--hydra-help`` output for this command line."""
    from deepnoma.sweep import check_hydra_overrides, hydra_main

    check_hydra_overrides(hydra_args)  # a bad override exits 2 with Hydra's message
    hydra_main([*what, *hydra_args, *(f"++{o}" for o in ours)])
    return 0


def _single(
    flags: dict[str, str | None], hydra_args: list[str], args: list[str], argv: list[str]
) -> int:
    """One run (or one stack of seeds): train, reuse, resume, or print its config."""
    from deepnoma.sweep import single_run_hydra

    run_dir, notes = single_run_hydra(hydra_args)
    if run_dir is not None:
        args = [*args, f"run_dir={run_dir}"]
    print_cfg = flags.get("--cfg")
    selected, overrides, positional = split_args(args, _SELECTORS)
    check_paths_given(
        selected,
        {
            "run_dir": "give the run's folder, or leave run_dir= out for a new one under runs/",
            "resume": "give the folder of the run to continue",
        },
    )
    if positional:
        raise CliError(
            f"unexpected argument {positional[0]!r}: arguments are key=value "
            "(see python train.py --help)"
        )
    reuse = parse_bool("reuse", selected.get("reuse", "false"))  # checked under --cfg job too
    from deepnoma.agents import trainability_problems
    from deepnoma.config import ConfigError, apply_overrides, check_learner_overrides, load_config
    from deepnoma.runtime import resolve_device
    from deepnoma.training.run_dir import RunDir

    if "resume" in selected:
        if "config" in selected or "run_dir" in selected:
            raise CliError("resume= takes the run's own config and folder; drop config=/run_dir=")
        bad = [o for o in overrides if not o.startswith(_RESUMABLE)]
        if bad:
            raise CliError(
                f"cannot change {bad[0].split('=')[0]} when resuming; only "
                f"{', '.join(_RESUMABLE)} may change"
            )
        if print_cfg:
            saved = RunDir(selected["resume"]).read_config()
            cfg = apply_overrides(saved.model_dump(), overrides, source=selected["resume"])
            return _print_cfg(flags, cfg, hydra_args, args, Path(selected["resume"]))
        for note in notes:
            print(note, file=sys.stderr)
        run = RunDir.open(selected["resume"])
        try:
            base = run.read_config().model_dump()
            cfg = apply_overrides(base, overrides, source=str(run.config_path))
            resolve_device(cfg.runtime.device)
            from deepnoma.training.trainer import Trainer

            trainer = Trainer(cfg, run, argv=argv)
        except BaseException:
            run.release()
            raise
        metrics = trainer.run(resume=True)
    else:
        cfg = load_config(selected.get("config", DEFAULT_PRESET), overrides)
        check_learner_overrides([cfg.agent], overrides)
        if print_cfg:
            folder = selected.get("run_dir")
            return _print_cfg(flags, cfg, hydra_args, args, Path(folder) if folder else None)
        for note in notes:
            print(note, file=sys.stderr)
        problems = trainability_problems(cfg)
        if problems:
            raise ConfigError("cannot train this config:\n  " + "\n  ".join(problems))
        resolve_device(cfg.runtime.device)  # a bad device fails before a run folder exists
        if cfg.train.seeds > 1:
            from deepnoma.training.stacked import train_stacked

            stacked = train_stacked(cfg, selected.get("run_dir"), reuse, argv)
            print(json.dumps([metrics for _, metrics in stacked], indent=2))
            return 0
        from deepnoma.training.trainer import Trainer

        found = RunDir.find(cfg, Path("runs")) if reuse else None
        intact = found is not None and found.is_finished() and _intact(found)
        if found is not None and intact:
            print(f"reusing the finished run {found.path}")
            metrics = found.read_metrics()
        elif found is not None:  # unfinished, or its results damaged: resume rebuilds them
            metrics = Trainer(cfg, found.path, argv=argv).run(resume=True)
        else:
            metrics = Trainer(cfg, selected.get("run_dir"), argv=argv).run()
    print(json.dumps(metrics, indent=2))
    return 0


def _intact(run: Any) -> bool:
    """Whether a finished run's metrics and final checkpoint agree and load (else: say why)."""
    from deepnoma.errors import UserError

    try:
        run.read_final()
    except UserError as err:
        print(f"note: the finished run {run.path} cannot be reused as it is ({err}); resuming it")
        return False
    return True


def _print_cfg(
    flags: dict[str, str | None],
    cfg: Config,
    hydra_args: list[str],
    args: list[str],
    folder: Path | None,
) -> int:
    """``--cfg job|hydra|all``: deepnoma's resolved config, Hydra's side, or both.

    ``job`` is the config the run trains (every key, resolved; ``--package KEY`` prints one
    section); ``hydra`` is Hydra's own output for the same line, its ``hydra.run.dir`` the
    run's folder (``run_dir=``, ``resume=``, or where a run started now would go).
    """
    from deepnoma.training.run_dir import RunDir

    kind, package = flags["--cfg"], flags.get("--package")
    hydra_package = package is not None and (package == "hydra" or package.startswith("hydra."))
    if kind in ("job", "all") and not hydra_package:
        print(_job_yaml(cfg, package), end="")
    if kind == "hydra" or (kind == "all" and (package is None or hydra_package)):
        where = folder if folder is not None else RunDir.default_path(cfg)
        what = ["--cfg", "hydra"]
        if package is not None:
            what += ["--package", package]
        if "--resolve" in flags:
            what.append("--resolve")
        _hydra_show(what, [*hydra_args, f"hydra.run.dir={where}"], args)
    return 0


def _job_yaml(cfg: Config, package: str | None) -> str:
    """The resolved config as YAML (``run_config_yaml``), or its section ``package``."""
    from deepnoma.training.run_dir import run_config_yaml

    text = run_config_yaml(cfg)
    if package is None or package == "_global_":
        return text
    import yaml

    node = yaml.safe_load(text)
    for part in package.split("."):
        if not isinstance(node, dict) or part not in node:
            raise CliError(
                f"--package {package}: the config has no {part!r} there; give a section such "
                "as train, agents.central_q or scenario.channel"
            )
        node = node[part]
    body = yaml.safe_dump(node, sort_keys=False) if isinstance(node, dict) else f"{node}\n"
    return f"# @package {package}\n{body}"


def _show_sweep_cfg(flags: dict[str, str | None], hydra_args: list[str], args: list[str]) -> int:
    """``-m --cfg job``: every job's resolved config, each under a ``# job N`` line."""
    if flags["--cfg"] != "job":
        # Hydra's side of a sweep is the same for every job: as without -m.
        return _hydra_show(["--cfg", str(flags["--cfg"])], hydra_args, args)
    from deepnoma.sweep import sweep_jobs

    _, jobs = sweep_jobs([a for a in args if a.partition("=")[0] not in ("reuse", "runs")])
    for num, job in enumerate(jobs):
        print(f"# job {num}: {' '.join(job.overrides) or '(defaults)'}")
        print(_job_yaml(job.cfg, flags.get("--package")), end="")
    return 0


def usage() -> str:
    """The ``--help`` text: this module's docstring with the registered learners and presets.

    Read without importing torch: the learners' names and keys come from their config
    sections (``deepnoma.config.learners``, and the plugins' registered ones).
    """
    import importlib

    from deepnoma.config.sections import agent_names, agent_sections

    importlib.import_module("deepnoma.config.learners")  # registers the built-in sections
    return fill_help(
        __doc__ or "",
        learners=" | ".join(agent_names()),
        presets=", ".join(available_presets()),
        learner_keys=learner_keys_text(agent_sections()),
    )


def learner_keys_text(sections: Mapping[str, type[BaseModel]]) -> str:
    """The learners grouped by the config class they share, each group with its keys.

    A learner whose class extends another's (``DqnConfig`` extends ``DeepQConfig``) is in
    that class's group, its extra keys named after the shared ones.
    """
    from deepnoma.completion import model_keys

    def root(cls: type[BaseModel]) -> type[BaseModel]:
        base = cls.__bases__[0]
        while issubclass(base, BaseModel) and base.model_fields:
            cls, base = base, base.__bases__[0]
        return cls

    groups: dict[type[BaseModel], list[tuple[str, type[BaseModel]]]] = {}
    for name, cls in sections.items():
        groups.setdefault(root(cls), []).append((name, cls))
    lines = []
    for shared, members in groups.items():
        keys = model_keys(shared)
        lines += [f"    {', '.join(n for n, _ in members)}", f"        {' '.join(keys)}"]
        extras = []
        for name, cls in members:
            own = [k for k in model_keys(cls) if k not in keys]
            if own:
                extras.append(f"{name} also: {' '.join(own)}")
        if extras:
            lines.append(f"        {'; '.join(extras)}")
    return "\n".join(lines)


def cli() -> None:
    """Entry point of ``deepnoma-train``: run on ``sys.argv``, exit with its status."""
    main_guard(main, usage)


if __name__ == "__main__":
    cli()
