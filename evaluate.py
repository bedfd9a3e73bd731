"""Compare trained runs and the baselines on the paper's test scenario.

Usage:
    python evaluate.py RUN_DIR [RUN_DIR ...] [out=PATH] [eval.key=value ...]

Each RUN_DIR is a run folder written by train.py, or any folder above run folders (for example
runs/paper_2uav), which is searched for finished runs. All runs must be of one scenario.

Every learner's greedy policy and every baseline (optimization, eq. 14; oracle_static, the best
fixed placement; oracle_vi, the optimal joint policy where it is small enough to solve) runs
the test: UAVs start at scenario.test_start and fly eval.slots slots (40 on paper_2uav, 80 on
n4_uav) on the same user draws (common random numbers). Writes into out (default
runs/<scenario>/report/<time>):
    table.md, table.csv    method, final cells (paper state numbers), steady-state sum-rate
                           (mean of the last eval.steady_slots slots, expected; mean and
                           95% CI over seeds), success over seeds, gaps to oracle_static
                           and oracle_vi, value lost against V*, share of optimal actions,
                           training wall time, env steps
    results.json           the same rows plus per-slot expected sum-rates and trajectories
    fig1..fig6 *.png       the paper's figures: trajectories (1, 4), cumulative reward per
                           episode (2, 5), sum-rate per slot (3, 6), and learning curves
    tb/                    the figures and the table as TensorBoard images and text

Options (key=value): out=PATH; eval.draws=N (user-draw realizations, default the runs'),
eval.slots=N, eval.steady_slots=N, eval.seed=N.
"""

from __future__ import annotations

from datetime import datetime
from pathlib import Path

from deepnoma.cli import CliError, main_guard, split_args
from deepnoma.config import ConfigError, EvalConfig
from deepnoma.evaluation.report import evaluate_runs, load_run, write_report


def find_runs(paths: list[str]) -> list[Path]:
    """Run folders named directly, or found (``metrics.json``) under the given folders."""
    runs: list[Path] = []
    for p in map(Path, paths):
        if (p / "config.yaml").is_file():
            runs.append(p)
        elif p.is_dir():
            found = sorted(m.parent for m in p.rglob("metrics.json"))
            if not found:
                raise ConfigError(f"no finished runs under {p}")
            runs.extend(found)
        else:
            raise ConfigError(f"{p} is not a run folder or a folder of runs")
    return runs


def main(argv: list[str]) -> int:
    """Evaluate, write the report, print the table."""
    selected, overrides, positional = split_args(argv, ("out",))
    if not positional:
        raise CliError("give run folders: python evaluate.py runs/paper_2uav (see --help)")
    eval_overrides = {}
    for item in overrides:
        key, _, value = item.partition("=")
        if not key.startswith("eval.") or key.count(".") != 1:
            raise CliError(f"unknown argument {key!r}: evaluate.py takes out= and eval.KEY=VALUE")
        eval_overrides[key.split(".", 1)[1]] = value
    runs = find_runs(positional)
    base = load_run(runs[0]).cfg.eval.model_dump()
    try:
        eval_cfg = EvalConfig.model_validate(
            {**base, **{k: int(v) for k, v in eval_overrides.items()}}
        )
    except ValueError as err:
        raise ConfigError(f"bad eval.* option: {err}") from None
    report = evaluate_runs(runs, eval_cfg)
    out = selected.get("out") or (
        Path("runs") / report.scenario.name / "report" / datetime.now().strftime("%Y%m%d-%H%M%S")
    )
    files = write_report(report, out)
    print(Path(files["table.md"]).read_text())
    print(f"report written to {out}")
    return 0


if __name__ == "__main__":
    main_guard(main, __doc__)
