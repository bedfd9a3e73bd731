"""The prediction runs of a report: their exact value errors, kept apart from the sum-rate table.

A prediction learner (``kind = "prediction"``, ``deepnoma.agents.prediction``) is scored by the
exact objectives its run wrote into ``metrics.json`` (``objectives``: VE, PBE, ...; and
``reference``: the target, features and the VE of the best approximation and of the fixed
points), not by the sum-rate test. ``prediction_methods`` groups the runs into methods (the
seeds of one learner with one config), ``prediction_rows`` gives one row per method (means and
Student-t 95% intervals over seeds), ``prediction_markdown`` the table and
``value_error_figure`` the VE learning curves, one line per method as the textbook draws them.

Beyond the presets whose joint MDP fits memory (e.g. n4_uav) a run's VE is a Monte Carlo
estimate with its own 95% interval (``deepnoma.approx.monte_carlo``; its objectives
``value_error_mc``, ``value_error_mc_ci95_low`` and ``_high``, its reference's ``"objective":
"monte_carlo"``). It is shown under its label, ``MC_COLUMN``, in a column and a figure of its
own, never in the exact VE's.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from deepnoma import stats
from deepnoma.approx import monte_carlo

__all__ = [
    "MC_COLUMN",
    "PredictionMethod",
    "method_settings",
    "prediction_markdown",
    "prediction_methods",
    "prediction_rows",
    "value_error_figure",
]

MC_COLUMN = monte_carlo.LABEL
"""The Monte Carlo value error's column: the estimate's own label."""


@dataclass
class PredictionMethod:
    """The seeds of one prediction learner with one config.

    Attributes:
        name: The row's label: the learner, with the settings that tell it from its other
            configs in the same report (e.g. ``"n_step_td (n_steps=8)"``).
        agent: The learner's registry name.
        runs: Its runs (``deepnoma.evaluation.report.LoadedRun``), one per seed.
    """

    name: str
    agent: str
    runs: list[Any] = field(default_factory=list)

    @property
    def reference(self) -> dict[str, Any]:
        """The first seed's ``metrics.json`` reference (the seeds share their target)."""
        return self.runs[0].metrics.get("reference", {})

    @property
    def monte_carlo(self) -> bool:
        """Whether its VE is a Monte Carlo estimate (beyond the exact joint MDP)."""
        return self.reference.get("objective") == "monte_carlo"

    def values(self, key: str) -> list[float]:
        """Each seed's final objective ``key`` (those that have it)."""
        found = [r.metrics.get("objectives", {}).get(key) for r in self.runs]
        return [float(v) for v in found if v is not None]


def prediction_methods(runs: list[Any]) -> dict[str, PredictionMethod]:
    """Group prediction runs into methods: one per learner and learner section (seeds aside).

    Args:
        runs: Loaded prediction runs (``LoadedRun``: ``cfg``, ``metrics``, ``curves``).

    Returns:
        Label -> method, in the order the runs came: the learner, its settings other than
        the table's columns that differ from their defaults, and its features (e.g.
        ``"n_step_td (alpha=0.2, n_steps=8), tiles 4x4, 4 tilings"``).
    """
    groups: dict[tuple[str, str], list[Any]] = {}
    for run in runs:
        section = run.cfg.agent_config.model_dump(mode="json")
        groups.setdefault((run.cfg.agent, json.dumps(section, sort_keys=True)), []).append(run)
    out: dict[str, PredictionMethod] = {}
    for (agent, _), members in groups.items():
        settings = method_settings(members[0].cfg.agent_config)
        features = members[0].metrics.get("reference", {}).get("features")
        label = agent + (f" ({settings})" if settings else "") + f", {features}"
        n = 2
        while label in out:  # told apart only by a column's setting (target, gamma, ...)
            label, n = f"{label} #{n}", n + 1
        out[label] = PredictionMethod(label, agent, members)
    return out


# The settings the table's columns show (features, target, behaviour, discount).
_IN_COLUMNS = frozenset(
    (
        "features block_width block_height tile_width n_tilings relative_clip pair_regions "
        "order max_degree rbf_per_axis rbf_sigma hidden target target_epsilon target_run "
        "behaviour behaviour_epsilon gamma"
    ).split()
)


def method_settings(section: Any) -> str:
    """A learner section's settings that differ from its defaults, the columns' aside.

    E.g. ``"alpha=0.5, initial_value=300"``.
    """
    default = type(section)().model_dump(mode="json")
    mine = section.model_dump(mode="json")
    keys = [k for k in mine if k not in _IN_COLUMNS and mine[k] != default.get(k)]
    return ", ".join(f"{k}={_short(mine[k])}" for k in keys)


def _short(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)


def _mean_interval(values: list[float]) -> tuple[float | None, float | None]:
    if not values:
        return None, None
    mean, half = stats.t_interval(values)
    return float(mean), None if half is None else float(half)


def prediction_rows(methods: dict[str, PredictionMethod]) -> list[dict[str, Any]]:
    """One row per method: features, target, seeds, VE (mean and 95% CI), PBE, the references.

    ``value_error_ci95`` is None for one seed; an objective a method does not have (PBE above
    the feature-matrix bound, the fixed points of a network) is None.
    """
    rows = []
    for name, m in methods.items():
        ref = m.reference
        ve, ve_half = _mean_interval(m.values("value_error"))
        pbe, pbe_half = _mean_interval(m.values("projected_bellman_error"))
        own, own_half = _mean_interval(m.values("distance_to_fixed_point"))
        mc, mc_half = _mean_interval(m.values("value_error_mc"))
        lows, highs = m.values("value_error_mc_ci95_low"), m.values("value_error_mc_ci95_high")
        mc_width = [0.5 * (h - lo) for lo, h in zip(lows, highs, strict=True)]
        mc_settings = ref.get("monte_carlo") or {}
        rows.append(
            {
                "method": name,
                "agent": m.agent,
                "settings": method_settings(m.runs[0].cfg.agent_config),
                "features": ref.get("features"),
                "n_features": ref.get("n_features"),
                "target": ref.get("target"),
                "behaviour": ref.get("behaviour"),
                "gamma": ref.get("gamma"),
                "seeds": len(m.runs),
                "value_error": ve,
                "value_error_ci95": ve_half,
                "projected_bellman_error": pbe,
                "projected_bellman_error_ci95": pbe_half,
                "bellman_error": _mean_interval(m.values("bellman_error"))[0],
                "best_value_error": ref.get("best_value_error"),
                "td_fixed_point_value_error": ref.get("td_fixed_point_value_error"),
                "fixed_point": ref.get("fixed_point"),
                "fixed_point_value_error": ref.get("fixed_point_value_error"),
                "distance_to_fixed_point": own,
                "distance_to_fixed_point_ci95": own_half,
                "objective": "monte_carlo" if m.monte_carlo else "exact",
                "value_error_mc": mc,
                "value_error_mc_ci95": mc_half,
                "value_error_mc_low": lows[0] if len(lows) == 1 else None,
                "value_error_mc_high": highs[0] if len(highs) == 1 else None,
                "value_error_mc_estimator_ci95": float(np.mean(mc_width)) if mc_width else None,
                "mc_states": mc_settings.get("states"),
                "mc_rollouts": mc_settings.get("rollouts"),
                "mc_horizon": mc_settings.get("horizon"),
                "mc_truncation_bias_bound": mc_settings.get("truncation_bias_bound"),
                "env_steps": int(np.mean([r.metrics["env_steps"] for r in m.runs])),
                "train_wall_time_s": float(np.mean([r.metrics["wall_time_s"] for r in m.runs])),
            }
        )
    return rows


def _number(value: float | None, half: float | None = None, digits: int = 4) -> str:
    if value is None:
        return "-"
    text = f"{value:.{digits}g}"
    if half is not None:
        text += f" ± {half:.2g}"
    return text


def _monte_carlo_cell(r: dict[str, Any]) -> str:
    """A Monte Carlo VE: ``est [low, high]`` for one seed; over seeds, both intervals."""
    if r.get("objective") != "monte_carlo" or r.get("value_error_mc") is None:
        return "-"
    if r["seeds"] < 2:
        return f"{r['value_error_mc']:.4g} [{r['value_error_mc_low']:.4g}, " + (
            f"{r['value_error_mc_high']:.4g}]"
        )
    return (
        f"{r['value_error_mc']:.4g} ± {r['value_error_mc_ci95']:.2g} over seeds (each seed's "
        f"estimate ± {r['value_error_mc_estimator_ci95']:.2g})"
    )


def prediction_markdown(rows: list[dict[str, Any]], scenario: str) -> str:
    """The prediction table (one row per method) and what its columns mean.

    A Monte Carlo VE (rows beyond the exact joint MDP) has its own column, ``MC_COLUMN``,
    present when some row has one; the exact columns of such a row are ``-``.
    """
    monte_carlo = [r for r in rows if r.get("objective") == "monte_carlo"]
    head = [
        "method",
        "settings",
        "features (F)",
        "target",
        "seeds",
        "VE (95% CI)",
        "PBE",
        "VE of the best approximation",
        "VE at the TD fixed point",
        "VE at its fixed point",
        "distance to its fixed point",
        "env steps",
    ]
    if monte_carlo:
        head.insert(head.index("VE (95% CI)") + 1, MC_COLUMN)
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        target = r["target"] or "-"
        if r["behaviour"]:
            target += f" (behaviour: {r['behaviour']})"
        seeds = r["seeds"]
        exact_ve = _number(r["value_error"], r["value_error_ci95"])
        if r["value_error"] is not None and seeds < 2:
            exact_ve += " ± n/a"
        cells = [
            r["agent"],
            r["settings"] or "-",
            (r["features"] or "-") + (f" ({r['n_features']})" if r.get("n_features") else ""),
            target,
            str(seeds),
            exact_ve,
            _number(r["projected_bellman_error"]),
            _number(r["best_value_error"]),
            _number(r["td_fixed_point_value_error"]),
            _number(r["fixed_point_value_error"]),
            _number(r["distance_to_fixed_point"]),
            f"{r['env_steps']:,}",
        ]
        if monte_carlo:
            cells.insert(head.index(MC_COLUMN), _monte_carlo_cell(r))
        lines.append("| " + " | ".join(cells) + " |")
    lines += [
        "",
        f"Prediction learners on {scenario}: the exact value error VE = sum_s mu(s) (v_pi(s) - "
        "v_hat(s))^2 of the final weights against the target policy's exact values, mu the "
        "episodic on-policy distribution of the policy that acted (the behaviour off-policy); "
        "mean over seeds with its Student-t 95% interval (n/a for one seed). PBE: the "
        "projected Bellman error; the best approximation minimizes VE over the features' "
        "span; the TD fixed point is where linear TD(0) settles under mu; a method's own fixed "
        "point (n-step windows, Monte Carlo returns to the episode's end, the emphatic "
        "weighting) is computed exactly for its truncated episodes, and the distance to it is "
        "the mu-weighted squared distance of the values. '-': not defined (a network's fixed "
        "points) or not computed (features above the exact bound).",
    ]
    if monte_carlo:
        r = monte_carlo[0]
        lines += [
            "",
            f"{MC_COLUMN}: where the joint MDP does not fit memory, VE is a Monte Carlo "
            "estimate, never an exact value: "
            f"{r['mc_states']} states sampled from mu (one training episode of the policy that "
            "acted each, cut at a uniformly drawn step), each labelled by the mean discounted "
            f"return of {r['mc_rollouts']} rollouts of the target policy over "
            f"{r['mc_horizon']} slots (truncation bias of a label at most "
            f"{r['mc_truncation_bias_bound']:.2g}), the rollouts' own variance subtracted so "
            "that the estimate is unbiased (it may fall below 0 where VE is near 0); in "
            "brackets the Student-t 95% interval over the sampled states. Over several seeds: "
            "the mean of their estimates with the Student-t 95% interval over seeds, and the "
            "mean half-width of each seed's own interval. Every run is scored on the same "
            "states and labels (agents.<learner>.mc_seed). The settings said are the first "
            "such row's; a row whose settings name mc_* keys has its own.",
        ]
    return "\n".join(lines) + "\n"


def value_error_figure(
    methods: dict[str, PredictionMethod], width: Any, monte_carlo: bool = False
) -> Any | None:
    """VE against env steps and wall time (log scale), one line per method, or None.

    Each line is the mean over the method's seeds; grey lines are the best approximations'
    VE. With ``monte_carlo``, the methods whose VE is a Monte Carlo estimate instead (on a
    linear scale: an unbiased estimate may fall below 0), in a figure of their own.

    None when no such method has two or more evaluations on every seed (``train.eval_every``).
    """
    from deepnoma.evaluation import figures

    key = "objective_value_error_mc" if monte_carlo else "objective_value_error"
    curves = {}
    for name, m in methods.items():
        if m.monte_carlo != monte_carlo:
            continue
        seeds = []
        for run in m.runs:
            c = run.curves
            if "objective_frames" not in c or len(c["objective_frames"]) < 2 or key not in c:
                break
            seeds.append(
                {
                    "frames": c["objective_frames"],
                    "wall_time": c["objective_wall_time"],
                    "value": c[key],
                }
            )
        else:
            curves[name] = seeds
    if not curves:
        return None
    if monte_carlo:
        return figures.plot_learning_curves(curves, ylabel="VE (Monte Carlo estimate)", width=width)
    best = {
        f"best approximation ({m.reference.get('features')})": m.reference["best_value_error"]
        for name, m in methods.items()
        if name in curves and m.reference.get("best_value_error") is not None
    }
    fig = figures.plot_learning_curves(
        curves, reference=best, ylabel="value error VE (log scale)", width=width
    )
    for ax in fig.axes[:2]:  # VE spans decades between methods and over training
        ax.set_yscale("log")
    return fig
