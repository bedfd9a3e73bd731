"""Train a deepnoma learner.

Usage:
    python train.py [config=PRESET] [agent=NAME] [seed=N] [key.sub=value ...] [run_dir=PATH]
    python train.py resume=RUN_DIR [train.total_frames=N ...]
    python train.py -m [hydra/launcher=NAME] agent=A,B 'seed=range(5)' [key.sub=v1,v2 ...]
    python train.py --cfg job [config=PRESET] [agent=NAME] [key.sub=value ...]
    eval "$(python train.py --shell-completion bash)"    (tab completion in this shell)

Arguments (all key=value, Hydra style):
    config=PRESET     a preset name (default: paper_2uav, the paper's scenario), or the path
                      of your own YAML file
    agent=NAME        a registered learner: {learners} (default: the preset's)
    seed=N            seed of every random stream of the run (default 0)
    key.sub=value     any config key, e.g. agents.central_q.alpha=0.2 train.envs=512
                      scenario.hover=true train.total_frames=2e7 runtime.threads=1
    logger=NAME       tensorboard (default) | csv | wandb | mlflow (offline by default;
                      wandb and mlflow must be installed); logger.KEY=VALUE for its options
    run_dir=PATH      write the run here, a new or empty folder (default
                      runs/<scenario>/<agent>/<time>_s<seed>); an existing run is refused
    reuse=true        report a finished run of the same config found under runs/ instead
                      of training (an unfinished one is resumed)
    resume=RUN_DIR    continue a killed, preempted or finished run from its newest loadable
                      checkpoint (from step 0 if it stopped before its first); only budgets
                      (train.total_frames, never below what is done), logging, checkpoint and
                      runtime keys may change
Each key may be given once: a repeated key (seed=0 seed=1, like config=a config=b) is refused,
naming the key and both values.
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

Presets: {presets} (the YAML files of configs/, or of $DEEPNOMA_CONFIG_DIR when set).

Sweeps (-m/--multirun, Hydra): a comma list or range() in any override gives one job per
combination; every job's config is validated first. Launchers (hydra/launcher=...): joblib
(default; runtime.jobs jobs at once, default the core count), submitit_local, submitit_slurm,
slurm (an example SLURM config), ray (pip install 'deepnoma[ray]'); hydra.launcher.KEY=VALUE
sets a launcher option, hydra.sweep.dir=PATH the sweep folder (default runs/multirun/<time>).
Each job trains into <sweep folder>/<job number>; summary.json and summary.md list them, and
python evaluate.py <sweep folder> compares them. stack_seeds=true makes a swept list of
consecutive seeds (seed=range(5)) one stacked job (seed=0 train.seeds=5) per combination of
the other keys: the same runs, fewer processes. --cfg job prints the resolved config.
--shell-completion bash prints a bash script that completes presets, learners, launchers and
every config key (print it again after adding a plugin).

A run folder holds config.yaml, provenance.json, checkpoints/ (the train.keep_checkpoints
newest), tb/ (TensorBoard: tensorboard --logdir runs; csv/, wandb/ or mlflow/ with another
logger), and at the end tables.pt, curves.npz
and metrics.json. Bad keys, values or files exit with status 2 and a message naming the key or
file, the value and the fix, before a run folder is created. A non-finite loss, reward or
parameter stops the run at its last good checkpoint (status 2). SIGTERM, SIGUSR1, SIGUSR2 or
Ctrl-C write a checkpoint at the end of the current batch and exit with 128 + the signal number;
resume= continues the run.
"""

from __future__ import annotations

import json
from pathlib import Path

from deepnoma.agents import AGENTS, trainability_problems
from deepnoma.cli import CliError, check_paths_given, fill_help, main_guard, parse_bool, split_args
from deepnoma.completion import shell_completion
from deepnoma.config import (
    DEFAULT_PRESET,
    ConfigError,
    apply_overrides,
    available_presets,
    check_learner_overrides,
    load_config,
)
from deepnoma.errors import UserError
from deepnoma.runtime import resolve_device
from deepnoma.sweep import is_multirun, run_sweep
from deepnoma.training.run_dir import RunDir, run_config_yaml
from deepnoma.training.stacked import train_stacked
from deepnoma.training.trainer import Trainer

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
    if argv[:1] == ["--shell-completion"]:
        print(shell_completion(argv[1:]), end="")
        return 0
    if is_multirun(argv):
        return run_sweep(argv)
    print_cfg = False
    if argv[:2] in (["--cfg", "job"], ["-c", "job"]):
        print_cfg, argv = True, argv[2:]
    selected, overrides, positional = split_args(argv, ("config", "resume", "run_dir", "reuse"))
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
    if "resume" in selected:
        if "config" in selected or "run_dir" in selected:
            raise CliError("resume= takes the run's own config and folder; drop config=/run_dir=")
        bad = [o for o in overrides if not o.startswith(_RESUMABLE)]
        if bad:
            raise CliError(
                f"cannot change {bad[0].split('=')[0]} when resuming; only "
                f"{', '.join(_RESUMABLE)} may change"
            )
        run = RunDir.open(selected["resume"])
        try:
            base = run.read_config().model_dump()
            cfg = apply_overrides(base, overrides, source=str(run.config_path))
            resolve_device(cfg.runtime.device)
            trainer = Trainer(cfg, run, argv=argv)
        except BaseException:
            run.release()
            raise
        metrics = trainer.run(resume=True)
    else:
        cfg = load_config(selected.get("config", DEFAULT_PRESET), overrides)
        check_learner_overrides([cfg.agent], overrides)
        if print_cfg:
            print(run_config_yaml(cfg), end="")
            return 0
        problems = trainability_problems(cfg)
        if problems:
            raise ConfigError("cannot train this config:\n  " + "\n  ".join(problems))
        resolve_device(cfg.runtime.device)  # a bad device fails before a run folder exists
        if cfg.train.seeds > 1:
            stacked = train_stacked(cfg, selected.get("run_dir"), reuse, argv)
            print(json.dumps([metrics for _, metrics in stacked], indent=2))
            return 0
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


def _intact(run: RunDir) -> bool:
    """Whether a finished run's metrics and final checkpoint agree and load (else: say why)."""
    try:
        run.read_final()
    except UserError as err:
        print(f"note: the finished run {run.path} cannot be reused as it is ({err}); resuming it")
        return False
    return True


def usage() -> str:
    """The ``--help`` text: this module's docstring with the registered learners and presets."""
    return fill_help(
        __doc__ or "", learners=" | ".join(AGENTS), presets=", ".join(available_presets())
    )


def cli() -> None:
    """Entry point of ``deepnoma-train``: run on ``sys.argv``, exit with its status."""
    main_guard(main, usage)


if __name__ == "__main__":
    cli()
