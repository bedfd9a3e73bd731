"""Reproduce the paper: train what is missing over several seeds per learner, then evaluate.

Usage:
    python reproduce.py [seeds=5] [learners=central_q,decentral_q,independent_q] [out=PATH]
                        [formats=png] [runs=runs] [stack=auto] [hydra/launcher=joblib]
                        [key.sub=value ...]

Trains every learner of the paper on the paper_2uav preset for seeds 0..seeds-1 as one sweep
(train.py -m through Hydra's launcher: local jobs on every core by default, runtime.jobs at
once), reusing runs that already finished with the same config anywhere under runs= and
resuming unfinished ones, then runs evaluate.py's comparison on all of them: the table,
Figs 1-6 and a check of each claim of the paper. Overrides (key.sub=value) apply to every
training run, e.g. train.total_frames=2e7; hydra.* and hydra/launcher=... choose the launcher.
Output: runs/paper_2uav/reproduce/<time>/ (the sweep, one run folder per job) and out
(default runs/paper_2uav/report/reproduction). formats=png,pdf,svg writes every figure in
each listed format (default png; pdf and svg are vector copies for papers).

stack=auto (the default) trains each learner's seeds stacked in one process (train.seeds, one
env step for all its seeds, each run bit-identical to its seed trained alone) when the local
launcher has no more cores (runtime.jobs, default the core count) than learners and more than
two runs to train per core, and then runs the learners' jobs at once: on a 2-core machine the
three stacks share both cores to the end instead of leaving one idle behind an odd job. On
more cores, or another launcher, one job per run. stack=true or stack=false chooses.
"""

from __future__ import annotations

import json
import os
from datetime import datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any

from deepnoma.cli import COMMON_FLAGS, CliError, main_guard, parse_flags
from deepnoma.errors import check_unique_keys

if TYPE_CHECKING:
    from deepnoma.sweep import Job

# Only what --help needs is imported above (no torch): the rest when main() runs.

__all__ = ["check_claims", "cli", "main", "plan_jobs"]

PRESET = "paper_2uav"
_SELECTORS = ("seeds", "learners", "out", "runs", "formats", "stack")
_STACK = ("auto", "true", "false")


def plan_jobs(
    learners: int, seeds: int, cores: int, local: bool, stack: str = "auto"
) -> tuple[bool, int | None]:
    """Whether to stack each learner's seeds in one job, and how many jobs to run at once.

    Args:
        learners: The learners trained.
        seeds: Seeds per learner.
        cores: Jobs the local launcher runs at once (``runtime.jobs``, else the core count).
        local: Whether the launcher is the local one (joblib), whose jobs share these cores.
        stack: ``"auto"``, ``"true"`` or ``"false"`` (see the module's help).

    Returns:
        ``(stacked, n_jobs)``: ``n_jobs`` is the learners' count when their stacks are to run
        at once on fewer cores (single-threaded jobs sharing the cores finish together, where
        running them in turn leaves cores idle), else None (the launcher's default).
    """
    if stack == "auto":
        stacked = local and learners >= cores and learners * seeds > 2 * cores
    else:
        stacked = stack == "true"
    return stacked, (learners if stacked and local and learners > cores else None)


def _local_cores(passed: list[str]) -> tuple[int, bool, bool]:
    """(cores, given, local): runtime.jobs or the core count, whether given, whether joblib."""
    cores, given, launcher = os.cpu_count() or 1, False, "joblib"
    for arg in passed:
        key, _, value = arg.partition("=")
        key = key.lstrip("+")
        if key in ("runtime.jobs", "hydra.launcher.n_jobs") and value.isdigit() and int(value):
            cores, given = int(value), True
        elif key == "hydra/launcher":
            launcher = value
    return cores, given, launcher == "joblib"


def main(argv: list[str]) -> int:
    """Train the missing runs, evaluate, print the table and the claims."""
    from deepnoma.evaluation.report import (
        BaselinesAhead,
        evaluate_runs,
        run_discount,
        write_report,
    )
    from deepnoma.sweep import sweep

    _, argv = parse_flags(argv, COMMON_FLAGS, "reproduce.py")
    check_unique_keys(argv)  # the one rule of every program: each key once
    selected, passed = {}, []
    for arg in argv:
        key, sep, value = arg.partition("=")
        if not sep:
            raise CliError(f"unexpected argument {arg!r} (see python reproduce.py --help)")
        if key in _SELECTORS:
            selected[key] = value
        elif key in ("config", "agent", "seed", "reuse"):
            raise CliError(f"{key}= is set by reproduce.py; use seeds= and learners=")
        elif key in ("train.seeds", "stack_seeds"):
            raise CliError(f"{key}= is set by reproduce.py; use seeds= and stack=true|false")
        else:
            passed.append(arg)
    from deepnoma.evaluation.figures import parse_formats

    try:  # checked before anything trains
        formats = parse_formats(selected.get("formats", "png"))
    except ValueError as err:
        raise CliError(str(err)) from None
    seeds = selected.get("seeds", "5")
    if not seeds.isdigit() or int(seeds) < 1:
        raise CliError(f"seeds={seeds!r}: give a positive integer, e.g. seeds=5")
    learners = selected.get("learners", "central_q,decentral_q,independent_q")
    stack = selected.get("stack", "auto")
    if stack not in _STACK:
        raise CliError(f"stack={stack!r}: give one of {', '.join(_STACK)}")
    root = Path(selected.get("runs", "runs"))
    stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
    n_learners = len([name for name in learners.split(",") if name])
    cores, given, local = _local_cores(passed)
    stacked, n_jobs = plan_jobs(n_learners, int(seeds), cores, local, stack)
    per_seed = [f"seed=range({int(seeds)})"]
    if stacked:
        per_seed.append("stack_seeds=true")
        at_once = [] if given or n_jobs is None else [f"hydra.launcher.n_jobs={n_jobs}"]
        print(
            f"reproduce: {n_learners} learners x {seeds} seeds on {cores} cores: each learner's "
            f"seeds stacked in one job (train.seeds={seeds})"
            + (f", the {n_jobs} jobs at once" if at_once else "")
        )
    else:
        at_once = []
    ahead: list[BaselinesAhead | None] = []

    def start_baselines(jobs: list[Job]) -> None:
        # The runs' evaluation solves these first (the first run's scenario, test and
        # discount); solved during the training, they cost only the cores it leaves idle.
        first = jobs[0].member_configs()[0]
        ahead.append(BaselinesAhead.start(first.scenario, first.eval, run_discount(first)))

    _, rows = sweep(
        [
            f"config={PRESET}",
            f"agent={learners}",
            *per_seed,
            "reuse=true",
            f"runs={root}",
            *at_once,
            *passed,
        ],
        sweep_dir=root / PRESET / "reproduce" / stamp,
        on_launch=start_baselines,
    )
    failed = [r for r in rows if r["status"] != "finished"]
    if failed:
        for row in failed:
            print(f"job {row['job']} ({row['overrides']}): {row['status']} {row.get('error', '')}")
        return 2
    print(f"evaluating {len(rows)} runs and the baselines")
    report = evaluate_runs([r["run"] for r in rows], ahead=ahead[0] if ahead else None)
    out = Path(selected.get("out", root / PRESET / "report" / "reproduction"))
    files = write_report(report, out, formats=formats)
    print(Path(files["table.md"]).read_text())
    print(Path(files["aggregate.md"]).read_text())
    claims = check_claims(report)
    (out / "claims.json").write_text(json.dumps(claims, indent=1))
    for claim in claims:
        print(f"- [{claim['verdict']}] {claim['claim']}: {claim['measured']}")
    print(f"report written to {out}")
    return 0


def check_claims(report: Any) -> list[dict[str, str]]:
    """Each claim of the paper beside what was measured (``report``: ``evaluate_runs``'s)."""
    from deepnoma.evaluation.report import plus_minus, summary_rows

    rows = {r["method"]: r for r in summary_rows(report)}
    claims = []

    def add(claim: str, holds: bool | None, measured: str) -> None:
        verdict = "n/a" if holds is None else ("holds" if holds else "does not hold")
        claims.append({"claim": claim, "verdict": verdict, "measured": measured})

    opt = rows.get("optimization")
    for name, paper_states in (("central_q", "45 and 145"), ("decentral_q", "45 and 155 (or 145)")):
        row = rows.get(name)
        if row is None:
            continue
        ok, total = (int(v) for v in row["success"].split("/"))
        add(
            f"{name} ends one UAV above each cluster (paper: states {paper_states})",
            ok == total,
            f"{row['success']} seeds; most common final states {row['final_states']}",
        )
        if opt is not None:
            gap = opt["steady_sum_rate"] - row["steady_sum_rate"]
            add(
                f"{name} achieves the optimization baseline's sum-rate",
                # One seed has no interval (None): the claim is judged on its value alone.
                abs(gap) <= max(row["ci95"] or 0.0, 0.01 * opt["steady_sum_rate"]),
                f"{plus_minus(row['steady_sum_rate'], row['ci95'])} vs "
                f"{opt['steady_sum_rate']:.3f} (gap {gap:+.3f})",
            )
    if "central_q" in rows and "decentral_q" in rows:
        c, d = rows["central_q"], rows["decentral_q"]
        gap = c["steady_sum_rate"] - d["steady_sum_rate"]
        add(
            "decentral_q about equals central_q",
            abs(gap) <= 0.01 * c["steady_sum_rate"],
            f"{d['steady_sum_rate']:.3f} vs {c['steady_sum_rate']:.3f} (gap {gap:+.3f})",
        )
    if "decentral_q" in rows and "independent_q" in rows:
        d, i = rows["decentral_q"], rows["independent_q"]
        add(
            "the eq. 21 scaling helps (decentral_q vs independent_q, not claimed by the paper)",
            d["steady_sum_rate"] > i["steady_sum_rate"] + (d["ci95"] or 0.0) + (i["ci95"] or 0.0),
            f"{plus_minus(d['steady_sum_rate'], d['ci95'])} vs "
            f"{plus_minus(i['steady_sum_rate'], i['ci95'])}; success {d['success']} vs "
            f"{i['success']}",
        )
    return claims


def cli() -> None:
    """Entry point of ``deepnoma-reproduce``: run on ``sys.argv``, exit with its status."""
    main_guard(main, __doc__)


if __name__ == "__main__":
    cli()
