"""Chapters 10 and 11, control: the linear learners against the table lookup and the oracles.

Trains every method of a table on ``--seeds`` seeds (one stacked run, ``train.seeds``: each
seed exactly its run alone) and scores them with ``evaluate.py``'s own report
(``deepnoma.evaluation.report.evaluate_runs``): the steady-state test sum-rate, its gaps to the
best fixed placement (``oracle_static``) and to the optimal policy (``oracle_vi``, where the
joint MDP is solved), the value the greedy policy loses against value iteration's ``V*``
(averaged over every joint state) and its share of optimal actions. The baselines of a scenario
are solved once and shared by its methods. Tables:

* ``tiny_2uav_low``, ``small_2uav``, ``paper_2uav``, ``n4_uav``: each method at one equal
  budget (``BUDGETS``; the larger presets' are short, far below their presets' budgets);
* ``n_step``: n-step Sarsa against one-step at equal, small budgets on tiny_2uav_low;
* ``off_policy``: the off-policy learners under a uniform behaviour (epsilon = 1), with table
  lookup features on tiny_1uav (``Q*`` representable) and with coarse tiles on tiny_2uav_low,
  with the largest ``|q - Q*|``.

Run folders go to ``<out>/<table>/<method>/s<seed>`` (finished ones are reused); the tables are
printed and written to ``<out>/tables.md`` and ``<out>/tables.json``::

    python benchmarks/approximation_control.py                       # every table (about an hour)
    python benchmarks/approximation_control.py --tables n_step --seeds 3
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
import time
from pathlib import Path
from typing import Any

import torch

from deepnoma.config import load_config
from deepnoma.evaluation.report import BaselinesAhead, evaluate_runs, plus_minus, summary_rows
from deepnoma.training.stacked import StackedTrainer

SARSA = "agents.linear_sarsa"

# (label, agent, overrides) per table; every method of a table trains on the same budget.
CHAPTER_METHODS: list[tuple[str, str, tuple[str, ...]]] = [
    ("table lookup: central_q (Q-learning)", "central_q", ()),
    ("Sarsa, differential, n = 1 (10.3)", "linear_sarsa", ()),
    ("Sarsa, differential, n = 4 (10.5)", "linear_sarsa", (f"{SARSA}.n_steps=4",)),
    ("Sarsa, discounted, n = 1 (10.1)", "linear_sarsa", (f"{SARSA}.variant=discounted",)),
    (
        "Sarsa, discounted, n = 4 (10.2)",
        "linear_sarsa",
        (f"{SARSA}.variant=discounted", f"{SARSA}.n_steps=4"),
    ),
    ("semi-gradient Q-learning (11.1-11.3)", "linear_q", ()),
    ("Greedy-GQ (Maei et al. 2010)", "greedy_gq", ()),
]
# n4_uav: no joint table fits (1e14 entries); the per-UAV tables are the tabular method there.
N4_METHODS = [("per-UAV tables: decentral_q", "decentral_q", ()), *CHAPTER_METHODS[1:]]

# (preset, env steps per seed, copies, slots per batch).
BUDGETS = {
    "tiny_2uav_low": ("tiny_2uav_low", 400_000, 64, 20),
    "small_2uav": ("small_2uav", 400_000, 64, 20),
    "paper_2uav": ("paper_2uav", 2_000_000, 256, 40),
    "n4_uav": ("n4_uav", 2_000_000, 256, 40),
}

UNIFORM = "epsilon.start=1.0 epsilon.end=1.0".split()
COARSE = "features=tiles tile_width=3 n_tilings=1 relative_clip=0 pair_regions=0".split()


def _section(agent: str, keys: list[str]) -> tuple[str, ...]:
    return tuple(f"agents.{agent}.{k}" for k in keys)


def tables() -> dict[str, list[dict[str, Any]]]:
    """Every table: its runs, as dicts of label, preset, agent, overrides, frames, envs, T."""
    out: dict[str, list[dict[str, Any]]] = {}
    for name, (preset, frames, envs, t) in BUDGETS.items():
        methods = N4_METHODS if name == "n4_uav" else CHAPTER_METHODS
        out[name] = [
            {
                "label": label,
                "preset": preset,
                "agent": agent,
                "overrides": list(extra),
                "frames": frames,
                "envs": envs,
                "steps": t,
            }
            for label, agent, extra in methods
        ]
    speed = []
    for frames in (40_000, 100_000):
        for variant in ("discounted", "differential"):
            for n in (1, 2, 4, 8):
                speed.append(
                    {
                        "label": f"Sarsa, {variant}, n = {n}, {frames // 1000}k steps",
                        "preset": "tiny_2uav_low",
                        "agent": "linear_sarsa",
                        "overrides": [f"{SARSA}.variant={variant}", f"{SARSA}.n_steps={n}"],
                        "frames": frames,
                        "envs": 64,
                        "steps": 20,
                    }
                )
    out["n_step"] = speed
    off = []
    for preset, features, what in (
        ("tiny_1uav", [], "one-hot cells (Q* representable)"),
        ("tiny_2uav_low", COARSE, "coarse tiles (3x3 cells, one tiling, no pair features)"),
    ):
        for agent, label in (("linear_q", "semi-gradient Q-learning"), ("greedy_gq", "Greedy-GQ")):
            off.append(
                {
                    "label": f"{label}, {what}",
                    "preset": preset,
                    "agent": agent,
                    "overrides": list(_section(agent, [*UNIFORM, *features, "dtype=float64"])),
                    "frames": 400_000,
                    "envs": 64,
                    "steps": 20,
                }
            )
    out["off_policy"] = off
    return out


def _slug(label: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in label).strip("_")


def train(run: dict[str, Any], out: Path, seeds: int) -> list[Path]:
    """Train (or reuse) ``seeds`` seeds of one method, stacked; their run folders."""
    folder = out / _slug(run["label"])
    dirs = [folder / f"s{s}" for s in range(seeds)]
    if all((d / "metrics.json").is_file() for d in dirs):
        return dirs
    shutil.rmtree(folder, ignore_errors=True)  # a half-trained stack is trained again
    agent, frames = run["agent"], run["frames"]
    cfg = load_config(
        run["preset"],
        [
            f"agent={agent}",
            "seed=0",
            f"train.seeds={seeds}",
            f"train.total_frames={frames}",
            f"train.envs={run['envs']}",
            f"train.steps_per_batch={run['steps']}",
            "train.eval_every=0",
            "train.progress=false",
            f"train.checkpoint_every={10**6}",
            f"agents.{agent}.epsilon.decay_frames={frames // 2}",
            *run["overrides"],
        ],
    )
    start = time.monotonic()
    StackedTrainer(cfg, dirs).run()
    print(f"trained {run['label']} ({seeds} seeds) in {time.monotonic() - start:.0f} s", flush=True)
    return dirs


class _SharedBaselines:
    """``evaluate_runs``' ``ahead``: one solution of a scenario's baselines, a copy per call."""

    done = True

    def __init__(self, scenario: Any, eval_cfg: Any, gamma: float) -> None:
        self.ahead = BaselinesAhead(scenario, eval_cfg, gamma)
        self.solved: Any = None

    def matches(self, scenario: Any, cfg: Any, gamma: float | None) -> bool:
        return self.ahead.matches(scenario, cfg, gamma)

    def result_for(self, scenario: Any, cfg: Any, gamma: float | None) -> Any:
        if not self.matches(scenario, cfg, gamma):
            return None
        if self.solved is None:
            self.solved = self.ahead.result_for(scenario, cfg, gamma)
        return dataclasses.replace(
            self.solved, methods=dict(self.solved.methods), messages=list(self.solved.messages)
        )


def _pct(row: dict[str, Any], ref: str) -> str:
    if f"gap_{ref}" not in row:
        return "-"
    gap = plus_minus(row[f"gap_{ref}"], row[f"gap_{ref}_ci95"], "+.3f")
    return f"{gap} ({row[f'gap_{ref}_pct']:+.2f}%)"


def score(name: str, runs: list[dict[str, Any]], out: Path, seeds: int) -> list[dict[str, Any]]:
    """Train a table's methods and score them with the report; one row per method."""
    rows: list[dict[str, Any]] = []
    shared: dict[str, _SharedBaselines] = {}
    baselines_shown: set[str] = set()
    for run in runs:
        dirs = train(run, out / name, seeds)
        cfg = load_config(str(dirs[0] / "config.yaml"))
        if run["preset"] not in shared:
            shared[run["preset"]] = _SharedBaselines(cfg.scenario, cfg.eval, 0.9)
        ahead = shared[run["preset"]]
        report = evaluate_runs(dirs, cfg.eval, ahead=ahead)  # type: ignore[arg-type]
        found = {r["method"]: r for r in summary_rows(report)}
        if run["preset"] not in baselines_shown:
            baselines_shown.add(run["preset"])
            for method in ("oracle_vi", "oracle_static", "per_slot_bound"):
                if method in found:
                    rows.append({"label": f"{method} ({run['preset']})", **found[method]})
        row = {"label": run["label"], **found[run["agent"]]}
        solution = ahead.solved.solution if ahead.solved is not None else None
        if name == "off_policy" and solution is not None:
            allowed = torch.isfinite(solution.q)
            errors = [
                float((r.agent.joint_q() - solution.q)[allowed].abs().max())
                for r in report.methods[run["agent"]].runs
            ]
            row["q_error_max"] = max(errors)
        rows.append(row)
    return rows


def markdown(name: str, rows: list[dict[str, Any]]) -> str:
    """A table's rows as markdown."""
    off = name == "off_policy"
    head = [
        "method",
        "seeds",
        "steady sum-rate (95% CI)",
        "gap to oracle_static",
        "gap to oracle_vi",
        "value lost vs V* (95% CI)",
        "optimal actions",
        "env steps",
    ]
    if off:
        head.append("max abs(q - Q*)")
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for row in rows:
        learner = row["kind"] == "learner"
        steady = (
            plus_minus(row["steady_sum_rate"], row["ci95"])
            if learner
            else f"{row['steady_sum_rate']:.3f}"
        )
        cells = [
            row["label"],
            str(row["seeds"]),
            steady,
            _pct(row, "oracle_static") if learner else "-",
            _pct(row, "oracle_vi") if learner else "-",
            plus_minus(row["value_loss_vs_vstar"], row["value_loss_vs_vstar_ci95"])
            if "value_loss_vs_vstar" in row
            else "-",
            f"{100 * row['optimal_action_share']:.1f}%" if "optimal_action_share" in row else "-",
            f"{row['env_steps']:,}" if "env_steps" in row else "-",
        ]
        if off:
            cells.append(f"{row['q_error_max']:.2g}" if "q_error_max" in row else "-")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> None:
    everything = tables()
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=Path("runs/approximation_control"))
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--tables", nargs="+", choices=list(everything), default=list(everything))
    args = parser.parse_args()
    torch.set_num_threads(1)
    results: dict[str, list[dict[str, Any]]] = {}
    done = args.out / "tables.json"
    if done.is_file():
        results = json.loads(done.read_text())
    for name in args.tables:
        results[name] = score(name, everything[name], args.out, args.seeds)
        args.out.mkdir(parents=True, exist_ok=True)
        done.write_text(json.dumps(results, indent=1, default=str) + "\n")
    text = "\n\n".join(f"### {name}\n\n{markdown(name, rows)}" for name, rows in results.items())
    (args.out / "tables.md").write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
