"""Train a deepnoma learner.

Usage:
    python train.py [config=PRESET] [agent=NAME] [seed=N] [key.sub=value ...] [run_dir=PATH]
    python train.py resume=RUN_DIR [train.total_frames=N ...]

Arguments (all key=value, Hydra style):
    config=PRESET     a preset in configs/ (default: paper_2uav, the paper's scenario)
    agent=NAME        central_q | decentral_q | independent_q | linear_sarsa | dqn | idqn |
                      vdn | qmix (default: the preset's)
    seed=N            seed of every random stream of the run (default 0)
    key.sub=value     any config key, e.g. agents.central_q.alpha=0.2 train.envs=512
                      scenario.hover=true train.total_frames=2e7 runtime.threads=1
    run_dir=PATH      write the run here (default runs/<scenario>/<agent>/<time>_s<seed>)
    resume=RUN_DIR    continue a killed or finished run from its last checkpoint; only
                      budgets (train.total_frames), logging and runtime keys may change

A run folder holds config.yaml, tb/ (TensorBoard: tensorboard --logdir runs), checkpoint.pt,
tables.pt, curves.npz and metrics.json. Bad keys or values exit with status 2 and a message
naming the key, the value and the fix.
"""

from __future__ import annotations

import json

from deepnoma.cli import CliError, main_guard, split_args
from deepnoma.config import DEFAULT_PRESET, ConfigError, apply_overrides, load_config
from deepnoma.runtime import resolve_device
from deepnoma.training.trainer import Trainer, new_run_dir, read_run_config

_RESUMABLE = (
    "train.total_frames",
    "train.log_every",
    "train.eval_every",
    "train.checkpoint_every",
    "train.progress",
    "runtime.",
)


def main(argv: list[str]) -> int:
    """Parse ``argv``, train, print the final metrics."""
    selected, overrides, positional = split_args(argv, ("config", "resume", "run_dir"))
    if positional:
        raise CliError(
            f"unexpected argument {positional[0]!r}: arguments are key=value "
            "(see python train.py --help)"
        )
    if "resume" in selected:
        if "config" in selected or "run_dir" in selected:
            raise CliError("resume= takes the run's own config and folder; drop config=/run_dir=")
        bad = [o for o in overrides if not o.startswith(_RESUMABLE)]
        if bad:
            raise CliError(
                f"cannot change {bad[0].split('=')[0]} when resuming; only "
                f"{', '.join(_RESUMABLE)} may change"
            )
        run_dir = selected["resume"]
        base = read_run_config(run_dir).model_dump()
        cfg = apply_overrides(base, overrides, source=f"{run_dir}/config.yaml")
        metrics = Trainer(cfg, run_dir).run(resume=True)
    else:
        cfg = load_config(selected.get("config", DEFAULT_PRESET), overrides)
        problems = cfg.trainability_problems()
        if problems:
            raise ConfigError("cannot train this config:\n  " + "\n  ".join(problems))
        resolve_device(cfg.runtime.device)  # a bad device fails before a run folder exists
        run_dir = selected.get("run_dir") or new_run_dir(cfg)
        print(f"run folder: {run_dir}")
        metrics = Trainer(cfg, run_dir).run()
    print(json.dumps(metrics, indent=2))
    return 0


if __name__ == "__main__":
    main_guard(main, __doc__)
