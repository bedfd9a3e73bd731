"""Golden state hashes: every learner's state after a short run, to show a refactor kept the bits.

Not a test module: ``python tests/golden.py`` prints one line per case; ``--check FILE`` compares
against a file it wrote before (``--write FILE``). The hashes are of CPU bits (torch's build and
the CPU's vector unit can change them), so they are a tool for one machine, before and after a
change, not a test for every machine.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import tempfile
from pathlib import Path

import torch

from deepnoma.config import load_config
from deepnoma.training.stacked import StackedTrainer
from deepnoma.training.trainer import Trainer

torch.set_num_threads(1)

TABULAR = ["central_q", "decentral_q", "independent_q", "linear_sarsa"]
DEEP = ["dqn", "idqn", "vdn", "qmix"]


def digest(tree) -> str:
    """sha256 of every tensor (and number) in a nested state, keys sorted."""
    h = hashlib.sha256()

    def walk(x, path):
        if isinstance(x, torch.Tensor):
            h.update(path.encode())
            h.update(x.detach().cpu().contiguous().numpy().tobytes())
        elif isinstance(x, dict):
            for k in sorted(x, key=str):
                walk(x[k], f"{path}.{k}")
        elif isinstance(x, (list, tuple)):
            for i, v in enumerate(x):
                walk(v, f"{path}[{i}]")
        elif isinstance(x, (int, float, bool, str)) or x is None:
            h.update(f"{path}={x!r}".encode())

    walk(tree, "")
    return h.hexdigest()[:16]


def overrides(agent: str, frames: int, envs: int, extra: list[str]) -> list[str]:
    return [
        f"agent={agent}",
        f"train.total_frames={frames}",
        f"train.envs={envs}",
        "train.progress=false",
        "train.eval_every=0",
        "eval.draws=8",
        *extra,
    ]


def single(agent: str, frames: int, envs: int, extra: list[str], seed: int = 0) -> str:
    cfg = load_config("paper_2uav", [*overrides(agent, frames, envs, extra), f"seed={seed}"])
    with tempfile.TemporaryDirectory() as tmp:
        trainer = Trainer(cfg, Path(tmp) / "run")
        metrics = trainer.run()
        state = {"tables": trainer.agent.tables(), "steady": metrics["test_steady_sum_rate"]}
        gens = [g.get_state() for g in trainer.agent.generators()]
        return digest({"state": state, "gens": gens})


def stacked(agent: str, frames: int, envs: int, extra: list[str], k: int = 2) -> list[str]:
    cfg = load_config("paper_2uav", [*overrides(agent, frames, envs, extra), f"train.seeds={k}"])
    with tempfile.TemporaryDirectory() as tmp:
        trainer = StackedTrainer(cfg, [Path(tmp) / f"s{i}" for i in range(k)])
        results = trainer.run()
        out = []
        for member, metrics in zip(trainer.members, results, strict=True):
            k = member.member
            state = {"tables": member.agent.tables(k), "steady": metrics["test_steady_sum_rate"]}
            gens = [g.get_state() for g in member.agent.generators(k)]
            out.append(digest({"state": state, "gens": gens}))
        return out


def cases() -> dict[str, str]:
    out: dict[str, str] = {}
    for agent in TABULAR:
        out[f"{agent}/batched"] = single(agent, 409_600, 1024, [])
        out[f"{agent}/sequential"] = single(agent, 3_000, 1, [f"agents.{agent}.mode=sequential"])
        for i, h in enumerate(stacked(agent, 81_920, 1024, [], k=2)):
            out[f"{agent}/stacked{i}"] = h
        out[f"{agent}/seed1"] = single(agent, 81_920, 1024, [], seed=1)
    for agent in DEEP:
        out[f"{agent}/batched"] = single(agent, 4_800, 256, [])
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--write", type=Path)
    parser.add_argument("--check", type=Path)
    args = parser.parse_args()
    found = cases()
    for name, h in found.items():
        print(f"{name:32s} {h}")
    if args.write:
        args.write.write_text(json.dumps(found, indent=1) + "\n")
    if args.check:
        want = json.loads(args.check.read_text())
        bad = [n for n in want if found.get(n) != want[n]]
        for n in bad:
            print(f"DIFFERS: {n}: {want[n]} -> {found.get(n)}")
        return 1 if bad else 0
    return 0


if __name__ == "__main__":
    sys.exit(main())
