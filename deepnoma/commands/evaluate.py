"""Compare trained runs and the baselines on the paper's test scenario.

Usage:
    python evaluate.py RUN_DIR [RUN_DIR ...] [out=PATH] [formats=png] [animation=true]
                       [eval.key=value ...]

Each RUN_DIR is a run folder written by train.py, or any folder above run folders (for example
runs/paper_2uav), which is searched for finished runs. All runs must be of one scenario.
Prediction runs (gradient_mc, semi_gradient_td, n_step_td, lstd, off_policy_td,
off_policy_n_step_td, gtd2, tdc, emphatic_td) are reported by their exact value errors in a
table of their own, never mixed with the sum-rate table; beyond the exact joint MDP (n4_uav)
by a Monte Carlo estimate with its 95% interval, in a column of its own.

Every learner's greedy policy and every baseline (optimization, eq. 14; oracle_static, the best
fixed placement; oracle_vi, the optimal joint policy where it is small enough to solve) runs
the test: UAVs start at scenario.test_start and fly eval.slots slots (40 on paper_2uav, 80 on
n4_uav) on the same user draws (common random numbers). Writes into out (default
runs/<scenario>/report/<time>):
    report.md              everything below in one page, each figure with its caption
    table.md, table.csv    method, final cells (paper state numbers), steady-state sum-rate
                           (mean of the last eval.steady_slots slots, expected; mean and
                           95% t interval over seeds, n/a for one seed), success over seeds
                           (Wilson interval), gaps to oracle_static and oracle_vi, value lost
                           against V*, share of optimal actions, training wall time, env steps
    aggregate.md           the learners over seeds (Agarwal et al. 2021): IQM, median, mean
                           and optimality gap of the steady state normalized between the
                           random policy (0) and the best fixed placement (1), and the
                           probability of improvement of each pair, with 95% stratified
                           bootstrap intervals
    prediction.md, .csv    the prediction runs, one row per method: features, target,
                           seeds, the exact value error VE (mean and 95% t interval over
                           seeds), PBE, the VE of the best approximation, of the TD fixed
                           point and of the method's own fixed point, and its distance to it;
                           or "VE (Monte Carlo, 95% CI)" where VE is not exact
    results.json           all of it, plus per-slot expected sum-rates, trajectories, the
                           performance profiles and the figures' captions
    fig1..fig6 *.png       the paper's figures: trajectories (1, 4), cumulative reward per
                           episode (2, 5), sum-rate per slot with the steady state zoomed
                           (3, only with a central_q run; 6), learning curves, and the
                           aggregate metrics, performance profiles and probability of
                           improvement, and the prediction runs' value error while
                           training (one file per format of formats=: .png, .pdf, .svg;
                           eval.figure_width=single|double|INCHES sets their width, 8 pt text,
                           TrueType fonts in PDFs)
    animation_<method>.gif each learner's test episode (its best seed): the UAVs flying over
                           the demand map, one frame per slot, with trails, the slot and its
                           sum-rate, 800 px wide (and .mp4 beside it where ffmpeg is
                           installed)
    tb/                    the figures and the table as TensorBoard images and text, and the
                           animations as animated images (tensorboard --logdir OUT/tb)

Options (key=value; also -h/--help and --version):
    out=PATH               the report folder (the run folders are only read)
    formats=LIST           figure formats, comma-separated, from png, pdf, svg (default png;
                           e.g. formats=png,pdf,svg adds vector copies for papers)
    animation=BOOL         write the animations (true, the default, or false)
    eval.draws=N           user-draw realizations (default the runs'); also eval.slots=N,
                           eval.steady_slots=N, eval.seed=N
    eval.figure_width=W    single (an IEEE column, 3.5 in), double (the page, 7.16 in; the
                           default) or a width in inches from 2.5 to 20
"""

from __future__ import annotations

import os
from datetime import datetime
from pathlib import Path

from deepnoma.cli import (
    COMMON_FLAGS,
    CliError,
    check_paths_given,
    main_guard,
    parse_bool,
    parse_flags,
    split_args,
)

# Only what --help needs is imported above (no torch): the rest when main() runs.

__all__ = ["cli", "find_runs", "main"]


def find_runs(paths: list[str]) -> list[Path]:
    """Run folders named directly, a sweep's runs, or the finished runs under the given folders.

    A sweep folder (with ``summary.json``) gives the runs its jobs trained or reused, wherever
    they live; any other folder is searched for finished runs.
    """
    from deepnoma.sweep import SUMMARY, read_summary
    from deepnoma.training.run_dir import RunDir

    runs: list[Path] = []
    for path in map(Path, paths):
        if (path / SUMMARY).is_file():
            runs.extend(Path(r["run"]) for r in read_summary(path) if r["status"] == "finished")
        else:
            runs.extend(run.path for run in RunDir.discover([path]))
    return list(dict.fromkeys(runs))


def _check_out(out: Path) -> None:
    """Refuse an ``out=`` that cannot hold a report before any work is done.

    The folder (or the nearest folder above it that exists) must be a writable folder; a
    write that fails later all the same (a full disk) leaves nothing (``atomic_folder``).
    """
    if out.exists() and not out.is_dir():
        raise CliError(f"out={out} is a file: give a folder for the report (it is created)")
    for parent in (out, *out.parents):
        if parent.exists():
            if not parent.is_dir():
                raise CliError(f"out={out}: {parent} is a file, not a folder")
            if not os.access(parent, os.W_OK | os.X_OK):
                raise CliError(
                    f"out={out}: {parent} is not writable: give a folder you may write to"
                )
            break


def main(argv: list[str]) -> int:
    """Evaluate, write the report, print the table."""
    _, argv = parse_flags(argv, COMMON_FLAGS, "evaluate.py")
    selected, overrides, positional = split_args(argv, ("out", "formats", "animation"))
    check_paths_given(
        selected, {"out": "give the report's folder, or leave out= out for the default one"}
    )
    # Every argument is checked before any work, so a typo writes nothing. (figures imports
    # matplotlib: only here, as write_report does, so that --help and errors stay quick.)
    from deepnoma.evaluation.figures import parse_formats

    try:
        formats = parse_formats(selected.get("formats", "png"))
    except ValueError as err:
        raise CliError(str(err)) from None
    animation = parse_bool("animation", selected.get("animation", "true"))
    if not positional:
        raise CliError("give run folders: python evaluate.py runs/paper_2uav (see --help)")
    for item in overrides:
        key = item.partition("=")[0]
        if not key.startswith("eval."):
            raise CliError(
                f"unknown argument {key!r}: evaluate.py takes out=, formats=, animation= and "
                "eval.KEY=VALUE (a run folder whose name holds '=' is given as ./NAME)"
            )
    if "out" in selected:
        _check_out(Path(selected["out"]))
    from deepnoma.config import ConfigError, apply_overrides
    from deepnoma.evaluation.report import evaluate_runs, write_report
    from deepnoma.training.checkpoint import atomic_folder
    from deepnoma.training.run_dir import RunDir

    runs = find_runs(positional)
    first = RunDir(runs[0])
    # The run's own config with the eval.* overrides: the same validation and did-you-mean
    # messages as train.py.
    saved = first.read_config()
    eval_cfg = apply_overrides(saved.model_dump(), overrides, source="evaluate.py eval.*").eval
    problems = saved.model_copy(update={"eval": eval_cfg}).memory_problems(train=False)
    if problems:  # e.g. eval.draws=100000000: refused before anything is allocated
        raise ConfigError("cannot evaluate:\n  " + "\n  ".join(problems))
    if "out" in selected:
        out = Path(selected["out"])
    else:  # the runs are of one scenario (evaluate_runs checks): the first run's names it
        stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
        out = Path("runs") / saved.scenario.name / "report" / stamp
        _check_out(out)
    report = evaluate_runs(runs, eval_cfg)
    with atomic_folder(out) as folder:  # a report is written whole or not at all
        written = write_report(report, folder, formats=formats, animations=animation)
    files = {name: out / Path(path).relative_to(folder) for name, path in written.items()}
    for name in ("table.md", "aggregate.md", "prediction.md"):
        if name in files:
            print(Path(files[name]).read_text())
    print(f"report written to {out} (report.md: the tables and each figure with its caption)")
    return 0


def cli() -> None:
    """Entry point of ``deepnoma-evaluate``: run on ``sys.argv``, exit with its status."""
    main_guard(main, __doc__)


if __name__ == "__main__":
    cli()
