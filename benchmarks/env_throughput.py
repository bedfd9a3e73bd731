"""Env throughput: batched deepnoma env (raw and through a TorchRL Collector) vs a numpy loop.

Prints env-steps/s (one env-step = one copy advancing one slot) for each scenario, batch
size and key set (``UavNomaEnv(keys="full")``, every key, or ``keys="lean"``, the keys the
learners and the training loop read), next to a plain single-env numpy loop of the same
scenario measured in the same run, with the ratios. The Collector is the trainer's
configuration, measured as is and as the trainer runs it: with ``return_same_td=True`` (the
batch is yielded in the collector's own buffer instead of a fresh copy) and that buffer laid
out slot-major (``deepnoma.training.trainer.time_major_buffer``). Each figure is the median of
``--repeats`` timed blocks after a warm-up block.

    python benchmarks/env_throughput.py            # full table (several minutes)
    python benchmarks/env_throughput.py --quick    # fewer steps, for a smoke check
    python benchmarks/env_throughput.py --presets paper_2uav --batch 4096 --keys full lean
    python benchmarks/env_throughput.py --keys lean joint_index,sum_rate,collision  # any key set
    python benchmarks/env_throughput.py --device cuda --batch 4096 65536 1048576 --keys lean
    python benchmarks/env_throughput.py --compile --presets paper_2uav --batch 256 4096 --keys lean

``--compile`` prints a second table: the raw env eager against the same env with
``runtime.compile``'s physics (``NomaSimulator.compile_physics``), in the same run, with the
compile time (a second run of the same shapes loads inductor's cache instead).

A key set other than ``full`` and ``lean`` is a comma-separated list of keys, nested keys
joined by dots (``agents.info.cell_index``); the action mask always comes along.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import torch
from torchrl.collectors import Collector

sys.path.insert(0, str(Path(__file__).resolve().parent))
from numpy_reference import NumpyUavNoma, masked_random_steps

from deepnoma.config import load_config
from deepnoma.envs import UavNomaEnv
from deepnoma.policies import MaskedRandomPolicy
from deepnoma.runtime import configure_threads
from deepnoma.training.trainer import time_major_buffer


def median_rate(block, frames: int, repeats: int) -> float:
    """Median of ``frames / seconds`` over ``repeats`` calls of ``block`` (after one warm-up)."""
    block()
    rates = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        block()
        rates.append(frames / (time.perf_counter() - t0))
    return statistics.median(rates)


def parse_keys(text: str) -> str | list[tuple[str, ...]]:
    """``"full"``, ``"lean"``, or ``"a,b.c"`` as the key list ``[("a",), ("b", "c")]``."""
    if text in ("full", "lean"):
        return text
    return [tuple(k.split(".")) for k in text.split(",") if k]


def synchronize(device: str) -> None:
    """Wait for queued kernels, so a timed block ends when its work does (CUDA is async)."""
    if torch.device(device).type == "cuda":
        torch.cuda.synchronize()


def make_env(preset: str, b: int, keys: str, device: str, compiled: bool = False) -> UavNomaEnv:
    """The benchmarked env; with ``compiled``, its physics through ``runtime.compile``."""
    env = UavNomaEnv(preset, batch_size=b, seed=0, keys=parse_keys(keys), device=device)
    if compiled:
        env.sim.compile_physics()
    return env


def raw_rate(env: UavNomaEnv, steps: int, repeats: int, device: str = "cpu") -> float:
    b = env.batch_size.numel()
    policy = MaskedRandomPolicy(0, device=device)
    state = {"td": env.reset()}

    def block():
        td = state["td"]
        for _ in range(steps):
            _, td = env.step_and_maybe_reset(policy(td))
        state["td"] = td
        synchronize(device)

    return median_rate(block, b * steps, repeats)


def collector_rate(
    preset: str,
    b: int,
    steps: int,
    repeats: int,
    keys: str,
    same_td: bool = False,
    device: str = "cpu",
) -> float:
    # Batches of at most 100 slots per copy (a TorchRL collector materializes each batch).
    per_batch = min(steps, 100)
    n_batches = max(1, steps // per_batch)
    env = UavNomaEnv(preset, batch_size=b, seed=0, keys=parse_keys(keys), device=device)
    collector = Collector(
        env,
        MaskedRandomPolicy(0, device=device),
        frames_per_batch=b * per_batch,
        total_frames=-1,
        track_traj_ids=False,
        auto_register_policy_transforms=False,
        return_same_td=same_td,
    )
    if same_td:
        time_major_buffer(collector)
    it = iter(collector)

    def block():
        for _ in range(n_batches):
            next(it)
        synchronize(device)

    rate = median_rate(block, b * per_batch * n_batches, repeats)
    collector.shutdown()
    return rate


def numpy_rate(preset: str, steps: int, repeats: int) -> float:
    env = NumpyUavNoma(load_config(preset).scenario, seed=0)
    return median_rate(lambda: masked_random_steps(env, steps), steps, repeats)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawTextHelpFormatter
    )
    parser.add_argument("--presets", nargs="+", default=["paper_2uav", "n4_uav"])
    parser.add_argument("--batch", nargs="+", type=int, default=[1, 256, 4096])
    parser.add_argument(
        "--keys", nargs="+", default=["full", "lean"], help="key sets: full, lean or a,b.c"
    )
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--quick", action="store_true", help="fewer steps per block")
    parser.add_argument("--device", default="cpu", help="torch device of the env, e.g. cuda")
    parser.add_argument(
        "--compile", action="store_true", help="also time the raw env with runtime.compile"
    )
    args = parser.parse_args()
    configure_threads(args.threads)
    budget = 2e5 if args.quick else 2e6  # env-steps per timed block

    where = torch.cuda.get_device_name() if args.device.startswith("cuda") else "cpu"
    print(
        f"torch {torch.__version__}, device={args.device} ({where}), "
        f"threads={torch.get_num_threads()}, repeats={args.repeats}"
    )
    print(
        "| scenario | N | B | keys | raw env steps/s | Collector steps/s "
        "| Collector, same td | numpy loop steps/s | raw / numpy | Collector / numpy "
        "| same td / numpy |"
    )
    print("|---|---:|---:|---|---:|---:|---:|---:|---:|---:|---:|")
    compiled: list[str] = []
    for preset in args.presets:
        n = load_config(preset).scenario.n_uavs
        base = numpy_rate(preset, int(min(budget / 20, 20_000)), args.repeats)
        for b in args.batch:
            # B = 1 runs at a few thousand steps/s: a fixed 2,000 slots keeps its blocks short.
            steps = (200 if args.quick else 2000) if b == 1 else max(20, int(budget / b))
            for keys in args.keys:
                dev = args.device
                raw = raw_rate(make_env(preset, b, keys, dev), steps, args.repeats, dev)
                col = collector_rate(preset, b, steps, args.repeats, keys, device=dev)
                same = collector_rate(preset, b, steps, args.repeats, keys, True, dev)
                print(
                    f"| {preset} | {n} | {b} | {keys} | {raw:,.0f} | {col:,.0f} | {same:,.0f} "
                    f"| {base:,.0f} | {raw / base:.1f}x | {col / base:.1f}x "
                    f"| {same / base:.1f}x |",
                    flush=True,
                )
                if args.compile:
                    env = make_env(preset, b, keys, dev, compiled=True)
                    fast = raw_rate(env, steps, args.repeats, dev)
                    compiled.append(
                        f"| {preset} | {n} | {b} | {keys} | {raw:,.0f} | {fast:,.0f} "
                        f"| {fast / raw:.2f}x | {env.sim.compile_seconds:.1f} s |"
                    )
    if compiled:
        print()
        print(
            "| scenario | N | B | keys | raw env steps/s, eager | raw, runtime.compile "
            "| compiled / eager | compile time |"
        )
        print("|---|---:|---:|---|---:|---:|---:|---:|")
        print("\n".join(compiled))


if __name__ == "__main__":
    main()
