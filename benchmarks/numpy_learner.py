"""Training throughput of ``central_q`` against a plain numpy batched Q-learner, in one run.

The numpy learner (``numpy_reference.NumpyBatchedQ``) is what one would write straight from the
equations: B copies in lock-step, numpy arrays, a vectorized update in which repeats overwrite
each other. ``central_q`` trains through deepnoma's ``Trainer`` (TorchRL Collector, the
sequential-equivalent update, logs and checkpoints) with the same B, slots per batch and env
steps. Both rates are env steps per second of training time; the ratio is the speed issue's
measure (its target: 4x). The numpy learner trains half its steps before ``central_q`` and
half after, one rate over both halves.

    python benchmarks/numpy_learner.py                        # paper_2uav, B = 1024, 4M steps
    python benchmarks/numpy_learner.py --frames 409600 --batch 256
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from numpy_reference import NumpyBatchedQ

from deepnoma.config import load_config
from deepnoma.runtime import configure_threads
from deepnoma.training.trainer import Trainer


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="paper_2uav")
    parser.add_argument("--batch", type=int, default=1024, help="env copies B")
    parser.add_argument("--frames", type=int, default=4_096_000, help="env steps per learner")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    configure_threads(args.threads)
    cfg = load_config(
        args.preset,
        [
            "agent=central_q",
            f"train.envs={args.batch}",
            f"train.total_frames={args.frames}",
            "train.eval_every=0",
            "train.checkpoint_every=1000000",
            f"runtime.threads={args.threads}",
        ],
    )
    numpy_q = NumpyBatchedQ(cfg.scenario, args.batch, epsilon=0.1, seed=0)
    numpy_q.train(args.batch * 40)  # warm-up
    half = args.frames // 2

    def numpy_seconds() -> float:
        t0 = time.perf_counter()
        numpy_q.train(half)
        return time.perf_counter() - t0

    # Half of the numpy learner's steps before the Trainer and half after, so that a drift
    # of the machine's speed during the run weighs on both rates alike.
    before = numpy_seconds()
    with tempfile.TemporaryDirectory() as folder:
        Trainer(cfg, run_dir=Path(folder) / "run").run()
        metrics = json.loads((Path(folder) / "run" / "metrics.json").read_text())
    numpy_rate = 2 * half / (before + numpy_seconds())
    rate = metrics["env_steps_per_s"]
    print(
        "| scenario | B | env steps | numpy learner: env steps/s | central_q: env steps/s | "
        "central_q / numpy |"
    )
    print("|---|---:|---:|---:|---:|---:|")
    print(
        f"| {args.preset} | {args.batch} | {args.frames:,} | {numpy_rate:,.0f} | {rate:,.0f} | "
        f"{rate / numpy_rate:.2f}x |"
    )


if __name__ == "__main__":
    main()
