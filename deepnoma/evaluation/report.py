"""Compare trained runs and the baselines on the paper's test, against the true optimum.

``evaluate_runs`` loads run folders, runs every learner's greedy policy and every baseline on
the same user draws, and scores them against ``oracle_static`` (the best fixed placement) and
``oracle_vi`` (the optimal policy of the joint MDP, where it is small enough to solve). Where
those are not exact (moving or time-varying users, fading), they are skipped and the table
holds ``per_slot_bound`` instead, labelled as an upper bound (kind ``bound``).
``write_report`` turns the result into a markdown and a CSV table, JSON, the paper's figures (PNG,
and PDF or SVG on request) and, on request, an animation of each learner's test episode.
"""

from __future__ import annotations

import csv
import json
import math
import os
import sys
import threading
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from deepnoma.agents import Agent, make_agent
from deepnoma.agents.central_q import joint_table_policy
from deepnoma.config import Config, ConfigError, EvalConfig, ScenarioConfig
from deepnoma.envs.simulator import NomaSimulator
from deepnoma.errors import CheckpointError, RunDirError
from deepnoma.grid import state_number
from deepnoma.oracles import (
    BOUND_LABEL,
    EVEN_SPLIT_LABEL,
    central_rewards,
    compare_policy_to_optimal,
    compare_to_optimal,
    even_split_bound,
    exactness_problems,
    optimization_placement,
    optimization_sum_rate,
    oracle_static,
    oracle_vi,
    per_slot_bound,
)
from deepnoma.test_scenario import (
    TestResult,
    common_draws,
    policy_joint_actions,
    run_test,
    static_result,
)
from deepnoma.training.run_dir import RunDir

__all__ = [
    "BaselinesAhead",
    "LoadedRun",
    "MethodResult",
    "Report",
    "evaluate_runs",
    "load_run",
    "write_report",
]

# Joint MDPs up to this many (state, joint action) entries are solved by value iteration.
_VI_LIMIT = 5_000_000
# Two-sided 97.5% Student t quantiles for 1..30 degrees of freedom (95% confidence intervals).
_T975 = [
    12.706,
    4.303,
    3.182,
    2.776,
    2.571,
    2.447,
    2.365,
    2.306,
    2.262,
    2.228,
    2.201,
    2.179,
    2.160,
    2.145,
    2.131,
    2.120,
    2.110,
    2.101,
    2.093,
    2.086,
    2.080,
    2.074,
    2.069,
    2.064,
    2.060,
    2.056,
    2.052,
    2.048,
    2.045,
    2.042,
]


def ci95(values: list[float]) -> tuple[float, float]:
    """Mean and half-width of the 95% Student-t confidence interval (0 for one value)."""
    x = np.asarray(values, dtype=np.float64)
    if x.size < 2:
        return float(x.mean()), 0.0
    t = _T975[x.size - 2] if x.size - 1 <= len(_T975) else 1.96
    return float(x.mean()), float(t * x.std(ddof=1) / math.sqrt(x.size))


def wilson95(successes: int, n: int) -> tuple[float, float]:
    """The 95% Wilson score interval of a success rate ``successes / n`` (as fractions).

    Unlike the normal approximation it stays inside [0, 1] and is not empty at 0/n or n/n.
    """
    if n == 0:
        return 0.0, 1.0
    z = 1.959963984540054
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return max(0.0, centre - half), min(1.0, centre + half)


@dataclass
class LoadedRun:
    """A finished run: its config, trained learner, metrics and training curves."""

    path: Path
    cfg: Config
    agent: Agent
    metrics: dict[str, Any]
    curves: dict[str, np.ndarray]


def load_run(run_dir: str | Path) -> LoadedRun:
    """Load a finished run folder written by ``train.py``.

    The learner is restored from the checkpoint its ``metrics.json`` was computed from, so the
    scored weights and the reported training metrics come from the same point.

    Raises:
        RunDirError: If the folder is not a run, the run has not finished (or was resumed past
            its metrics), or one of its files is damaged.
        CheckpointError: If its final checkpoint cannot be read.
    """
    run = RunDir(run_dir)
    cfg = run.read_config()
    metrics, payload, _ = run.read_final()
    sim = NomaSimulator(cfg.scenario, batch_size=1)
    agent = make_agent(cfg, sim, seed=0)
    try:
        agent.load_state_dict(payload["agent"])
    except (KeyError, RuntimeError, TypeError, ValueError) as exc:
        raise CheckpointError(
            f"{run.final_checkpoint()} does not fit the run's config ({type(exc).__name__}: {exc})"
        ) from None
    try:
        with np.load(run.path / run.CURVES) as data:
            curves = {k: data[k] for k in data.files}
    except (OSError, ValueError, EOFError) as exc:
        raise RunDirError(
            f"{run.path / run.CURVES} is missing or damaged ({exc}); finish the run again with "
            f"python train.py resume={run.path}"
        ) from None
    return LoadedRun(run.path, cfg, agent, metrics, curves)


@dataclass
class MethodResult:
    """One method on the test: a learner over its seeds, or a baseline (one "seed")."""

    name: str
    kind: str  # "learner", "baseline" (exact oracles) or "bound" (a labelled upper bound)
    results: list[TestResult]
    runs: list[LoadedRun] = field(default_factory=list)
    optimality: list[dict[str, float]] = field(default_factory=list)
    note: str = ""

    @property
    def steady(self) -> list[float]:
        """Steady-state expected sum-rate of each seed."""
        return [r.steady_state for r in self.results]

    @property
    def best(self) -> int:
        """Index of the seed with the highest steady state (the one figures show)."""
        return int(np.argmax(self.steady))


@dataclass
class Report:
    """Everything ``write_report`` needs."""

    scenario: ScenarioConfig
    eval: EvalConfig
    methods: dict[str, MethodResult]
    reference: dict[str, float]
    notes: list[str] = field(default_factory=list)
    """Lines on references that are not methods (e.g. a loose bound)."""


def _success(cells: np.ndarray, scenario: ScenarioConfig) -> bool | None:
    """One UAV above each cluster at the end of the test (None when clusters != UAVs).

    None too for users that move or vary: the configured clusters are not where users are.
    """
    clusters = scenario.users.clusters
    if len(clusters) != scenario.n_uavs or not scenario.users.is_static:
        return None
    inside = [
        sum(c.x[0] <= x <= c.x[1] and c.y[0] <= y <= c.y[1] for x, y in cells.tolist())
        for c in clusters
    ]
    return all(k == 1 for k in inside)


_Baselines = tuple[dict[str, "MethodResult"], Any, dict[str, tuple[float, str]]]
"""What ``_baselines`` gives: the methods by name, the VI solution and references by name."""


def _baselines(
    scenario: ScenarioConfig, cfg: EvalConfig, draws: torch.Tensor, gamma: float | None
) -> _Baselines:
    """The baselines on the test draws, the VI solution (or None) and references by name.

    References that are no method (``even_split_bound``) come as ``name -> (steady value,
    label)``.
    """
    sim = NomaSimulator(scenario, batch_size=1)
    methods: dict[str, MethodResult] = {}
    flat = draws.reshape(-1, draws.shape[-1])
    problems = exactness_problems(sim)
    if problems:
        print(f"exact baselines skipped ({'; '.join(problems)}); computing per_slot_bound")
        try:
            bound = per_slot_bound(sim, draws)
        except ConfigError as err:
            print(f"per_slot_bound skipped: {err}")
            try:
                loose = even_split_bound(sim, draws)
            except ConfigError as err2:
                print(f"even_split_bound skipped: {err2}")
                return methods, None, {}
            steady = float(loose.mean(0)[-cfg.steady_slots :].mean())
            return methods, None, {"even_split_bound": (steady, EVEN_SPLIT_LABEL)}
        cells = torch.cat([bound.cells[:1], bound.cells]).numpy()
        result = TestResult(
            reward=bound.per_draw.numpy(),
            cells=cells,
            collisions=np.zeros(cfg.slots, dtype=bool),
            steady_slots=cfg.steady_slots,
        )
        note = f"{BOUND_LABEL}; bounds every policy (cells: best single placement per slot)"
        methods["per_slot_bound"] = MethodResult("per_slot_bound", "bound", [result], note=note)
        return methods, None, {}
    try:
        placement = optimization_placement(sim)
        reward = optimization_sum_rate(sim, draws, placement)
        methods["optimization"] = MethodResult(
            "optimization",
            "baseline",
            [static_result(reward, placement.cells.numpy(), cfg.slots, cfg.steady_slots)],
            note="eq. 14 cells, fixed user sets (eqs. 15-16), in place from slot 0",
        )
    except ValueError as err:  # e.g. fewer clusters than UAVs
        print(f"optimization baseline skipped: {err}")
    best = oracle_static(sim, seed=cfg.seed + 1)
    reward = central_rewards(sim, best.index.unsqueeze(0), flat)[0].view(draws.shape[:-1])
    methods["oracle_static"] = MethodResult(
        "oracle_static",
        "baseline",
        [static_result(reward, best.cells.numpy(), cfg.slots, cfg.steady_slots)],
        note=f"{best.label} fixed placement ({best.method}), in place from slot 0",
    )
    solution = None
    if gamma is not None and sim.joint_fits:
        size = sim.n_cells**sim.n_uavs * sim.n_actions**sim.n_uavs
        if size <= _VI_LIMIT:
            solution = oracle_vi(sim, gamma=gamma, seed=cfg.seed + 2)
            policy = joint_table_policy(solution.q, sim.n_uavs, sim.n_actions)
            methods["oracle_vi"] = MethodResult(
                "oracle_vi",
                "baseline",
                [run_test(policy, scenario, cfg, draws)],
                note=f"optimal policy of the joint MDP (value iteration, gamma={gamma:g})",
            )
    return methods, solution, {}


class BaselinesAhead:
    """The baselines of one scenario, test and discount, solved in a background thread.

    They depend on no run, so ``python reproduce.py`` starts them before the training jobs.
    The thread runs at the lowest scheduling priority (nice 19) on one torch thread: while the
    jobs keep every core busy it takes next to nothing from them, and it gets the cores they
    leave idle as they finish, instead of running after the last one. ``evaluate_runs`` takes
    the result for runs of the same scenario, test and discount (the same computation, so the
    same numbers) and solves anew otherwise. Start it with ``start``, which gives None where
    a thread's priority cannot be lowered on its own (off Linux): there the baselines are
    solved after the training, as without it.

    Args:
        scenario: The scenario of the runs to come.
        cfg: Their test (``eval`` section).
        gamma: The discount of the first run's learner (value iteration's).
    """

    def __init__(self, scenario: ScenarioConfig, cfg: EvalConfig, gamma: float | None) -> None:
        self.key = (scenario, cfg, gamma)
        self._done = threading.Event()
        self._result: _Baselines | None = None
        self._error: BaseException | None = None
        # A daemon: an interrupted reproduction exits without waiting for the baselines.
        thread = threading.Thread(target=self._solve, name="deepnoma-baselines", daemon=True)
        thread.start()

    @classmethod
    def start(
        cls, scenario: ScenarioConfig, cfg: EvalConfig, gamma: float | None
    ) -> BaselinesAhead | None:
        """Start solving, where a thread can yield to the training (Linux); else None."""
        if not sys.platform.startswith("linux"):
            return None
        return cls(scenario, cfg, gamma)

    def _solve(self) -> None:
        try:
            # On Linux a thread id names that thread alone (not the process) here.
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), 19)
        except OSError:
            pass
        try:
            # No intra-op helpers at normal priority. The setting is the process's (torch's
            # count, MKL's): the evaluation after the sweep then also runs on one thread, the
            # project's default (runtime.threads).
            torch.set_num_threads(1)
            scenario, cfg, gamma = self.key
            self._result = _baselines(scenario, cfg, common_draws(scenario, cfg), gamma)
        except BaseException as err:  # re-raised by result_for, in the caller's thread
            self._error = err
        finally:
            self._done.set()

    @property
    def done(self) -> bool:
        """Whether the thread has finished."""
        return self._done.is_set()

    def matches(self, scenario: ScenarioConfig, cfg: EvalConfig, gamma: float | None) -> bool:
        """Whether these are the baselines of ``scenario``, ``cfg`` and ``gamma``."""
        return (scenario, cfg, gamma) == self.key

    def result_for(
        self, scenario: ScenarioConfig, cfg: EvalConfig, gamma: float | None
    ) -> _Baselines | None:
        """The baselines, once solved, if they are those of ``scenario``, ``cfg`` and ``gamma``.

        None for others, and once taken (the caller adds its runs to the methods).
        """
        if not self.matches(scenario, cfg, gamma):
            return None
        self._done.wait()
        if self._error is not None:
            raise self._error
        result, self._result = self._result, None  # the caller adds to its methods
        return result


def evaluate_runs(
    run_dirs: list[str | Path],
    eval_cfg: EvalConfig | None = None,
    ahead: BaselinesAhead | None = None,
) -> Report:
    """Evaluate runs (of one scenario) and the baselines on the same test draws.

    Args:
        run_dirs: Finished run folders; learners of the same name are seeds of one method.
        eval_cfg: The test; the first run's ``eval`` section when None.
        ahead: Baselines started earlier (``BaselinesAhead``), taken if they match the runs.

    Raises:
        ConfigError: For no runs, an unfinished run, or runs of different scenarios.
    """
    if not run_dirs:
        raise ConfigError("give at least one run folder (e.g. runs/paper_2uav/central_q/*)")
    runs = [load_run(d) for d in tqdm(run_dirs, desc="loading runs", disable=len(run_dirs) < 2)]
    scenario = runs[0].cfg.scenario
    for run in runs[1:]:
        if run.cfg.scenario != scenario:
            raise ConfigError(
                f"{run.path} is a run of scenario {run.cfg.scenario.name!r}, {runs[0].path} of "
                f"{scenario.name!r} (or of a different version of it): evaluate them separately"
            )
    cfg = eval_cfg or runs[0].cfg.eval
    draws = common_draws(scenario, cfg)
    gammas = {r.cfg.agent_config.gamma for r in runs}
    gamma = runs[0].cfg.agent_config.gamma
    if len(gammas) > 1:
        print(f"runs use several discounts {sorted(gammas)}; oracle_vi uses gamma={gamma}")
    solved = None
    if ahead is not None and ahead.matches(scenario, cfg, gamma):
        if not ahead.done:
            print("finishing the baselines (started with the training)", flush=True)
        solved = ahead.result_for(scenario, cfg, gamma)
    if solved is None:
        print("solving the baselines (optimization, oracle_static, oracle_vi)", flush=True)
        solved = _baselines(scenario, cfg, draws, gamma)
    methods, solution, extra = solved
    for run in tqdm(runs, desc="scoring runs", unit="run", disable=len(runs) < 2):
        name = run.cfg.agent
        method = methods.setdefault(name, MethodResult(name, "learner", []))
        method.runs.append(run)
        method.results.append(run_test(run.agent.greedy_policy(), scenario, cfg, draws))
        if solution is not None:
            # A joint table is scored by its own greedy choice (ties to the lowest joint
            # action); any other learner by the actions its greedy policy takes everywhere.
            method.optimality.append(
                compare_to_optimal(solution, run.agent.joint_q())
                if run.agent.has_joint_q
                else compare_policy_to_optimal(
                    solution, policy_joint_actions(run.agent.greedy_policy(), scenario)
                )
            )
    reference = {
        k: methods[k].results[0].steady_state
        for k in ("oracle_static", "oracle_vi", "per_slot_bound")
        if k in methods
    }
    notes = []
    for name, (value, label) in extra.items():
        reference[name] = value
        notes.append(f"{name}: {label} (steady state {value:.3f}; not a method)")
    return Report(scenario, cfg, methods, reference, notes)


def _cells_text(result: TestResult, ny: int) -> str:
    states = state_number(torch.as_tensor(result.cells[-1]), ny).tolist()
    return ", ".join(str(s) for s in states)


def summary_rows(report: Report) -> list[dict[str, Any]]:
    """One row per method: final cells, steady state, success, gaps, optimality, cost."""
    ny = report.scenario.grid.ny
    rows = []
    for m in report.methods.values():
        mean, half = ci95(m.steady)
        if m.kind != "learner":
            half = 1.96 * m.results[0].steady_state_std_error
        finals = Counter(_cells_text(r, ny) for r in m.results)
        cells, count = finals.most_common(1)[0]
        successes = [_success(r.cells[-1], report.scenario) for r in m.results]
        row: dict[str, Any] = {
            "method": m.name,
            "kind": m.kind,
            "seeds": len(m.results) if m.kind == "learner" else "-",
            "final_states": cells if len(finals) == 1 else f"{cells} ({count}/{len(m.results)})",
            "steady_sum_rate": mean,
            "ci95": half,
            "success": (None if successes[0] is None else f"{sum(successes)}/{len(successes)}"),
            "success_ci95": (
                None if successes[0] is None else wilson95(sum(successes), len(successes))
            ),
            "collision_slots": float(np.mean([r.collisions.mean() for r in m.results])),
        }
        for ref, value in report.reference.items():
            gaps = [value - s for s in m.steady]
            g, gh = ci95(gaps)
            row[f"gap_{ref}"] = g
            row[f"gap_{ref}_ci95"] = gh if m.kind == "learner" else 0.0
            row[f"gap_{ref}_pct"] = 100.0 * g / value
        if m.optimality:
            loss, loss_half = ci95([o["mean_value_loss"] for o in m.optimality])
            row["value_loss_vs_vstar"], row["value_loss_vs_vstar_ci95"] = loss, loss_half
            row["optimal_action_share"] = ci95([o["optimal_action_share"] for o in m.optimality])[0]
        if m.runs:
            row["train_wall_time_s"] = float(np.mean([r.metrics["wall_time_s"] for r in m.runs]))
            row["env_steps"] = int(np.mean([r.metrics["env_steps"] for r in m.runs]))
        rows.append(row)
    return rows


def _success_text(row: dict[str, Any]) -> str:
    if row["success"] is None:
        return "-"
    if row["kind"] != "learner":
        return row["success"]
    lo, hi = row["success_ci95"]
    return f"{row['success']} ({100 * lo:.0f}-{100 * hi:.0f}%)"


def _value_loss_text(row: dict[str, Any]) -> str:
    if "value_loss_vs_vstar" not in row:
        return "-"
    half = row["value_loss_vs_vstar_ci95"]
    return f"{row['value_loss_vs_vstar']:.3f}" + (f" ± {half:.3f}" if half else "")


def _markdown(rows: list[dict[str, Any]], report: Report) -> str:
    refs = list(report.reference)
    head = ["method", "seeds", "final states", "steady-state sum-rate (95% CI)", "success (95% CI)"]
    head += [f"gap to {r}" for r in refs]
    head += ["value lost vs V*", "optimal actions", "train time (s)", "env steps"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for row in rows:
        cells = [
            # A bound is not a method anyone can run: say so where its number is read.
            f"{row['method']} (upper bound)" if row["kind"] == "bound" else row["method"],
            str(row["seeds"]),
            row["final_states"],
            f"{row['steady_sum_rate']:.3f} ± {row['ci95']:.3f}",
            _success_text(row),
        ]
        for r in refs:
            cells.append(
                f"{row[f'gap_{r}']:+.3f} ± {row[f'gap_{r}_ci95']:.3f} ({row[f'gap_{r}_pct']:+.2f}%)"
                if row["kind"] == "learner"
                else f"{row[f'gap_{r}']:+.3f} ({row[f'gap_{r}_pct']:+.2f}%)"
            )
        cells.append(_value_loss_text(row))
        cells.append(
            f"{100 * row['optimal_action_share']:.1f}%" if "optimal_action_share" in row else "-"
        )
        cells.append(f"{row['train_wall_time_s']:.1f}" if "train_wall_time_s" in row else "-")
        cells.append(f"{row['env_steps']:,}" if "env_steps" in row else "-")
        lines.append("| " + " | ".join(cells) + " |")
    s, e = report.scenario, report.eval
    lines.append("")
    lines.append(
        f"Test: {s.name}, start {s.test_start}, greedy, {e.slots} slots, expectation over "
        f"{e.draws} common user draws (seed {e.seed}); steady state = mean of the last "
        f"{e.steady_slots} slots. Gaps are reference minus method (positive: below the "
        "reference); learners' CIs are over seeds, baselines' over draws."
    )
    for m in report.methods.values():
        if m.note:
            lines.append(f"- {m.name}: {m.note}")
    lines.extend(f"- {note}" for note in report.notes)
    return "\n".join(lines) + "\n"


def _labels(names: list[str]) -> dict[str, str]:
    """Each method's readable label (``figures.method_label``), its raw name where two clash."""
    from deepnoma.evaluation.figures import method_label

    labels = {n: method_label(n) for n in names}
    clashes = {label for label in labels.values() if list(labels.values()).count(label) > 1}
    return {n: (n if label in clashes else label) for n, label in labels.items()}


def write_report(
    report: Report,
    out: str | Path,
    tensorboard: bool = True,
    formats: Sequence[str] = ("png",),
    animations: bool = False,
) -> dict[str, Path]:
    """Write ``table.md``, ``table.csv``, ``results.json``, the figures and animations into ``out``.

    Figures are titled for people (``figures.scenario_title``, ``figures.method_label``) and
    written once per format of ``formats``; with ``animations``, each learner's test episode
    (its best seed's, as in its trajectory figure) is also written as
    ``animation_<method>.gif`` (and ``.mp4`` where ffmpeg is installed), see
    ``deepnoma.evaluation.animation``. With ``tensorboard``, ``out/tb`` gets the figures as
    images, the table as text and each animation as an animated image
    (``animation/<method>``). Nothing outside ``out`` is written: the run folders the report
    was made from are only read.

    Args:
        report: What ``evaluate_runs`` returned.
        out: The folder (created).
        tensorboard: Also write ``out/tb``.
        formats: Figure formats, from ``figures.FIGURE_FORMATS`` (``("png", "pdf", "svg")``);
            the default, PNG only, is what ``reproduce.py`` writes.
        animations: Write one animation per learner (``evaluate.py`` does by default;
            ``write_report``'s default keeps ``reproduce.py``'s output as it was).

    Returns:
        Name -> path of every file written: ``"table.md"``, ..., each figure's PNG by its name
        (``"fig1_trajectory_central_q"``) and its other formats as ``"<name>.<format>"``, each
        animation as ``"animation_<method>"`` (and ``"animation_<method>.mp4"``).

    Raises:
        ValueError: For an unknown format in ``formats`` (before anything is written).
    """
    from deepnoma.evaluation import figures

    fmts = figures.parse_formats(formats)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rows = summary_rows(report)
    files = {"table.md": out / "table.md", "table.csv": out / "table.csv"}
    files["table.md"].write_text(_markdown(rows, report))
    keys = sorted({k for row in rows for k in row}, key=lambda k: (k != "method", k))
    with files["table.csv"].open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=keys)
        writer.writeheader()
        writer.writerows(rows)
    per_slot = {
        name: {
            "expected": [r.expected.tolist() for r in m.results],
            "cells": [r.cells.tolist() for r in m.results],
        }
        for name, m in report.methods.items()
    }
    files["results.json"] = out / "results.json"
    files["results.json"].write_text(json.dumps({"rows": rows, "per_slot": per_slot}, indent=1))

    s, methods = report.scenario, report.methods
    scenario = figures.scenario_title(s)
    label = _labels([*methods, *report.reference])
    figs: dict[str, Any] = {}
    paper = {"central_q": ("fig1", "fig2"), "decentral_q": ("fig4", "fig5")}
    for name, m in methods.items():
        if m.kind != "learner":
            continue
        traj_fig, ret_fig = (f"{fig}_" for fig in paper[name]) if name in paper else ("", "")
        best = m.best
        figs[f"{traj_fig}trajectory_{name}"] = figures.plot_trajectories(
            s,
            {f"{label[name]} (seed {m.runs[best].cfg.seed})": m.results[best].cells},
            title=f"{scenario}: path after learning, {label[name]}",
        )
        curves = [(r.curves["episode"], r.curves["episode_return"]) for r in m.runs]
        if all(len(c[0]) for c in curves):
            figs[f"{ret_fig}returns_{name}"] = figures.plot_episode_returns(
                {label[name]: curves},
                title=f"{scenario}: cumulative reward per episode, {label[name]}",
            )

    def slot_panel(names: list[str]) -> dict[str, dict[str, np.ndarray]]:
        panel = {}
        for n in names:
            if n in methods:
                res = methods[n].results
                panel[label[n]] = {
                    "expected": np.mean([r.expected for r in res], 0),
                    "realization": res[0].reward[0],
                }
        return panel

    fig3 = slot_panel(["central_q", "optimization"])
    if fig3:  # neither the paper's learner nor its baseline is here on some scenarios
        figs["fig3_sum_rate_central_vs_optimization"] = figures.plot_slot_rewards(
            fig3, title=f"{scenario}: sum-rate per slot"
        )
    figs["fig6_sum_rate_all_methods"] = figures.plot_slot_rewards(
        slot_panel(list(methods)), title=f"{scenario}: sum-rate per slot, all methods"
    )
    learning = {
        label[name]: [
            {
                "frames": r.curves["eval_frames"],
                "wall_time": r.curves["eval_wall_time"],
                "value": r.curves["eval_steady"],
            }
            for r in m.runs
        ]
        for name, m in methods.items()
        if m.runs and all(len(r.curves["eval_frames"]) > 1 for r in m.runs)
    }
    if learning:
        # References keep their registry name too: the table's gap columns are named by it.
        figs["learning_curves"] = figures.plot_learning_curves(
            learning,
            title=f"{scenario}: test steady-state sum-rate while training",
            reference={
                (k if label[k] == k else f"{label[k]} ({k})"): v
                for k, v in report.reference.items()
            },
        )
    for name, fig in figs.items():
        written = figures.save_figure(fig, out / name, fmts, dpi=110, bbox_inches="tight")
        for fmt, path in zip(fmts, written, strict=True):
            files[name if fmt == "png" else f"{name}.{fmt}"] = path
    gifs = _write_animations(report, out, label, scenario, files) if animations else {}
    if tensorboard:
        from torch.utils.tensorboard import SummaryWriter

        from deepnoma.evaluation.animation import add_encoded_image, add_gif

        writer = SummaryWriter(log_dir=str(out / "tb"))
        for name, fig in figs.items():
            if "png" in fmts:  # the PNG as written, not the figure rendered once more
                png = files[name].read_bytes()
                add_encoded_image(writer, f"report/{name}", png, "PNG", global_step=0)
            else:
                writer.add_figure(f"report/{name}", fig, global_step=0)
        writer.add_text("report/table", files["table.md"].read_text())
        for name, gif in gifs.items():
            add_gif(writer, f"animation/{name}", gif.read_bytes(), global_step=0)
        writer.close()
    return files


def _write_animations(
    report: Report, out: Path, label: dict[str, str], scenario: str, files: dict[str, Path]
) -> dict[str, Path]:
    """One animation per learner (its best seed) into ``out``; adds them to ``files``.

    Returns:
        Learner name -> its GIF.
    """
    from deepnoma.evaluation.animation import slot_demand_maps, write_animation

    s = report.scenario
    learners = {n: m for n, m in report.methods.items() if m.kind == "learner"}
    if not learners:
        return {}
    maps = slot_demand_maps(s, report.eval)  # shared: every method saw the same users
    gifs = {}
    for name, m in learners.items():
        best = m.best
        result = m.results[best]
        written = write_animation(
            s,
            result.cells,
            out / f"animation_{name}.gif",
            sum_rate=result.expected,
            demand=maps,
            collisions=result.collisions,
            title=f"{scenario}: {label[name]} (seed {m.runs[best].cfg.seed}), test episode",
        )
        files[f"animation_{name}"] = gifs[name] = written.gif
        if written.mp4 is not None:
            files[f"animation_{name}.mp4"] = written.mp4
    return gifs
