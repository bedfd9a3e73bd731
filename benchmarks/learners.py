"""Learner benchmark: throughput, test steady state and time to 95% / 99% of the best placement.

For each scenario and learner, trains one run with the preset's budget (``train`` merged with
its ``train_per_agent.<agent>``; ``--frames`` overrides ``train.total_frames``) through the
``Trainer`` API, with ``train.eval_every`` set so that the test scenario is evaluated at least
``--evals`` times, and prints a markdown table with, per run:

* env steps/s: ``metrics.json`` ``env_steps_per_s`` (env steps over the training wall time,
  collection and updates, evaluations excluded);
* updates/s: env steps per second of update time (``agent.update`` timed over the whole run,
  the run-long version of the TensorBoard ``perf/updates_per_s`` scalar);
* the final test steady-state sum-rate and the scenario's best fixed placement
  (``oracle_static``, computed once per scenario; "optimal" when exhaustive, else
  "best known");
* the training wall time (as in ``curves.npz`` ``eval_wall_time``: evaluations excluded) of
  the first evaluation at or above 95% and 99% of that placement ("not reached" otherwise);
* whether the issue's targets are met: ``paper_2uav`` ``dqn`` at >= 99% of ``oracle_static``
  within 5 min, and ``n4_uav`` ``vdn`` or ``qmix`` at >= 97% of the best-known placement within
  15 min.

Without ``--agents`` each scenario runs its default learners (paper_2uav: central_q,
decentral_q, dqn, vdn; n4_uav: decentral_q, vdn, qmix; any other preset: its own agent).
Run folders go to ``<out>/<scenario>/<agent>/<time>_s<seed>``. Wall times depend on the
machine and on what else runs on it; threads default to the preset's ``runtime.threads``.

    python benchmarks/learners.py                                   # the full benchmark (hours)
    python benchmarks/learners.py --scenarios tiny_2uav --agents dqn vdn --frames 20000
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from deepnoma.config import load_config
from deepnoma.oracles.static import oracle_static
from deepnoma.runtime import configure_threads
from deepnoma.training.run_dir import RunDir
from deepnoma.training.trainer import Trainer

DEFAULT_AGENTS = {
    "paper_2uav": ["central_q", "decentral_q", "dqn", "vdn"],
    "n4_uav": ["decentral_q", "vdn", "qmix"],
}

# (scenario, learners, share of the best placement, seconds): the targets.
TARGETS = [
    ("paper_2uav", ("dqn",), 0.99, 300.0),
    ("n4_uav", ("vdn", "qmix"), 0.97, 900.0),
]


def time_to(curves: Any, level: float) -> float | None:
    """Training wall time of the first evaluation at or above ``level``; None if never."""
    wall, steady = np.asarray(curves["eval_wall_time"]), np.asarray(curves["eval_steady"])
    hit = np.flatnonzero(steady >= level)
    return float(wall[hit[0]]) if hit.size else None


def fmt_time(seconds: float | None) -> str:
    if seconds is None:
        return "not reached"
    return f"{seconds:,.0f} s" if seconds >= 10 else f"{seconds:.1f} s"


def target_status(scenario: str, agent: str, curves: Any, best: float) -> str:
    """Whether a target the issue names for this learner is met ("-" when none is)."""
    for name, agents, share, limit in TARGETS:
        if scenario == name and agent in agents:
            t = time_to(curves, share * best)
            ok = t is not None and t <= limit
            return f"{'met' if ok else 'not met'} (>= {share:.0%} in {limit / 60:.0f} min)"
    return "-"


def bench_one(
    scenario: str,
    agent: str,
    frames: int | None,
    seed: int,
    evals: int,
    out: Path,
    extra: tuple[str, ...] = (),
) -> dict[str, Any]:
    """Train one learner and return its metrics, curves and timed update seconds."""
    overrides = [f"agent={agent}", f"seed={seed}", "train.progress=false", *extra]
    if frames is not None:
        overrides.append(f"train.total_frames={frames}")
    cfg = load_config(scenario, overrides)
    t = cfg.train
    batches = math.ceil(t.total_frames / (t.envs * t.steps_per_batch))
    every = max(1, batches // evals)
    if batches < evals:
        print(
            f"  note: {scenario}/{agent} trains {batches} batches of {t.envs * t.steps_per_batch} "
            f"env steps: only {batches} evaluations (raise --frames for {evals})",
            flush=True,
        )
    cfg = load_config(scenario, [*overrides, f"train.eval_every={every}"])
    trainer = Trainer(cfg, RunDir.default_path(cfg, out))
    update = trainer.agent.update
    spent = [0.0]

    def timed_update(batch: Any) -> Any:
        t0 = time.perf_counter()
        result = update(batch)
        spent[0] += time.perf_counter() - t0
        return result

    trainer.agent.update = timed_update
    metrics = trainer.run()
    curves = dict(np.load(trainer.run_dir / "curves.npz"))
    return {"metrics": metrics, "curves": curves, "update_s": spent[0], "run": trainer.run_dir}


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawTextHelpFormatter
    )
    parser.add_argument("--scenarios", nargs="+", default=["paper_2uav", "n4_uav"])
    parser.add_argument(
        "--agents", nargs="+", default=None, help="learners for every scenario (default: above)"
    )
    parser.add_argument("--frames", type=int, default=None, help="train.total_frames of each run")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--evals", type=int, default=10, help="least evaluations per run")
    parser.add_argument("--oracle-draws", type=int, default=1024, help="user draws of oracle")
    parser.add_argument("--out", type=Path, default=Path("runs/bench"), help="run folders")
    parser.add_argument(
        "--device", default=None, help="runtime.device of every run (default: the preset's)"
    )
    parser.add_argument(
        "--override", nargs="*", default=[], help="further config overrides, e.g. train.envs=4096"
    )
    args = parser.parse_args()
    extra = tuple(args.override) + ((f"runtime.device={args.device}",) if args.device else ())

    rows = []
    for scenario in args.scenarios:
        cfg = load_config(scenario)
        configure_threads(cfg.runtime.threads)
        oracle = oracle_static(cfg.scenario, n_draws=args.oracle_draws, seed=cfg.eval.seed)
        best = oracle.expected_sum_rate
        print(
            f"{scenario}: oracle_static {oracle.label} {best:.2f} "
            f"({oracle.method}, {oracle.seconds:.0f} s)",
            flush=True,
        )
        for agent in args.agents or DEFAULT_AGENTS.get(scenario, [cfg.agent]):
            r = bench_one(scenario, agent, args.frames, args.seed, args.evals, args.out, extra)
            m, c = r["metrics"], r["curves"]
            rows.append(
                f"| {agent} | {scenario} | {m['env_steps_per_s']:,.0f} "
                f"| {m['env_steps'] / max(r['update_s'], 1e-9):,.0f} "
                f"| {m['test_steady_sum_rate']:.2f} | {best:.2f} ({oracle.label}) "
                f"| {fmt_time(time_to(c, 0.95 * best))} | {fmt_time(time_to(c, 0.99 * best))} "
                f"| {target_status(scenario, agent, c, best)} |"
            )
            print(
                f"  {agent}: {m['env_steps']:,} env steps in {m['wall_time_s']:.0f} s, "
                f"{len(c['eval_steady'])} evaluations, steady {m['test_steady_sum_rate']:.2f} "
                f"-> {r['run']}",
                flush=True,
            )

    print()
    print(
        "| agent | scenario | env steps/s | updates/s (env steps per s of update time) "
        "| final test steady state | best fixed placement | time to 95% | time to 99% "
        "| issue target |"
    )
    print("|---|---|---:|---:|---:|---:|---:|---:|---|")
    print("\n".join(rows))


if __name__ == "__main__":
    main()
