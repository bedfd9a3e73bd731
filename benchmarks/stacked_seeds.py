"""Stacked seeds against one run per seed: the same K runs, trained two or three ways.

For each learner, trains seeds ``0 .. K-1`` one after another (``Trainer``, one env of B
copies each), then as one stack (``train.seeds=K``: one env of ``K x B`` copies and one
learner of K members: the tabular and linear learners' tables with a leading member axis, one
policy call and one update for the K seeds; a deep learner's members in turn), and for the
deep learners once more with their networks as one vmapped ensemble
(``train.fuse_networks=true``), with one ``train.env_seeding`` throughout (``--seeding``: the
default shared streams, one generator per seed in a stack, or per copy). It prints a markdown
row per learner: the summed env steps per second of training wall time each way (collection
and updates; evaluations and checkpoints excluded, as in ``metrics.json``), the ratios, and
whether every seed's final test result is the same each way (it must be, on CPU, except for a
vmapped ensemble, whose runs drift within rounding: the largest gap is shown).

    python benchmarks/stacked_seeds.py                       # central_q, decentral_q, linear_sarsa
    python benchmarks/stacked_seeds.py --agents vdn dqn --seeds 8 --envs 64 --frames 40960
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

from deepnoma.agents import SeedStack
from deepnoma.config import load_config
from deepnoma.runtime import configure_threads
from deepnoma.training.stacked import StackedTrainer
from deepnoma.training.trainer import Trainer


def bench(
    scenario: str,
    agent: str,
    seeds: int,
    frames: int,
    envs: int,
    extra: list[str],
    out: Path,
    seeding: str = "shared",
) -> str:
    """Train ``seeds`` runs both ways; returns the table row."""
    base = [
        f"agent={agent}",
        f"train.envs={envs}",
        f"train.total_frames={frames}",
        "train.eval_every=0",
        "train.checkpoint_every=100000",
        "train.progress=false",
        f"train.env_seeding={seeding}",
        *extra,
    ]
    single_wall, single_result = 0.0, []
    start = time.perf_counter()
    for seed in range(seeds):
        cfg = load_config(scenario, [*base, f"seed={seed}"])
        m = Trainer(cfg, out / f"{agent}_single{seed}").run()
        single_wall += m["wall_time_s"]
        single_result.append(m["test_steady_sum_rate"])
    single_elapsed = time.perf_counter() - start
    walls, results = {}, {}
    trainers = {}
    for vmapped in (False, True):
        cfg = load_config(
            scenario,
            [
                *base,
                "seed=0",
                f"train.seeds={seeds}",
                f"train.fuse_networks={str(vmapped).lower()}",
            ],
        )
        trainer = StackedTrainer(
            cfg, [out / f"{agent}_stack{int(vmapped)}_{k}" for k in range(seeds)]
        )
        stacked = trainer.run()
        trainers[vmapped] = trainer
        walls[vmapped] = stacked[0]["wall_time_s"]  # every run of a stack records its time
        results[vmapped] = [m["test_steady_sum_rate"] for m in stacked]
        if not isinstance(trainer.agent, SeedStack):  # a member axis: fuse_networks is moot
            break
    total = sum(m["env_steps"] for m in stacked)
    same = "yes" if results[False] == single_result else "NO"
    vmapped_rate = "-"
    if True in walls:
        gap = max(abs(a - b) for a, b in zip(results[True], single_result, strict=True))
        same += f"; vmapped within {gap:.3f} bit/s/Hz"
        vmapped_rate = f"{total / walls[True]:,.0f}"
    how = "members in turn" if isinstance(trainers[False].agent, SeedStack) else "member axis"
    return (
        f"| {scenario} | {agent} | {seeds} | {envs} | {frames:,} "
        f"| {total / single_wall:,.0f} | {total / walls[False]:,.0f} ({how}) "
        f"| {vmapped_rate} | {single_wall / walls[False]:.2f}x "
        f"| {single_elapsed:.0f} s | {same} |"
    )


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawTextHelpFormatter
    )
    parser.add_argument("--scenario", default="paper_2uav")
    parser.add_argument("--agents", nargs="+", default=["central_q", "decentral_q", "linear_sarsa"])
    parser.add_argument("--seeds", type=int, default=4, help="K")
    parser.add_argument("--frames", type=int, default=409_600, help="env steps per seed")
    parser.add_argument("--envs", type=int, default=1024, help="B, copies per seed")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument(
        "--seeding", choices=["shared", "per_copy"], default="shared", help="train.env_seeding"
    )
    parser.add_argument("--override", nargs="*", default=[], help="further config overrides")
    args = parser.parse_args()
    configure_threads(args.threads)
    out = Path(tempfile.mkdtemp(prefix="deepnoma_stacked_"))
    rows = []
    try:
        for agent in args.agents:
            rows.append(
                bench(
                    args.scenario,
                    agent,
                    args.seeds,
                    args.frames,
                    args.envs,
                    args.override,
                    out,
                    args.seeding,
                )
            )
            print(rows[-1], flush=True)
    finally:
        shutil.rmtree(out, ignore_errors=True)
    print()
    print(
        "| scenario | agent | seeds K | copies B per seed | env steps per seed "
        "| one run per seed: env steps/s | stacked: env steps/s "
        "| stacked, vmapped networks: env steps/s | stacked / one per seed "
        "| elapsed one per seed | same results |"
    )
    print("|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---|")
    print("\n".join(rows))


if __name__ == "__main__":
    main()
