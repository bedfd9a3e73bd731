"""Reproduce the paper: train what is missing over several seeds per learner, then evaluate.

Usage:
    python reproduce.py [seeds=5] [learners=central_q,decentral_q,independent_q] [out=PATH]
                        [key.sub=value ...]

Trains every learner of the paper on configs/paper_2uav.yaml for seeds 0..seeds-1, skipping
runs that already finished with the same config (an unfinished one is resumed from its
checkpoint), then runs evaluate.py's comparison on all of them: the table, Figs 1-6 and a
check of each claim of the paper. Overrides (key.sub=value) apply to every training run, e.g.
train.total_frames=2e7. Output: runs/paper_2uav/<learner>/... and out (default
runs/paper_2uav/report/reproduction).
"""

from __future__ import annotations

import json
from pathlib import Path

from deepnoma.cli import CliError, main_guard, split_args
from deepnoma.config import Config, ConfigError, load_config
from deepnoma.evaluation.report import evaluate_runs, summary_rows, write_report
from deepnoma.training.trainer import CHECKPOINT, Trainer, new_run_dir, read_run_config

PRESET = "paper_2uav"


def _same(cfg: Config, run_dir: Path) -> bool:
    """Whether a run was trained with ``cfg``'s settings for its learner (logging aside)."""
    try:
        saved = read_run_config(run_dir)
    except ConfigError:
        return False

    def key(c: Config) -> dict:
        train = c.train.model_dump(exclude={"progress", "log_every", "checkpoint_every"})
        return {
            "scenario": c.scenario.model_dump(),
            "agent": c.agent,
            "learner": c.agent_config.model_dump(),
            "train": train,
            "eval": c.eval.model_dump(),
            "seed": c.seed,
        }

    return key(saved) == key(cfg)


def find_or_train(cfg: Config, root: Path) -> Path:
    """The finished run of ``cfg``: found, resumed from its checkpoint, or trained now."""
    folder = root / cfg.scenario.name / cfg.agent
    candidates = sorted(folder.glob(f"*_s{cfg.seed}")) if folder.is_dir() else []
    for run in candidates:
        if (run / "config.yaml").is_file() and _same(cfg, run):
            if (run / "metrics.json").is_file():
                print(f"  found {run}")
                return run
            if (run / CHECKPOINT).is_file():
                print(f"  resuming {run}")
                Trainer(cfg, run).run(resume=True)
                return run
    run = new_run_dir(cfg, root)
    print(f"  training {run}")
    Trainer(cfg, run).run()
    return run


def main(argv: list[str]) -> int:
    """Train the missing runs, evaluate, print the table and the claims."""
    selected, overrides, positional = split_args(argv, ("seeds", "learners", "out", "runs"))
    if positional:
        raise CliError(f"unexpected argument {positional[0]!r} (see python reproduce.py --help)")
    seeds = selected.get("seeds", "5")
    if not seeds.isdigit() or int(seeds) < 1:
        raise CliError(f"seeds={seeds!r}: give a positive integer, e.g. seeds=5")
    learners = selected.get("learners", "central_q,decentral_q,independent_q").split(",")
    root = Path(selected.get("runs", "runs"))
    runs = []
    for learner in learners:
        for seed in range(int(seeds)):
            cfg = load_config(PRESET, [f"agent={learner}", f"seed={seed}", *overrides])
            print(f"[{learner} seed {seed}]")
            runs.append(find_or_train(cfg, root))
    report = evaluate_runs(runs)
    out = Path(selected.get("out", root / PRESET / "report" / "reproduction"))
    files = write_report(report, out)
    print(Path(files["table.md"]).read_text())
    claims = check_claims(report)
    (out / "claims.json").write_text(json.dumps(claims, indent=1))
    for claim in claims:
        print(f"- [{claim['verdict']}] {claim['claim']}: {claim['measured']}")
    print(f"report written to {out}")
    return 0


def check_claims(report) -> list[dict[str, str]]:
    """Each claim of the paper beside what was measured."""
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
                abs(gap) <= max(row["ci95"], 0.01 * opt["steady_sum_rate"]),
                f"{row['steady_sum_rate']:.3f} ± {row['ci95']:.3f} vs {opt['steady_sum_rate']:.3f}"
                f" (gap {gap:+.3f})",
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
            d["steady_sum_rate"] > i["steady_sum_rate"] + d["ci95"] + i["ci95"],
            f"{d['steady_sum_rate']:.3f} ± {d['ci95']:.3f} vs {i['steady_sum_rate']:.3f}"
            f" ± {i['ci95']:.3f}; success {d['success']} vs {i['success']}",
        )
    return claims


if __name__ == "__main__":
    main_guard(main, __doc__)
