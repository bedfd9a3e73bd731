"""Env throughput: batched deepnoma env (raw and through a TorchRL Collector) vs a numpy loop.

Prints env-steps/s (one env-step = one copy advancing one slot) for each scenario, batch
size and key set (``UavNomaEnv(keys="full")``, every key, or ``keys="lean"``, the keys the
learners and the training loop read), next to a plain single-env numpy loop of the same
scenario measured in the same run, with the ratios. The Collector is the trainer's
configuration, measured as is and as the trainer runs it: with ``return_same_td=True`` (the
batch is yielded in the collector's own buffer instead of a fresh copy) and that buffer laid
out slot-major (``deepnoma.training.trainer.time_major_buffer``). Each row times its blocks (the
numpy loop, the raw env, both Collectors) in rotation, ``--repeats`` rounds after one warm-up
block each: a rate is the median over the rounds, a ratio the median of the rounds' ratios, so
that a drift of the machine's speed during the run which slows every block alike moves a row's
rates but not its ratios.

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
from collections.abc import Callable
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

Block = tuple[Callable[[], None], int]
"""A timed block of work and the env steps it makes."""


def rates_in_rotation(blocks: dict[str, Block], repeats: int) -> dict[str, list[float]]:
    """``frames / seconds`` of every block, ``repeats`` times each, timed in rotation.

    Each block runs once untimed first; then every round times each block once, so that the
    round's rates share the machine's speed of the moment and a ratio is taken within a round.
    """
    for block, _ in blocks.values():
        block()
    rates: dict[str, list[float]] = {name: [] for name in blocks}
    for _ in range(repeats):
        for name, (block, frames) in blocks.items():
            t0 = time.perf_counter()
            block()
            rates[name].append(frames / (time.perf_counter() - t0))
    return rates


def median_ratio(num: list[float], den: list[float]) -> float:
    """Median over rounds of ``num / den``, the two rates of each round."""
    return statistics.median(a / b for a, b in zip(num, den, strict=True))


def positive_int(text: str) -> int:
    """An argument that must be a whole number of at least 1 (argparse exits 2 otherwise)."""
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number of at least 1")
    return value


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


def raw_block(env: UavNomaEnv, steps: int, device: str = "cpu") -> Block:
    """``steps`` slots of ``step_and_maybe_reset`` under the masked random policy."""
    b = env.batch_size.numel()
    policy = MaskedRandomPolicy(0, device=device)
    state = {"td": env.reset()}

    def block():
        td = state["td"]
        for _ in range(steps):
            _, td = env.step_and_maybe_reset(policy(td))
        state["td"] = td
        synchronize(device)

    return block, b * steps


def collector_block(
    preset: str,
    b: int,
    steps: int,
    keys: str,
    same_td: bool = False,
    device: str = "cpu",
) -> tuple[Block, Collector]:
    """About ``steps`` slots through a TorchRL ``Collector`` (and the collector, to shut down)."""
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

    return (block, b * per_batch * n_batches), collector


def numpy_block(preset: str, steps: int) -> Block:
    """``steps`` masked-random steps of the plain numpy loop of ``preset``."""
    env = NumpyUavNoma(load_config(preset).scenario, seed=0)
    return (lambda: masked_random_steps(env, steps)), steps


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
    parser.add_argument(
        "--numpy-steps",
        type=positive_int,
        default=None,
        help="steps per block of the numpy loop (default 20,000; 10,000 with --quick)",
    )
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
        baseline = numpy_block(preset, args.numpy_steps or int(min(budget / 20, 20_000)))
        for b in args.batch:
            # B = 1 runs at a few thousand steps/s: a fixed 2,000 slots keeps its blocks short.
            steps = (200 if args.quick else 2000) if b == 1 else max(20, int(budget / b))
            for keys in args.keys:
                dev = args.device
                default, col = collector_block(preset, b, steps, keys, device=dev)
                same, same_col = collector_block(preset, b, steps, keys, True, dev)
                blocks = {
                    "numpy": baseline,
                    "raw": raw_block(make_env(preset, b, keys, dev), steps, dev),
                    "collector": default,
                    "same": same,
                }
                if args.compile:
                    env = make_env(preset, b, keys, dev, compiled=True)
                    blocks["compiled"] = raw_block(env, steps, dev)
                rates = rates_in_rotation(blocks, args.repeats)
                col.shutdown()
                same_col.shutdown()
                med = {name: statistics.median(r) for name, r in rates.items()}
                ratio = {name: median_ratio(r, rates["numpy"]) for name, r in rates.items()}
                print(
                    f"| {preset} | {n} | {b} | {keys} | {med['raw']:,.0f} "
                    f"| {med['collector']:,.0f} | {med['same']:,.0f} | {med['numpy']:,.0f} "
                    f"| {ratio['raw']:.1f}x | {ratio['collector']:.1f}x | {ratio['same']:.1f}x |",
                    flush=True,
                )
                if args.compile:
                    fast = median_ratio(rates["compiled"], rates["raw"])
                    compiled.append(
                        f"| {preset} | {n} | {b} | {keys} | {med['raw']:,.0f} "
                        f"| {med['compiled']:,.0f} | {fast:.2f}x "
                        f"| {env.sim.compile_seconds:.1f} s |"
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
