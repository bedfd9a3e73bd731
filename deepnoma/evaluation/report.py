"""Compare trained runs and the baselines on the paper's test, against the true optimum.

Prediction runs (``kind = "prediction"`` learners) are not tested: they are reported by the
exact value errors they saved, in a table of their own (``prediction_report``).

``evaluate_runs`` loads run folders, runs every learner's greedy policy and every baseline on
the same user draws, and scores them against ``oracle_static`` (the best fixed placement) and
``oracle_vi`` (the optimal policy of the joint MDP, where it is small enough to solve). Where
those are not exact (moving or time-varying users, fading), they are skipped and the table
holds ``per_slot_bound`` instead, labelled as an upper bound (kind ``bound``).
The masked random policy runs the same test: it is the 0 of the normalized scores that
``aggregate`` summarizes over seeds (IQM, median, mean, optimality gap, performance profiles,
probability of improvement; ``deepnoma.stats``). ``write_report`` turns the result
into ``report.md`` (tables, and each figure with its caption), markdown and CSV tables, JSON,
the figures at ``eval.figure_width`` (PNG, and PDF or SVG on request) and, on request, an
animation of each learner's test episode.
"""

from __future__ import annotations

import csv
import itertools
import json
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

from deepnoma import stats
from deepnoma.agents import AGENTS, Agent
from deepnoma.agents.central_q import joint_table_policy
from deepnoma.agents.finished_run import restore_learner
from deepnoma.config import Config, ConfigError, EvalConfig, ScenarioConfig
from deepnoma.envs.simulator import NomaSimulator
from deepnoma.errors import RunDirError
from deepnoma.evaluation.prediction_report import (
    PredictionMethod,
    prediction_markdown,
    prediction_methods,
    prediction_rows,
    value_error_figure,
)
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
from deepnoma.policies import MaskedRandomPolicy
from deepnoma.progress import progress_bar
from deepnoma.test_scenario import (
    TestResult,
    common_draws,
    policy_joint_actions,
    run_test,
    static_result,
)

__all__ = [
    "NORMALIZATION_ANCHORS",
    "Aggregate",
    "BaselinesAhead",
    "LoadedRun",
    "MethodResult",
    "Report",
    "ReportFigure",
    "aggregate",
    "evaluate_runs",
    "load_run",
    "plus_minus",
    "report_figures",
    "write_report",
]

# Joint MDPs up to this many (state, joint action) entries are solved by value iteration.
_VI_LIMIT = 5_000_000
# The normalized scores' "1": the first of these the report has (0 is the random policy).
NORMALIZATION_ANCHORS = ("oracle_static", "oracle_vi", "per_slot_bound", "even_split_bound")
_EXACT_ANCHORS = ("oracle_static", "oracle_vi")


@dataclass
class LoadedRun:
    """A finished run: its config, trained learner, metrics and training curves."""

    path: Path
    cfg: Config
    agent: Agent
    metrics: dict[str, Any]
    curves: dict[str, np.ndarray]


def load_run(run_dir: str | Path) -> LoadedRun:
    """Load a finished run folder written by ``train.py``: its learner and its curves.

    The learner comes from ``deepnoma.agents.finished_run.restore_learner`` (the checkpoint
    its ``metrics.json`` was computed from).

    Raises:
        RunDirError: As ``restore_learner``, or if ``curves.npz`` is missing or damaged.
        CheckpointError: As ``restore_learner``.
    """
    restored = restore_learner(run_dir)
    run, cfg, agent, metrics = restored.run, restored.cfg, restored.agent, restored.metrics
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
    random: TestResult | None = None
    """The masked random policy on the test: the 0 of the normalized scores (``aggregate``)."""
    prediction: dict[str, PredictionMethod] = field(default_factory=dict)
    """The prediction runs by method (``prediction_report``), scored apart from the test."""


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


@dataclass
class _Baselines:
    """What ``_baselines`` gives."""

    methods: dict[str, MethodResult]
    """The baselines (and bound) by name."""
    solution: Any
    """The value-iteration solution, or None."""
    extra: dict[str, tuple[float, str]]
    """References that are no method: name -> (steady value, label)."""
    random: TestResult | None
    """The masked random policy on the test draws."""
    messages: list[str] = field(default_factory=list)
    """What was skipped and why, printed by ``evaluate_runs`` (not by a background thread)."""


def _exact_plan(sim: NomaSimulator, gamma: float | None) -> list[str]:
    """The exact baselines ``_baselines`` will try, in order."""
    plan = ["optimization", "oracle_static"]
    if gamma is not None and sim.joint_fits:
        if sim.n_cells**sim.n_uavs * sim.n_actions**sim.n_uavs <= _VI_LIMIT:
            plan.append("oracle_vi")
    return plan


def _bounds(
    sim: NomaSimulator, cfg: EvalConfig, draws: torch.Tensor, out: _Baselines, step: Any
) -> None:
    """``per_slot_bound`` into ``out.methods``, or ``even_split_bound`` into ``out.extra``."""
    step("per_slot_bound")
    try:
        bound = per_slot_bound(sim, draws)
    except ConfigError as err:
        out.messages.append(f"per_slot_bound skipped: {err}")
        step("even_split_bound")
        try:
            loose = even_split_bound(sim, draws)
        except ConfigError as err2:
            out.messages.append(f"even_split_bound skipped: {err2}")
            return
        steady = float(loose.mean(0)[-cfg.steady_slots :].mean())
        out.extra["even_split_bound"] = (steady, EVEN_SPLIT_LABEL)
        return
    cells = torch.cat([bound.cells[:1], bound.cells]).numpy()
    result = TestResult(
        reward=bound.per_draw.numpy(),
        cells=cells,
        collisions=np.zeros(cfg.slots, dtype=bool),
        steady_slots=cfg.steady_slots,
    )
    note = f"{BOUND_LABEL}; bounds every policy (cells: best single placement per slot)"
    out.methods["per_slot_bound"] = MethodResult("per_slot_bound", "bound", [result], note=note)


def _exact(
    sim: NomaSimulator,
    scenario: ScenarioConfig,
    cfg: EvalConfig,
    draws: torch.Tensor,
    gamma: float | None,
    out: _Baselines,
    step: Any,
) -> None:
    """The exact baselines of ``_exact_plan`` into ``out``."""
    flat = draws.reshape(-1, draws.shape[-1])
    step("optimization")
    try:
        placement = optimization_placement(sim)
        reward = optimization_sum_rate(sim, draws, placement)
        out.methods["optimization"] = MethodResult(
            "optimization",
            "baseline",
            [static_result(reward, placement.cells.numpy(), cfg.slots, cfg.steady_slots)],
            note="eq. 14 cells, fixed user sets (eqs. 15-16), in place from slot 0",
        )
    except ValueError as err:  # e.g. fewer clusters than UAVs
        out.messages.append(f"optimization baseline skipped: {err}")
    step("oracle_static")
    best = oracle_static(sim, seed=cfg.seed + 1)
    reward = central_rewards(sim, best.index.unsqueeze(0), flat)[0].view(draws.shape[:-1])
    out.methods["oracle_static"] = MethodResult(
        "oracle_static",
        "baseline",
        [static_result(reward, best.cells.numpy(), cfg.slots, cfg.steady_slots)],
        note=f"{best.label} fixed placement ({best.method}), in place from slot 0",
    )
    if "oracle_vi" in _exact_plan(sim, gamma):
        step("oracle_vi")
        assert gamma is not None  # in the plan only with a discount
        out.solution = oracle_vi(sim, gamma=gamma, seed=cfg.seed + 2)
        policy = joint_table_policy(out.solution.q, sim.n_uavs, sim.n_actions)
        out.methods["oracle_vi"] = MethodResult(
            "oracle_vi",
            "baseline",
            [run_test(policy, scenario, cfg, draws)],
            note=f"optimal policy of the joint MDP (value iteration, gamma={gamma:g})",
        )


def _baselines(
    scenario: ScenarioConfig,
    cfg: EvalConfig,
    draws: torch.Tensor,
    gamma: float | None,
    progress: bool = False,
) -> _Baselines:
    """The baselines on the test draws, the VI solution (or None), references and the random policy.

    Exact baselines (``optimization``, ``oracle_static``, ``oracle_vi`` where the joint MDP is
    small enough) where the scenario allows them, else ``per_slot_bound`` (or the loose
    ``even_split_bound``, a reference that is no method); in every case the masked random
    policy (``MaskedRandomPolicy`` seeded by ``eval.seed + 3``), the 0 of the normalized
    scores. With ``progress``, a bar names each one as it is solved.
    """
    sim = NomaSimulator(scenario, batch_size=1)
    out = _Baselines({}, None, {}, None)
    problems = exactness_problems(sim)
    if problems:
        out.messages.append(
            f"exact baselines skipped ({'; '.join(problems)}); computing per_slot_bound"
        )
        total = 2
    else:
        total = len(_exact_plan(sim, gamma)) + 1
    # Off a terminal, a plain line as each baseline starts (every_s=0): they take seconds each.
    with progress_bar(
        total,
        "baselines",
        unit="step",
        enabled=progress,
        unit_scale=False,
        every_s=0.0,
        rate=False,  # the steps take from milliseconds to minutes
    ) as bar:
        started: list[str] = []

        def step(name: str) -> None:
            assert bar.total is not None  # made with a total, only raised here
            if bar.n >= bar.total - (1 if started else 0):  # a fallback step (even_split_bound)
                bar.total = bar.n + 1 + (1 if started else 0)
            bar.set_postfix_str(f"solving {name}", refresh=False)
            if started:
                bar.update()
            else:
                bar.refresh()
            started.append(name)

        if problems:
            _bounds(sim, cfg, draws, out, step)
        else:
            _exact(sim, scenario, cfg, draws, gamma, out, step)
        step("random policy")
        out.random = run_test(MaskedRandomPolicy(cfg.seed + 3), scenario, cfg, draws)
        bar.set_postfix_str(f"solved {', '.join(started)}", refresh=False)
        assert bar.total is not None
        bar.update(bar.total - bar.n)
    return out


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
        self.key = (scenario, cfg.test_only(), gamma)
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
        """Whether these are the baselines of ``scenario``, ``cfg`` and ``gamma``.

        Keys that change no number (``eval.figure_width``) are not compared.
        """
        return (scenario, cfg.test_only(), gamma) == self.key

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


def run_discount(cfg: Config) -> float | None:
    """The discount of the values a run's learner learns (``LearnerSpec.discount``), or None."""
    return AGENTS[cfg.agent].discount(cfg.agent_config)


def evaluate_runs(
    run_dirs: Sequence[str | Path],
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
    with progress_bar(
        len(run_dirs), "loading runs", unit="run", enabled=len(run_dirs) > 1, unit_scale=False
    ) as bar:
        runs = []
        for d in run_dirs:
            runs.append(load_run(d))
            bar.update()
    scenario = runs[0].cfg.scenario
    for run in runs[1:]:
        if run.cfg.scenario != scenario:
            raise ConfigError(
                f"{run.path} is a run of scenario {run.cfg.scenario.name!r}, {runs[0].path} of "
                f"{scenario.name!r} (or of a different version of it): evaluate them separately"
            )
    cfg = eval_cfg or runs[0].cfg.eval
    # Prediction runs are scored by the objectives they saved; only control runs take the test.
    predicting = [r for r in runs if AGENTS[r.cfg.agent].kind == "prediction"]
    runs = [r for r in runs if AGENTS[r.cfg.agent].kind != "prediction"]
    prediction = prediction_methods(predicting)
    if not runs:
        return Report(scenario, cfg, {}, {}, prediction=prediction)
    draws = common_draws(scenario, cfg)
    # The discount of each learner's values (its declared ``discount``); oracle_vi solves at
    # the first run's, and a learner without one is scored by its sum-rate alone.
    discounts = [run_discount(r.cfg) for r in runs]
    known = [d for d in discounts if d is not None]
    gamma = known[0] if known else None
    if len(set(known)) > 1:
        print(f"runs use several discounts {sorted(set(known))}; oracle_vi uses gamma={gamma}")
    solved = None
    if ahead is not None and ahead.matches(scenario, cfg, gamma):
        if not ahead.done:
            print("finishing the baselines (started with the training)", flush=True)
        solved = ahead.result_for(scenario, cfg, gamma)
    if solved is None:
        solved = _baselines(scenario, cfg, draws, gamma, progress=True)
    for message in solved.messages:
        print(message)
    names = [*solved.methods, *solved.extra, *(["random policy"] if solved.random else [])]
    print(f"baselines solved: {', '.join(names) or 'none'}", flush=True)
    methods, solution, extra = solved.methods, solved.solution, solved.extra
    scoring = progress_bar(
        len(runs), "scoring runs", unit="run", enabled=len(runs) > 1, unit_scale=False
    )
    for run, discount in zip(runs, discounts, strict=True):
        name = run.cfg.agent
        method = methods.setdefault(name, MethodResult(name, "learner", []))
        method.runs.append(run)
        method.results.append(run_test(run.agent.greedy_policy(), scenario, cfg, draws))
        if solution is not None and discount is not None:
            # A joint table is scored by its own greedy choice (ties to the lowest joint
            # action); any other learner by the actions its greedy policy takes everywhere.
            method.optimality.append(
                compare_to_optimal(solution, run.agent.joint_q())
                if run.agent.has_joint_q
                else compare_policy_to_optimal(
                    solution, policy_joint_actions(run.agent.greedy_policy(), scenario)
                )
            )
        scoring.update()
    scoring.close()
    reference: dict[str, float] = {
        k: methods[k].results[0].steady_state
        for k in ("oracle_static", "oracle_vi", "per_slot_bound")
        if k in methods
    }
    notes = []
    for name, (value, label) in extra.items():
        reference[name] = value
        notes.append(f"{name}: {label} (steady state {value:.3f}; not a method)")
    return Report(scenario, cfg, methods, reference, notes, solved.random, prediction)


def _cells_text(result: TestResult, ny: int) -> str:
    states = state_number(torch.as_tensor(result.cells[-1]), ny).tolist()
    return ", ".join(str(s) for s in states)


def _steady_interval(m: MethodResult) -> tuple[float, float | None]:
    """Steady state and the half-width of its 95% CI: over seeds (learners), over draws (others).

    None where there is a single seed (or draw): no interval can be given.
    """
    if m.kind == "learner":
        mean, half = stats.t_interval(m.steady)
        return float(mean), half  # type: ignore[return-value]
    result = m.results[0]
    _, half = stats.t_interval(result.reward[:, -result.steady_slots :].mean(1))
    return result.steady_state, half  # type: ignore[return-value]


def summary_rows(report: Report) -> list[dict[str, Any]]:
    """One row per method: final cells, steady state, success, gaps, optimality, cost.

    Half-widths of confidence intervals (``ci95``, ``gap_<ref>_ci95``,
    ``value_loss_vs_vstar_ci95``) are None where there is one seed; a baseline's success has
    no interval (``success_ci95`` None: it is no rate over seeds).
    """
    ny = report.scenario.grid.ny
    rows = []
    for m in report.methods.values():
        learner = m.kind == "learner"
        mean, half = _steady_interval(m)
        finals = Counter(_cells_text(r, ny) for r in m.results)
        cells, count = finals.most_common(1)[0]
        successes = [_success(r.cells[-1], report.scenario) for r in m.results]
        rated = successes[0] is not None  # the scenario decides: all None or all bool
        wins = sum(bool(s) for s in successes)
        row: dict[str, Any] = {
            "method": m.name,
            "kind": m.kind,
            "seeds": len(m.results) if learner else "-",
            "final_states": cells if len(finals) == 1 else f"{cells} ({count}/{len(m.results)})",
            "steady_sum_rate": mean,
            "ci95": half,
            "success": f"{wins}/{len(successes)}" if rated else None,
            "success_ci95": (
                stats.wilson_interval(wins, len(successes)) if rated and learner else None
            ),
            "collision_slots": float(np.mean([r.collisions.mean() for r in m.results])),
        }
        for ref, value in report.reference.items():
            g, gh = stats.t_interval([value - s for s in m.steady])
            row[f"gap_{ref}"] = g
            row[f"gap_{ref}_ci95"] = gh if learner else None
            row[f"gap_{ref}_pct"] = 100.0 * g / value
        if m.optimality:
            loss, loss_half = stats.t_interval([o["mean_value_loss"] for o in m.optimality])
            row["value_loss_vs_vstar"], row["value_loss_vs_vstar_ci95"] = loss, loss_half
            row["optimal_action_share"] = float(
                np.mean([o["optimal_action_share"] for o in m.optimality])
            )
        if m.runs:
            row["train_wall_time_s"] = float(np.mean([r.metrics["wall_time_s"] for r in m.runs]))
            row["env_steps"] = int(np.mean([r.metrics["env_steps"] for r in m.runs]))
        rows.append(row)
    return rows


def plus_minus(value: float, half: float | None, fmt: str = ".3f") -> str:
    """``"48.123 ± 0.010"``, or ``"48.123 ± n/a"`` where there is no interval (one seed).

    ``fmt`` formats the value (``"+.3f"`` signs it); the half-width is never signed.
    """
    return f"{value:{fmt}} ± " + ("n/a" if half is None else f"{half:{fmt.lstrip('+')}}")


def _success_text(row: dict[str, Any]) -> str:
    if row["success"] is None:
        return "-"
    if row["success_ci95"] is None:  # a baseline: one deterministic outcome
        return row["success"]
    lo, hi = row["success_ci95"]
    return f"{row['success']} ({100 * lo:.0f}-{100 * hi:.0f}%)"


def _markdown(rows: list[dict[str, Any]], report: Report) -> str:
    refs = list(report.reference)
    head = ["method", "seeds", "final states", "steady-state sum-rate (95% CI)", "success (95% CI)"]
    head += [f"gap to {r}" for r in refs]
    head += ["value lost vs V* (95% CI)", "optimal actions", "train time (s)", "env steps"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for row in rows:
        learner = row["kind"] == "learner"
        cells = [
            # A bound is not a method anyone can run: say so where its number is read.
            f"{row['method']} (upper bound)" if row["kind"] == "bound" else row["method"],
            str(row["seeds"]),
            row["final_states"],
            (
                plus_minus(row["steady_sum_rate"], row["ci95"])
                if learner
                # A baseline's interval is over draws; none where the draws agree.
                else f"{row['steady_sum_rate']:.3f}"
                + (f" ± {row['ci95']:.3f}" if row["ci95"] else "")
            ),
            _success_text(row),
        ]
        for r in refs:
            gap = f"{row[f'gap_{r}']:+.3f}"
            if learner:
                gap = plus_minus(row[f"gap_{r}"], row[f"gap_{r}_ci95"], "+.3f")
            cells.append(f"{gap} ({row[f'gap_{r}_pct']:+.2f}%)")
        cells.append(
            plus_minus(row["value_loss_vs_vstar"], row["value_loss_vs_vstar_ci95"])
            if "value_loss_vs_vstar" in row
            else "-"
        )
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
        "reference). Learners' 95% CIs are Student-t intervals over seeds (n/a for one seed), "
        "baselines' over draws; success is over seeds (Wilson interval) and a baseline's is "
        "its one outcome."
    )
    for m in report.methods.values():
        if m.note:
            lines.append(f"- {m.name}: {m.note}")
    lines.extend(f"- {note}" for note in report.notes)
    if report.random is not None:
        lines.append(
            f"- random policy (masked uniform, seed {e.seed + 3}): steady state "
            f"{report.random.steady_state:.3f}, the 0 of the normalized scores (not a method)"
        )
    return "\n".join(lines) + "\n"


def _labels(names: list[str]) -> dict[str, str]:
    """Each method's readable label (``figures.method_label``), its raw name where two clash."""
    from deepnoma.evaluation.figures import method_label

    labels = {n: method_label(n) for n in names}
    clashes = {label for label in labels.values() if list(labels.values()).count(label) > 1}
    return {n: (n if label in clashes else label) for n, label in labels.items()}


# --------------------------------------------------------------------------------------------
# Aggregate statistics over seeds (Agarwal et al. 2021)
# --------------------------------------------------------------------------------------------


@dataclass
class Aggregate:
    """The learners' normalized scores and their aggregate statistics (``stats``).

    A learner's score is the steady-state sum-rate of each seed normalized on the scenario
    (one task): 0 = the masked random policy, 1 = ``anchor`` (the best fixed placement where
    it is exact). Intervals are 95% stratified percentile bootstrap intervals, None for a
    learner with one seed.
    """

    anchor: str
    """The reference that is 1 (``NORMALIZATION_ANCHORS``)."""
    optimum: float
    """Its steady-state sum-rate."""
    exact: bool
    """Whether it is an exact optimum (else an upper bound)."""
    random: float
    """The random policy's steady-state sum-rate (the 0)."""
    scores: dict[str, np.ndarray]
    """Learner -> ``[R]`` normalized score of each seed."""
    estimates: dict[str, dict[str, stats.Estimate]]
    """Learner -> metric (``stats.AGGREGATES``) -> estimate."""
    thresholds: np.ndarray
    """``[K]`` thresholds of the performance profiles."""
    profiles: dict[str, dict[str, np.ndarray | None]]
    """Learner -> ``{"fraction", "low", "high"}`` ``[K]`` (bands None for one seed)."""
    improvement: list[tuple[str, str, stats.Estimate]]
    """``(X, Y, P(X > Y))`` for every pair of learners, in the report's order."""
    seed: int
    """Seed of the bootstrap."""
    n_resamples: int
    """Bootstrap resamples."""

    @property
    def with_intervals(self) -> bool:
        """Whether some learner has two or more seeds (so some interval exists)."""
        return any(s.size >= 2 for s in self.scores.values())

    def as_json(self) -> dict[str, Any]:
        """The aggregate as plain JSON types (``results.json``'s ``"aggregate"``)."""

        def arr(a: np.ndarray | None) -> list[float] | None:
            return None if a is None else [float(v) for v in np.atleast_1d(a)]

        return {
            "normalization": {
                "zero": "random policy",
                "random_steady_sum_rate": self.random,
                "one": self.anchor,
                "one_steady_sum_rate": self.optimum,
                "one_is_exact": self.exact,
            },
            "bootstrap": {
                "method": "stratified percentile (scipy.stats.bootstrap)",
                "resamples": self.n_resamples,
                "confidence": stats.CONFIDENCE,
                "seed": self.seed,
            },
            "learners": {
                name: {
                    "seeds": int(self.scores[name].size),
                    "scores": arr(self.scores[name]),
                    **{k: e.as_dict() for k, e in est.items()},
                }
                for name, est in self.estimates.items()
            },
            "performance_profile": {
                "thresholds": arr(self.thresholds),
                "learners": {
                    name: {k: arr(v) for k, v in prof.items()}
                    for name, prof in self.profiles.items()
                },
            },
            "probability_of_improvement": [
                {"x": x, "y": y, **e.as_dict()} for x, y, e in self.improvement
            ],
        }


def _anchor(report: Report) -> tuple[str | None, str]:
    """The reference that is the normalized scores' 1, or None with the reason."""
    learners = [m for m in report.methods.values() if m.kind == "learner"]
    if not learners:
        return None, "no learner runs"
    if report.random is None:
        return None, "the random policy was not run"
    for name in NORMALIZATION_ANCHORS:
        if name in report.reference:
            if report.reference[name] == report.random.steady_state:
                return None, f"{name} equals the random policy's score (nothing to normalize by)"
            return name, ""
    return None, "no oracle or bound to normalize by"


def aggregate(report: Report, n_resamples: int = stats.N_RESAMPLES) -> Aggregate | None:
    """The learners' aggregate statistics over seeds (rliable's protocol), or None.

    None when there is no learner, no random policy or no reference to normalize by
    (``_anchor`` says why). The bootstrap is seeded by ``eval.seed + 5``: the same report
    gives the same intervals.

    Args:
        report: What ``evaluate_runs`` returned.
        n_resamples: Bootstrap resamples.
    """
    anchor, _ = _anchor(report)
    if anchor is None or report.random is None:
        return None
    optimum, random = report.reference[anchor], report.random.steady_state
    seed = report.eval.seed + 5
    learners = {n: m for n, m in report.methods.items() if m.kind == "learner"}
    scores = {
        n: np.asarray(stats.normalized_score(np.asarray(m.steady), random, optimum))
        for n, m in learners.items()
    }
    tasks = {n: stats.as_tasks(s) for n, s in scores.items()}
    estimates = {n: stats.aggregate_estimates(t, seed, n_resamples) for n, t in tasks.items()}
    every = np.concatenate(list(scores.values()))
    low = float(min(every.min(), 1.0))
    lo = low - 0.1 * max(1.0 - low, 0.05)
    thresholds = np.linspace(lo, max(1.0, float(every.max())) + 0.01, 101)

    def profile(t: list[np.ndarray]) -> np.ndarray:
        return stats.score_profile(t, thresholds)

    profiles: dict[str, dict[str, np.ndarray | None]] = {}
    for n, t in tasks.items():
        ci = stats.bootstrap_interval(profile, [t], seed, n_resamples)
        profiles[n] = {
            "fraction": profile(t),
            "low": None if ci is None else ci[0],
            "high": None if ci is None else ci[1],
        }
    improvement = []
    for x, y in itertools.combinations(learners, 2):
        point = float(stats.probability_of_improvement(tasks[x], tasks[y]))
        ci = stats.bootstrap_interval(
            stats.probability_of_improvement, [tasks[x], tasks[y]], seed, n_resamples
        )
        improvement.append(
            (x, y, stats.Estimate(point, *((None, None) if ci is None else map(float, ci))))
        )
    return Aggregate(
        anchor,
        optimum,
        anchor in _EXACT_ANCHORS,
        random,
        scores,
        estimates,
        thresholds,
        profiles,
        improvement,
        seed,
        n_resamples,
    )


def _estimate_text(e: stats.Estimate) -> str:
    """``"0.981 [0.975, 0.990]"``, or ``"0.981 [n/a]"`` without an interval."""
    if e.low is None or e.high is None:
        return f"{e.point:.3f} [n/a]"
    return f"{e.point:.3f} [{e.low:.3f}, {e.high:.3f}]"


def _aggregate_markdown(report: Report, agg: Aggregate | None) -> str:
    """The aggregate table, the probability of improvement and what they mean."""
    if agg is None:
        return f"No aggregate statistics: {_anchor(report)[1]}.\n"
    head = ["learner", "seeds", "IQM", "median", "mean", "optimality gap"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name, est in agg.estimates.items():
        cells = [name, str(agg.scores[name].size)]
        cells += [_estimate_text(est[k]) for k in stats.AGGREGATES]
        lines.append("| " + " | ".join(cells) + " |")
    if agg.improvement:
        lines += ["", "| X | Y | P(X > Y) |", "|---|---|---|"]
        lines += [f"| {x} | {y} | {_estimate_text(e)} |" for x, y, e in agg.improvement]
    what = "best fixed placement" if agg.anchor == "oracle_static" else agg.anchor
    bound = "" if agg.exact else " (an upper bound, not an achievable optimum)"
    lines += [
        "",
        f"Normalized steady-state sum-rate of each seed: 0 = the random policy "
        f"({agg.random:.3f}), 1 = {what}{bound} ({agg.optimum:.3f}); one task (this scenario). "
        "IQM: mean of the middle 50% of runs; median and mean: of the per-task means (with one "
        "task the median is the mean); optimality gap: 1 - mean(min(score, 1)), 0 at the "
        "optimum, 1 at the random policy (lower is better); P(X > Y): the probability that a "
        "run of X scores above a run of Y (ties count half). Brackets: 95% stratified "
        f"percentile bootstrap intervals ({agg.n_resamples} resamples, seed {agg.seed}; "
        "Agarwal et al. 2021), n/a for one seed.",
    ]
    return "\n".join(lines) + "\n"


@dataclass
class ReportFigure:
    """One figure of the report: its heading in ``report.md``, its caption and the figure."""

    heading: str
    """E.g. ``"Fig. 6"`` or ``"Learning curves"``."""
    caption: str
    """What the figure shows, in words (the figure itself has no title)."""
    fig: Any
    """The ``matplotlib.figure.Figure``."""


def report_figures(
    report: Report, agg: Aggregate | None = None
) -> tuple[dict[str, ReportFigure], list[str]]:
    """Every figure of the report at ``report.eval.figure_width``, and notes on those left out.

    Args:
        report: What ``evaluate_runs`` returned.
        agg: Its ``aggregate`` (the aggregate figures are left out without one).

    Returns:
        File name (without suffix) -> figure, the paper's figures first by number; and lines
        saying which figures are not drawn and why (e.g. Fig. 3 without a central_q run).
    """
    label = _labels([*report.methods, *report.reference])
    width = report.eval.figure_width
    figs: dict[str, ReportFigure] = {}
    notes: list[str] = []
    _paper_figures(report, label, width, figs, notes)
    _comparison_figures(report, agg, label, width, figs, notes)
    order = list(figs)  # the paper's figures by number, then the others as they came
    ranked = sorted(
        figs.items(),
        key=lambda kv: (0, kv[0][3], 0) if kv[0][:3] == "fig" else (1, "", order.index(kv[0])),
    )
    return dict(ranked), notes


def _paper_figures(
    report: Report,
    label: dict[str, str],
    width: Any,
    out: dict[str, ReportFigure],
    notes: list[str],
) -> None:
    """Figs. 1-6 (and the other learners' trajectories and returns) into ``out``."""
    from deepnoma.evaluation import figures

    s, e, methods = report.scenario, report.eval, report.methods
    scenario = figures.scenario_title(s)
    paper = {"central_q": ("1", "2"), "decentral_q": ("4", "5")}
    for name, m in methods.items():
        if m.kind != "learner":
            continue
        n_traj, n_ret = paper.get(name, ("", ""))
        best, seeds = m.best, len(m.runs)
        which = f"seed {m.runs[best].cfg.seed}" + (
            f", the best of {seeds} by steady state" if seeds > 1 else ""
        )
        out[f"{'fig' + n_traj + '_' if n_traj else ''}trajectory_{name}"] = ReportFigure(
            f"Fig. {n_traj}" if n_traj else f"Trajectory: {label[name]}",
            f"{scenario}: the path of each UAV of {label[name]} ({which}) on the {e.slots}-slot "
            "test from the test start. Grey: the user presence probability; square: start; "
            "star: end, labelled with its state number s = (x - 1) Ny + y; a path and its dots "
            "go from light (early) to full colour (late), arrowheads show the direction.",
            figures.plot_trajectories(s, {label[name]: m.results[best].cells}, width=width),
        )
        curves = [(r.curves["episode"], r.curves["episode_return"]) for r in m.runs]
        if all(len(c[0]) for c in curves):
            out[f"{'fig' + n_ret + '_' if n_ret else ''}returns_{name}"] = ReportFigure(
                f"Fig. {n_ret}" if n_ret else f"Episode returns: {label[name]}",
                f"{scenario}: the cumulative reward of each training episode of "
                f"{label[name]}, mean over {seeds} seed{'s' if seeds > 1 else ''}"
                + (f"; shaded: {figures.BAND_LABELS['ci']}." if seeds > 1 else "."),
                figures.plot_episode_returns({label[name]: curves}, width=width),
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

    slots = (
        f"(a) expected over {e.draws} common user draws (a learner: the mean of its seeds); "
        f"(b) the same over the last {e.steady_slots} slots, the steady state (shaded in "
        "(a)), on a y axis fitted to them so that the gaps show; (c) one draw (a learner: "
        "its first seed)."
    )
    missing = [n for n in ("central_q", "optimization") if n not in methods]
    if missing:
        why = {
            "central_q": "no central_q run",
            "optimization": "no optimization baseline on this scenario",
        }
        notes.append(
            "Fig. 3 (centralized Q-learning against the optimization baseline) is not drawn: "
            + " and ".join(why[n] for n in missing)
            + "."
        )
    else:
        out["fig3_sum_rate_central_vs_optimization"] = ReportFigure(
            "Fig. 3",
            f"{scenario}: the sum-rate of each slot of the test, {label['central_q']} and "
            f"{label['optimization']}. {slots}",
            figures.plot_slot_rewards(
                slot_panel(["central_q", "optimization"]), zoom_slots=e.steady_slots, width=width
            ),
        )
    out["fig6_sum_rate_all_methods"] = ReportFigure(
        "Fig. 6",
        f"{scenario}: the sum-rate of each slot of the test, every method. {slots}",
        figures.plot_slot_rewards(
            slot_panel(list(methods)), zoom_slots=e.steady_slots, width=width
        ),
    )


def _comparison_figures(
    report: Report,
    agg: Aggregate | None,
    label: dict[str, str],
    width: Any,
    out: dict[str, ReportFigure],
    notes: list[str],
) -> None:
    """The learning curves and the aggregate figures into ``out``."""
    from deepnoma.evaluation import figures

    scenario = figures.scenario_title(report.scenario)
    methods = report.methods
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
        fig = figures.plot_learning_curves(
            learning,
            # References keep their registry name too: the table's gap columns are named by it.
            reference={
                (k if label[k] == k else f"{label[k]} ({k})"): v
                for k, v in report.reference.items()
            },
            width=width,
        )
        logs = [ax.get_xscale() == "log" for ax in fig.axes[:2]]
        out["learning_curves"] = ReportFigure(
            "Learning curves",
            f"{scenario}: the test's steady-state sum-rate while training, (a) against env "
            "steps, (b) against training wall time"
            + (" (log axes: the learners' budgets differ)" if any(logs) else "")
            + "; lines: mean over seeds; shaded: "
            + figures.BAND_LABELS["ci"]
            + "; grey: references.",
            fig,
        )
    if agg is None:
        return
    if not agg.with_intervals:
        notes.append(
            "The aggregate figures need two or more seeds of a learner: the aggregate table "
            "has the point estimates only."
        )
        return
    zero_one = (
        f"normalized steady-state sum-rate of each seed (0 = random policy, 1 = {agg.anchor}"
        + ("" if agg.exact else ", an upper bound")
        + ")"
    )
    interval = (
        f"95% stratified percentile bootstrap confidence intervals ({agg.n_resamples} "
        "resamples; Agarwal et al. 2021)"
    )
    out["aggregate_metrics"] = ReportFigure(
        "Aggregate metrics",
        f"{scenario}: (a) IQM, (b) median, (c) mean and (d) optimality gap (lower is better) "
        f"of the {zero_one}; ticks: point estimates, bars: {interval}.",
        figures.plot_aggregate_intervals(
            {label[n]: e for n, e in agg.estimates.items()}, width=width
        ),
    )
    out["performance_profiles"] = ReportFigure(
        "Performance profiles",
        f"{scenario}: the fraction of runs whose {zero_one} exceeds each threshold τ; "
        f"shaded: {interval}.",
        figures.plot_performance_profiles(
            agg.thresholds, {label[n]: p for n, p in agg.profiles.items()}, width=width
        ),
    )
    if agg.improvement:
        out["probability_of_improvement"] = ReportFigure(
            "Probability of improvement",
            f"{scenario}: the probability that a run of X has a higher {zero_one} than a run "
            f"of Y (ties count half; 0.5: neither is better); bars: {interval}.",
            figures.plot_probability_of_improvement(
                [(label[x], label[y], est) for x, y, est in agg.improvement], width=width
            ),
        )


def write_report(
    report: Report,
    out: str | Path,
    tensorboard: bool = True,
    formats: Sequence[str] = ("png",),
    animations: bool = False,
) -> dict[str, Path]:
    """Write the tables, ``results.json``, the figures, ``report.md`` and animations into ``out``.

    ``table.md``/``table.csv`` hold one row per method, ``aggregate.md`` the learners'
    aggregate statistics over seeds (``aggregate``), ``results.json`` both and the per-slot
    results, and ``report.md`` everything with each figure beside its caption (figures carry
    no titles; their captions are written there). Prediction runs get a table of their own,
    ``prediction.md``/``prediction.csv`` (``prediction_report``; ``results.json``'s
    ``"prediction"``), and their value-error curves (``value_error_curves``); a report of
    prediction runs alone has no sum-rate table. Figures are ``report.eval.figure_width``
    wide (``"single"``: 3.5 in, ``"double"``: 7.16 in) with 8 pt text, written once per format
    of ``formats``. With ``animations``, each learner's test episode (its best seed's, as in its
    trajectory figure) is also written as ``animation_<method>.gif`` (and ``.mp4`` where ffmpeg
    is installed), see ``deepnoma.evaluation.animation``. With ``tensorboard``, ``out/tb`` gets
    the figures as images, the tables as text and each animation as an animated image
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
        Name -> path of every file written: ``"table.md"``, ``"aggregate.md"``,
        ``"report.md"``, ..., each figure's PNG by its name (``"fig1_trajectory_central_q"``)
        and its other formats as ``"<name>.<format>"``, each animation as
        ``"animation_<method>"`` (and ``"animation_<method>.mp4"``).

    Raises:
        ValueError: For an unknown format in ``formats`` (before anything is written).
    """
    from deepnoma.evaluation import figures

    fmts = figures.parse_formats(formats)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    control = bool(report.methods)
    rows = summary_rows(report) if control else []
    agg = aggregate(report) if control else None
    files: dict[str, Path] = {}
    if control:
        files.update({name: out / name for name in ("table.md", "table.csv", "aggregate.md")})
        files["table.md"].write_text(_markdown(rows, report))
        files["aggregate.md"].write_text(_aggregate_markdown(report, agg))
        _write_csv(files["table.csv"], rows)
    figs, notes = report_figures(report, agg) if control else ({}, [])
    predicted = prediction_rows(report.prediction)
    if report.prediction:
        files["prediction.md"] = out / "prediction.md"
        files["prediction.md"].write_text(prediction_markdown(predicted, report.scenario.name))
        files["prediction.csv"] = out / "prediction.csv"
        _write_csv(files["prediction.csv"], predicted)
        curve = value_error_figure(report.prediction, report.eval.figure_width)
        if curve is not None:
            figs["value_error_curves"] = ReportFigure(
                "Value error while training",
                f"{figures.scenario_title(report.scenario)}: the exact value error VE of each "
                "prediction method while it trains, (a) against env steps, (b) against wall "
                "time; lines: mean over seeds; shaded: "
                + figures.BAND_LABELS["ci"]
                + "; grey: the VE of the best approximation with each method's features.",
                curve,
            )
        mc_curve = value_error_figure(report.prediction, report.eval.figure_width, True)
        if mc_curve is not None:
            figs["value_error_mc_curves"] = ReportFigure(
                "Value error while training (Monte Carlo estimates)",
                f"{figures.scenario_title(report.scenario)}: the Monte Carlo estimate of the "
                "value error VE of each prediction method while it trains (the joint MDP does "
                "not fit memory here: estimates, not exact values; every evaluation on the "
                "same sampled states and labels), (a) against env steps, (b) against wall "
                "time; lines: mean over seeds; shaded: " + figures.BAND_LABELS["ci"] + ".",
                mc_curve,
            )
        if curve is None and mc_curve is None:
            notes.append(
                "The value-error curves need two or more evaluations of every seed "
                "(train.eval_every): not drawn."
            )
    label = _labels([*report.methods, *report.reference])
    for name, item in figs.items():
        written = figures.save_figure(item.fig, out / name, fmts)
        for fmt, path in zip(fmts, written, strict=True):
            files[name if fmt == "png" else f"{name}.{fmt}"] = path
    per_slot = {
        name: {
            "expected": [r.expected.tolist() for r in m.results],
            "cells": [r.cells.tolist() for r in m.results],
        }
        for name, m in report.methods.items()
    }
    files["results.json"] = out / "results.json"
    files["results.json"].write_text(
        json.dumps(
            {
                "rows": rows,
                "aggregate": None if agg is None else agg.as_json(),
                "random_policy": (
                    None
                    if report.random is None
                    else {
                        "steady_sum_rate": report.random.steady_state,
                        "expected": report.random.expected.tolist(),
                    }
                ),
                "figures": {
                    name: {"heading": item.heading, "caption": item.caption}
                    for name, item in figs.items()
                },
                "notes": notes,
                "per_slot": per_slot,
                "prediction": {"rows": predicted},
            },
            indent=1,
        )
    )
    anims = _write_animations(report, out, label, files) if animations else {}
    files["report.md"] = out / "report.md"
    files["report.md"].write_text(_report_markdown(report, files, figs, notes, anims, fmts))
    if tensorboard:
        _write_tensorboard(out, files, figs, fmts, anims)
    return files


def _write_csv(path: Path, rows: list[dict[str, Any]]) -> None:
    """``rows`` as CSV, ``method`` first and the other columns sorted."""
    keys = sorted({k for row in rows for k in row}, key=lambda k: (k != "method", k))
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=keys)
        writer.writeheader()
        writer.writerows(rows)


def _report_markdown(
    report: Report,
    files: dict[str, Path],
    figs: dict[str, ReportFigure],
    notes: list[str],
    anims: dict[str, Path],
    fmts: Sequence[str],
) -> str:
    """``report.md``: the tables, then each figure with its caption and files, then notes."""
    from deepnoma.evaluation.figures import figure_width, scenario_title

    width = report.eval.figure_width
    inches = figure_width(width)
    lines = [f"# Evaluation: {scenario_title(report.scenario)}", ""]
    if "table.md" in files:
        lines += [
            "## Methods on the test",
            "",
            files["table.md"].read_text(),
            "## Learners over seeds",
            "",
            files["aggregate.md"].read_text(),
        ]
    if "prediction.md" in files:
        lines += ["## Prediction learners", "", files["prediction.md"].read_text()]
    lines += [
        "## Figures",
        "",
        f"Every figure is {inches:g} in wide ({width}), with 8 pt text; PDFs embed TrueType fonts.",
        "",
    ]
    for name, item in figs.items():
        shown = f"{name}.png" if "png" in fmts else f"{name}.{fmts[0]}"
        others = ", ".join(f"[{fmt}]({name}.{fmt})" for fmt in fmts)
        lines += [
            f"### {item.heading}",
            "",
            f"![{item.heading}]({shown})",
            "",
            f"**{item.heading}.** {item.caption} Files: {others}.",
            "",
        ]
    if anims:
        lines += ["## Animations", ""]
        for name, gif in anims.items():
            mp4 = files.get(f"animation_{name}.mp4")
            link = f" ([MP4]({mp4.name}))" if mp4 is not None else ""
            lines += [f"- {name}: the test episode of its best seed, [GIF]({gif.name}){link}"]
        lines.append("")
    if notes:
        lines += ["## Notes", "", *(f"- {n}" for n in notes), ""]
    return "\n".join(lines)


def _write_tensorboard(
    out: Path,
    files: dict[str, Path],
    figs: dict[str, ReportFigure],
    fmts: Sequence[str],
    anims: dict[str, Path],
) -> None:
    """``out/tb``: the figures as images, the tables as text, the animations as GIFs."""
    from torch.utils.tensorboard import SummaryWriter

    from deepnoma.evaluation.animation import add_encoded_image, add_gif

    writer = SummaryWriter(log_dir=str(out / "tb"))
    for name, item in figs.items():
        if "png" in fmts:  # the PNG as written, not the figure rendered once more
            add_encoded_image(writer, f"report/{name}", files[name].read_bytes(), "PNG", 0)
        else:
            writer.add_figure(f"report/{name}", item.fig, global_step=0)
    for name, tag in (("table", "table"), ("aggregate", "aggregate"), ("prediction", "prediction")):
        if f"{name}.md" in files:
            writer.add_text(f"report/{tag}", files[f"{name}.md"].read_text())
    for name, gif in anims.items():
        add_gif(writer, f"animation/{name}", gif.read_bytes(), global_step=0)
    writer.close()


def _write_animations(
    report: Report, out: Path, label: dict[str, str], files: dict[str, Path]
) -> dict[str, Path]:
    """One animation per learner (its best seed) into ``out``; adds them to ``files``.

    Returns:
        Learner name -> its GIF.
    """
    from deepnoma.evaluation.animation import slot_demand_maps, write_animation
    from deepnoma.evaluation.figures import scenario_title

    s = report.scenario
    learners = {n: m for n, m in report.methods.items() if m.kind == "learner"}
    if not learners:
        return {}
    maps = slot_demand_maps(s, report.eval)  # shared: every method saw the same users
    scenario = scenario_title(s)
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
