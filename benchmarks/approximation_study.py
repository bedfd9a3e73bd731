"""The prediction tables of docs/approximation.md ("Approximation, chapter by chapter").

Trains every configuration below for five seeds (``train.seeds=5``: one stacked process per
configuration, each seed bit-identical to its run alone) on ``tiny_2uav``, where the joint MDP
has 625 states and every reward is deterministic, and writes one table per chapter from the
runs' exact objectives (``deepnoma.evaluation.prediction_report``, the table ``evaluate.py``
writes for prediction runs):

* chapter 9: on-policy prediction of the uniform random policy with semi-gradient TD(0) on
  every feature map, gradient Monte Carlo, 4-step TD and LSTD;
* chapter 11: off-policy prediction of epsilon-greedy (0.3) around value iteration's Q* from
  epsilon-greedy (0.6) around it, with off-policy TD(0), per-decision 4-step TD, GTD2, TDC and
  emphatic TD(0).

Finished runs are reused (``reuse=true``): a second call only rewrites the tables. The budget
is modest (256,000 env steps per seed, 64 env copies, 20 slots a batch) so that the study runs
in minutes on a shared 2-core machine; the step sizes are constant, so the weights still
fluctuate around their fixed points by the "distance to its fixed point" column.

    python benchmarks/approximation_study.py --figures docs/figures   # both tables, figures
    python benchmarks/approximation_study.py --chapters 9 --seeds 2 --frames 64000
"""

from __future__ import annotations

import argparse
from pathlib import Path

from deepnoma.config import Config, load_config
from deepnoma.errors import TrainingDiverged
from deepnoma.evaluation.figures import save_figure
from deepnoma.evaluation.prediction_report import (
    method_settings,
    prediction_markdown,
    prediction_methods,
    prediction_rows,
    value_error_figure,
)
from deepnoma.evaluation.report import load_run
from deepnoma.training.stacked import train_stacked

PRESET = "tiny_2uav"
TABLE = ["features=aggregation", "block_width=1", "block_height=1"]
BLOCKS = ["features=aggregation", "block_width=5", "block_height=2"]
TILES = ["features=tiles"]
ON = ["initial_value=300"]  # near the mu-mean of the uniform policy's values (315)
OFF_POLICY = [
    "target=epsilon_greedy",
    "target_epsilon=0.3",
    "behaviour=epsilon_greedy",
    "behaviour_epsilon=0.6",
    "initial_value=400",  # the target's mu-mean value: 411
]

UNIFORM_BEHAVIOUR = [*OFF_POLICY[:2], "behaviour=uniform", OFF_POLICY[-1]]

# chapter -> [(row label, agent, settings of agents.<agent>)]
STUDY: dict[str, list[tuple[str, str, list[str]]]] = {
    "9": [
        ("td-table", "semi_gradient_td", [*TABLE, *ON, "alpha=0.5"]),
        ("td-blocks", "semi_gradient_td", [*BLOCKS, *ON, "alpha=0.25"]),
        ("td-tiles", "semi_gradient_td", [*TILES, *ON, "alpha=0.3"]),
        ("td-poly", "semi_gradient_td", ["features=polynomial", *ON, "alpha=1.0"]),
        ("td-fourier", "semi_gradient_td", ["features=fourier", *ON, "alpha=1.0"]),
        ("td-rbf", "semi_gradient_td", ["features=rbf", *ON, "alpha=1.0"]),
        ("td-net", "semi_gradient_td", ["features=network", "hidden=[16]", *ON, "alpha=0.01"]),
        ("mc-table", "gradient_mc", [*TABLE, *ON, "alpha=0.2"]),
        ("mc-tiles", "gradient_mc", [*TILES, *ON, "alpha=0.1"]),
        ("nstep-tiles", "n_step_td", [*TILES, *ON, "alpha=0.1", "n_steps=4"]),
        ("lstd-table", "lstd", TABLE),
        ("lstd-tiles", "lstd", TILES),
    ],
    "11": [
        ("offtd-table", "off_policy_td", [*TABLE, *OFF_POLICY, "alpha=0.5"]),
        ("offtd-blocks", "off_policy_td", [*BLOCKS, *OFF_POLICY, "alpha=0.5"]),
        ("offtd-tiles", "off_policy_td", [*TILES, *OFF_POLICY, "alpha=0.3"]),
        ("offn-tiles", "off_policy_n_step_td", [*TILES, *OFF_POLICY, "alpha=0.3", "n_steps=4"]),
        ("gtd2-tiles", "gtd2", [*TILES, *OFF_POLICY, "alpha=1.0", "beta=1.0"]),
        ("tdc-tiles", "tdc", [*TILES, *OFF_POLICY, "alpha=1.0", "beta=1.0"]),
        ("etd-blocks", "emphatic_td", [*BLOCKS, *OFF_POLICY, "alpha=0.5"]),
        ("etd-tiles", "emphatic_td", [*TILES, *OFF_POLICY, "alpha=0.3"]),
        # Where the importance ratios' variance grows: a uniform behaviour (16 joint moves)
        # for the same target makes gamma^2 E_b[rho^2] well above 1.
        ("offtd-uniform", "off_policy_td", [*BLOCKS, *UNIFORM_BEHAVIOUR, "alpha=0.5"]),
        ("etd-uniform", "emphatic_td", [*BLOCKS, *UNIFORM_BEHAVIOUR, "alpha=0.5"]),
    ],
}


def study_config(agent: str, settings: list[str], seeds: int, frames: int, envs: int) -> Config:
    """The config of one row: ``seeds`` stacked seeds from 0."""
    return load_config(
        PRESET,
        [
            f"agent={agent}",
            f"train.seeds={seeds}",
            f"train.total_frames={frames}",
            f"train.envs={envs}",
            "train.steps_per_batch=20",
            "train.eval_every=25",
            "train.progress=false",
            *(f"agents.{agent}.{s}" for s in settings),
        ],
    )


def run_chapter(
    chapter: str, out: Path, seeds: int, frames: int, envs: int, figures: Path | None
) -> str:
    """Train (or reuse) the chapter's rows; its table, also written to ``out/chapter<N>.md``.

    A configuration whose training diverges (a non-finite weight or objective stops its
    stack) is listed under the table with the message, and left out of it. The value-error
    curves go to ``out/chapter<N>_value_error.png`` (and into ``figures`` when given).
    """
    runs, failed = [], []
    for label, agent, settings in STUDY[chapter]:
        cfg = study_config(agent, settings, seeds, frames, envs)
        print(f"chapter {chapter}: {label} ({agent} {' '.join(settings)})", flush=True)
        try:
            done = train_stacked(cfg, out / f"ch{chapter}" / label, True, [], "study")
        except TrainingDiverged as err:
            failed.append(f"- {agent} ({method_settings(cfg.agent_config)}): {err}")
            continue
        runs += [load_run(path) for path, _ in done]
    methods = prediction_methods(runs)
    table = prediction_markdown(prediction_rows(methods), PRESET)
    if failed:
        table += "\nDiverged (not in the table):\n\n" + "\n".join(failed) + "\n"
    (out / f"chapter{chapter}.md").write_text(table)
    fig = value_error_figure(short_labels(methods), "double")
    if fig is not None:
        save_figure(fig, out / f"chapter{chapter}_value_error.png")
        if figures is not None:
            save_figure(fig, figures / f"approximation_chapter{chapter}_value_error.png")
    return table


def short_labels(methods: dict) -> dict:
    """The methods keyed by learner and features (and behaviour where two rows share them)."""
    out = {}
    for m in methods.values():
        ref = m.reference
        label = f"{m.agent}, {ref.get('features')}"
        if label in out:
            label += f", behaviour {ref.get('behaviour')}"
        out[label] = m
    return out


def main() -> None:
    """Parse the arguments, run the chapters, print their tables."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--chapters", nargs="+", default=sorted(STUDY, key=int), choices=STUDY)
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--frames", type=int, default=256_000, help="env steps per seed")
    parser.add_argument("--envs", type=int, default=64, help="env copies per seed")
    parser.add_argument("--out", type=Path, default=Path("runs/study/approximation"))
    parser.add_argument(
        "--figures", type=Path, default=None, help="also write the figures here (docs/figures)"
    )
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    for chapter in args.chapters:
        table = run_chapter(chapter, args.out, args.seeds, args.frames, args.envs, args.figures)
        print(f"\n### Chapter {chapter}\n\n{table}", flush=True)


if __name__ == "__main__":
    main()
