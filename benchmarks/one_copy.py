"""One env copy: the paper's sequential algorithm against a plain numpy loop, in one run.

For each tabular learner in sequential mode (one copy, an update after every slot) on a preset,
times in rotation, round after round: a block of the plain numpy/Python loop
(``numpy_reference.NumpySequentialQ``: what a reader of the paper writes first), a block of the
learner's compiled loop (``deepnoma.compiled``, what ``train.py ... mode=sequential`` runs), and
a short block of its torch loop (``SequentialLoop``, the reference the compiled loop equals bit
for bit). Prints env steps per second of each and the ratios to the numpy loop of the same
rounds (a ratio is the median of the rounds' ratios). With ``--trainer`` it also trains each
learner through the ``Trainer`` (logs, checkpoints, its test at the end) and reports the run's
own ``env_steps_per_s``.

    python benchmarks/one_copy.py                       # paper_2uav, the three tabular learners
    python benchmarks/one_copy.py --steps 400000 --trainer
    python benchmarks/one_copy.py --faces               # the one-copy env faces, N = 2, 4, 8

``--faces`` times, in the same rotation, random allowed moves on one copy through a naive numpy
loop (``numpy_reference.NumpyUavNoma``), the Gymnasium face and the PettingZoo face, and the two
faces alone replaying the same random moves, then the TorchRL env at B = 1 with per-copy
seeding through the compiled slot against its torch step (env steps per second throughout).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from numpy_reference import NumpySequentialQ

from deepnoma.agents import make_agent
from deepnoma.agents.compiled_loop import CompiledQLoop
from deepnoma.config import load_config
from deepnoma.runtime import configure_threads
from deepnoma.training.sequential import SequentialLoop
from deepnoma.training.trainer import Trainer, make_training_env


def _overrides(agent: str, extra: list[str]) -> list[str]:
    return [f"agent={agent}", f"agents.{agent}.mode=sequential", "train.envs=1", *extra]


def _loop(kind: type, cfg, steps: int):
    env = make_training_env(cfg, 1, torch.device("cpu"))
    return kind(env, make_agent(cfg, env.sim, 2), steps, 0)


def _timed(fn, *args) -> float:
    start = time.perf_counter()
    fn(*args)
    return time.perf_counter() - start


def bench(preset: str, agent: str, steps: int, rounds: int, extra: list[str]) -> str:
    cfg = load_config(preset, _overrides(agent, extra))
    t = cfg.train.steps_per_batch
    compiled = _loop(CompiledQLoop, cfg, t)
    torch_loop = _loop(SequentialLoop, cfg, t)
    numpy_q = NumpySequentialQ(cfg.scenario)
    next(compiled), numpy_q.train(t)  # compile (or load the cache) and warm up
    block = max(t, steps // rounds // t * t)
    torch_block = max(t, block // 200 // t * t)
    rates: dict[str, list[float]] = {"numpy": [], "compiled": [], "torch": []}
    for _ in range(rounds):
        rates["numpy"].append(block / _timed(numpy_q.train, block))
        seconds = _timed(lambda: [next(compiled) for _ in range(block // t)])
        rates["compiled"].append(block / seconds)
        seconds = _timed(lambda: [next(torch_loop) for _ in range(torch_block // t)])
        rates["torch"].append(torch_block / seconds)
    median = {k: statistics.median(v) for k, v in rates.items()}
    ratio = statistics.median(c / n for c, n in zip(rates["compiled"], rates["numpy"], strict=True))
    torch_ratio = statistics.median(
        c / n for c, n in zip(rates["torch"], rates["numpy"], strict=True)
    )
    return (
        f"| {preset} | {agent} | {t} | {median['numpy']:,.0f} | {median['compiled']:,.0f} "
        f"| {ratio:.2f}x | {median['torch']:,.0f} | {torch_ratio:.3f}x |"
    )


def _gym_steps(env, rng, steps: int) -> None:
    info = env._bench_info
    for _ in range(steps):
        mask = info["action_mask"]
        action = (rng.random(mask.shape) + mask).argmax(-1)
        _, _, _, truncated, info = env.step(action)
        if truncated:
            _, info = env.reset()
    env._bench_info = info


def _pettingzoo_steps(env, rng, steps: int) -> None:
    infos = env._bench_infos
    for _ in range(steps):
        actions = {}
        for agent in env.agents:
            mask = infos[agent]["action_mask"]
            actions[agent] = int((rng.random(mask.shape) + mask).argmax())
        _, _, _, _, infos = env.step(actions)
        if not env.agents:
            _, infos = env.reset()
    env._bench_infos = infos


def _gym_replay(env, moves, steps: int) -> None:
    for k in range(steps):
        _, _, _, truncated, _ = env.step(moves[k % len(moves)])
        if truncated:
            env.reset()


def _pettingzoo_replay(env, actions, steps: int) -> None:
    for k in range(steps):
        env.step(actions[k % len(actions)])
        if not env.agents:
            env.reset()


def faces(preset: str, steps: int, rounds: int) -> str:
    """One copy through a naive numpy loop and the Gymnasium and PettingZoo faces.

    Two workloads, timed in rotation: random allowed moves drawn by the loop from each step's
    masks (one draw for the joint move on the numpy loop and Gymnasium, one an agent on
    PettingZoo, as its dict of agents asks), and the faces alone, replaying the same 1,000
    random moves (masked ones leave the UAV in place) so that only the face's step is timed.
    """
    import numpy as np
    from numpy_reference import NumpyUavNoma, masked_random_steps

    from deepnoma.envs.gym_env import UavNomaGymEnv
    from deepnoma.envs.pettingzoo_env import UavNomaParallelEnv

    scenario = load_config(preset).scenario
    naive = NumpyUavNoma(scenario)
    gym = UavNomaGymEnv(preset)
    _, gym._bench_info = gym.reset(seed=0)
    pz = UavNomaParallelEnv(preset)
    _, pz._bench_infos = pz.reset(seed=0)
    rng = np.random.default_rng(0)
    drawn = rng.integers(scenario.n_actions, size=(1000, scenario.n_uavs))
    gym_moves = list(drawn)
    pz_moves = [dict(zip(pz.possible_agents, row.tolist(), strict=True)) for row in drawn]
    masked_random_steps(naive, 100)
    _gym_steps(gym, rng, 100)
    _pettingzoo_steps(pz, rng, 100)
    rates: dict[str, list[float]] = {k: [] for k in ("naive", "gym", "pz", "gym1", "pz1")}
    block = max(1, steps // rounds)
    for _ in range(rounds):
        rates["naive"].append(block / _timed(masked_random_steps, naive, block))
        rates["gym"].append(block / _timed(_gym_steps, gym, rng, block))
        rates["pz"].append(block / _timed(_pettingzoo_steps, pz, rng, block))
        rates["gym1"].append(block / _timed(_gym_replay, gym, gym_moves, block))
        rates["pz1"].append(block / _timed(_pettingzoo_replay, pz, pz_moves, block))
    median = {k: statistics.median(v) for k, v in rates.items()}

    def ratio(a: str, b: str) -> float:
        return statistics.median(x / y for x, y in zip(rates[a], rates[b], strict=True))

    fast = "compiled" if gym._fast is not None else "torch"
    return (
        f"| {preset} | {scenario.n_uavs} | {median['naive']:,.0f} | {median['gym']:,.0f} "
        f"({fast}) | {ratio('gym', 'naive'):.2f}x | {median['pz']:,.0f} "
        f"| {ratio('pz', 'gym'):.2f}x | {median['gym1']:,.0f} | {median['pz1']:,.0f} "
        f"| {ratio('pz1', 'gym1'):.2f}x |"
    )


def _torchrl_replay(env, actions, steps: int) -> None:
    root = env._bench_root
    for k in range(steps):
        root["agents", "action"] = actions[k % len(actions)]
        _, root = env.step_and_maybe_reset(root)
    env._bench_root = root


def torchrl_one_copy(preset: str, steps: int, rounds: int) -> str:
    """The TorchRL env at B = 1, per-copy seeding: the compiled slot against its torch step.

    Both replay the same 1,000 random moves through ``step_and_maybe_reset`` (what a
    collector calls), in rotation with the naive numpy loop of ``faces``.
    """
    import numpy as np
    from numpy_reference import NumpyUavNoma, masked_random_steps

    from deepnoma.envs.torchrl_env import UavNomaEnv

    scenario = load_config(preset).scenario
    naive = NumpyUavNoma(scenario)
    envs = {k: UavNomaEnv(preset, batch_size=1, seeding="per_copy") for k in ("fast", "torch")}
    envs["torch"]._one_copy = None  # the simulator's own step
    drawn = np.random.default_rng(0).integers(scenario.n_actions, size=(1000, 1, scenario.n_uavs))
    actions = [torch.from_numpy(a) for a in drawn]
    for env in envs.values():
        env._bench_root = env.reset()
        _torchrl_replay(env, actions, 100)
    rates: dict[str, list[float]] = {"naive": [], "fast": [], "torch": []}
    block = max(1, steps // rounds)
    for _ in range(rounds):
        rates["naive"].append(block / _timed(masked_random_steps, naive, block))
        for key, env in envs.items():
            rates[key].append(block / _timed(_torchrl_replay, env, actions, block))
    median = {k: statistics.median(v) for k, v in rates.items()}

    def ratio(a: str, b: str) -> float:
        return statistics.median(x / y for x, y in zip(rates[a], rates[b], strict=True))

    fast = "compiled" if envs["fast"]._one_copy is not None else "torch"
    return (
        f"| {preset} | {scenario.n_uavs} | {median['naive']:,.0f} | {median['fast']:,.0f} "
        f"({fast}) | {median['torch']:,.0f} | {ratio('fast', 'torch'):.2f}x "
        f"| {ratio('fast', 'naive'):.2f}x |"
    )


def through_trainer(preset: str, agent: str, steps: int, extra: list[str]) -> str:
    overrides = [
        *_overrides(agent, extra),
        f"train.total_frames={steps}",
        "train.eval_every=0",
        "train.checkpoint_every=1000000",
        "train.progress=false",
    ]
    cfg = load_config(preset, overrides)
    with tempfile.TemporaryDirectory() as tmp:
        metrics = Trainer(cfg, Path(tmp) / "run").run()
    return (
        f"| {preset} | {agent} | {metrics['env_steps']:,} | {metrics['env_steps_per_s']:,.0f} "
        f"| {metrics['test_steady_sum_rate']:.3f} |"
    )


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawTextHelpFormatter
    )
    parser.add_argument("--preset", default="paper_2uav")
    parser.add_argument(
        "--agents", nargs="+", default=["central_q", "decentral_q", "independent_q"]
    )
    parser.add_argument("--steps", type=int, default=200_000, help="compiled steps per learner")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--trainer", action="store_true", help="also train through the Trainer")
    parser.add_argument(
        "--faces",
        nargs="*",
        default=None,
        help="only the env faces, on these presets (default paper_2uav n4_uav n8_uav)",
    )
    parser.add_argument("--face-steps", type=int, default=20_000, help="steps per face")
    parser.add_argument("--override", nargs="*", default=[], help="further config overrides")
    args = parser.parse_args()
    configure_threads(1)
    if args.faces is not None:
        print(
            "| preset | N | random allowed moves: naive numpy loop | Gymnasium | Gymnasium / "
            "naive | PettingZoo | PettingZoo / Gymnasium | faces alone: Gymnasium | PettingZoo "
            "| PettingZoo / Gymnasium |"
        )
        print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
        presets = args.faces or ["paper_2uav", "n4_uav", "n8_uav"]
        for preset in presets:
            print(faces(preset, args.face_steps, args.rounds), flush=True)
        print()
        print(
            "| preset | N | naive numpy loop | TorchRL env, B = 1, per-copy seeding: compiled "
            "slot | its torch step | compiled / torch | compiled / naive |"
        )
        print("|---|---:|---:|---:|---:|---:|---:|")
        for preset in presets:
            print(torchrl_one_copy(preset, args.face_steps // 4, args.rounds), flush=True)
        return
    print(
        "| preset | agent | slots per batch | numpy loop: env steps/s | compiled: env steps/s "
        "| compiled / numpy | torch loop: env steps/s | torch / numpy |"
    )
    print("|---|---|---:|---:|---:|---:|---:|---:|")
    for agent in args.agents:
        print(bench(args.preset, agent, args.steps, args.rounds, args.override), flush=True)
    if args.trainer:
        print()
        print("| preset | agent | env steps | Trainer: env steps/s | test steady sum-rate |")
        print("|---|---|---:|---:|---:|")
        for agent in args.agents:
            print(through_trainer(args.preset, agent, args.steps, args.override), flush=True)


if __name__ == "__main__":
    main()
