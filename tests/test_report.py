import contextlib
import io
import sys
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from helpers import pdf_fonts, print_problems
from helpers import snapshot as _snapshot
from PIL import Image
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

# ---------------------------------------------------------------------- evaluate.py's output


@pytest.fixture
def cli(monkeypatch, tmp_path):
    """Run ``evaluate.py`` in this process from ``tmp_path``: (exit status, stdout, stderr)."""
    from deepnoma.cli import main_guard
    from deepnoma.commands import evaluate

    monkeypatch.chdir(tmp_path)

    def run(*args: str):
        monkeypatch.setattr(sys, "argv", ["evaluate.py", *args])
        out, err = io.StringIO(), io.StringIO()
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            with pytest.raises(SystemExit) as exit_info:
                main_guard(evaluate.main, evaluate.__doc__)
        return exit_info.value.code, out.getvalue(), err.getvalue()

    return run


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory):
    """A finished tiny_2uav central_q run (a second of training, in this process)."""
    from deepnoma.config import load_config
    from deepnoma.training.trainer import Trainer

    run = tmp_path_factory.mktemp("runs") / "central_q"
    cfg = load_config(
        "tiny_2uav",
        [
            "agent=central_q",
            "train.total_frames=2560",
            "train.envs=64",
            "train.steps_per_batch=20",
            "train.progress=false",
            "eval.draws=8",
        ],
    )
    Trainer(cfg, run).run()
    return run


@pytest.mark.parametrize(
    ("arg", "fragments"),
    [
        ("formats=png,tiff", ["formats='png,tiff'", "'tiff'", "png, pdf, svg"]),
        ("formats=", ["formats=''", "png, pdf, svg"]),
        ("animation=maybe", ["animation='maybe'", "give animation=true or animation=false"]),
    ],
)
def test_a_bad_format_or_animation_flag_exits_2_and_writes_nothing(
    finished_run, tmp_path, cli, arg, fragments
):
    before = _snapshot(finished_run)
    code, _, err = cli(str(finished_run), arg, f"out={tmp_path / 'report'}")
    assert code == 2, err
    assert err.startswith("error: ") and "Traceback" not in err
    for fragment in fragments:
        assert fragment in err, err
    assert not (tmp_path / "report").exists() and not (tmp_path / "runs").exists()
    assert _snapshot(finished_run) == before


def test_help_explains_formats_and_animations(cli):
    code, out, _ = cli("--help")
    assert code == 0
    for fragment in ("formats=LIST", "png, pdf, svg", "animation=BOOL", "animation_<method>.gif"):
        assert fragment in out


def test_evaluate_writes_vector_figures_animations_and_their_tensorboard_view(
    finished_run, tmp_path, cli
):
    before = _snapshot(finished_run)
    report = tmp_path / "report"
    code, _, err = cli(
        str(finished_run),
        f"out={report}",
        "formats=png,pdf,svg",
        "eval.draws=4",
        "eval.slots=12",
        "eval.steady_slots=6",
    )
    assert code == 0, err
    assert _snapshot(finished_run) == before  # the run folder is only read
    for name in ("fig1_trajectory_central_q", "fig6_sum_rate_all_methods"):
        assert (report / f"{name}.png").read_bytes()[:4] == b"\x89PNG"
        assert (report / f"{name}.pdf").read_bytes()[:5] == b"%PDF-"
        root = ET.parse(report / f"{name}.svg").getroot()
        assert root.tag == "{http://www.w3.org/2000/svg}svg"
    # No title inside a figure (matplotlib's SVG keeps each text as a comment beside its
    # glyph paths): the caption in report.md says, for people, what it shows.
    svg = (report / "fig1_trajectory_central_q.svg").read_text()
    assert "Two UAVs" not in svg and "Centralized Q-learning" not in svg
    text = (report / "report.md").read_text()
    assert "**Fig. 1.** Two UAVs, two user clusters (5x5 grid): the path of each UAV of " in text
    assert "Centralized Q-learning" in text and "tiny_2uav:" not in text
    assert "[svg](fig1_trajectory_central_q.svg)" in text
    with Image.open(report / "animation_central_q.gif") as im:
        assert im.n_frames == 13  # slots 0..12
        size = im.size
    acc = EventAccumulator(str(report / "tb"), size_guidance={"images": 0})
    acc.Reload()
    assert "animation/central_q" in acc.Tags()["images"]
    (event,) = acc.Images("animation/central_q")
    assert (event.width, event.height) == size
    with Image.open(io.BytesIO(event.encoded_image_string)) as im:
        assert im.format == "GIF" and im.n_frames == 13
    # The report's figures: the PNGs as written beside it, not rendered a second time.
    (figure,) = acc.Images("report/fig1_trajectory_central_q")
    png = (report / "fig1_trajectory_central_q.png").read_bytes()
    assert figure.encoded_image_string == png
    with Image.open(io.BytesIO(png)) as im:
        assert (figure.width, figure.height) == im.size


def test_animation_false_reaches_the_report_and_its_default_writes_pngs_only(
    finished_run, tmp_path, cli, monkeypatch
):
    from deepnoma.evaluation.report import write_report

    seen = {}

    def spy(report, out, **kwargs):
        seen.update(kwargs)
        # write_report's own defaults: what reproduce.py writes (tensorboard aside, for speed).
        return write_report(report, out, tensorboard=False)

    monkeypatch.setattr("deepnoma.evaluation.report.write_report", spy)  # what evaluate calls
    code, _, err = cli(str(finished_run), f"out={tmp_path / 'plain'}", "animation=False")
    assert code == 0, err
    assert seen == {"formats": ("png",), "animations": False}
    names = {p.name for p in (tmp_path / "plain").iterdir()}
    assert {"fig1_trajectory_central_q.png", "fig6_sum_rate_all_methods.png"} <= names
    assert not any(n.endswith((".pdf", ".svg", ".gif", ".mp4")) for n in names)


# ---------------------------------------------------------------------- baselines ahead


def test_baselines_solved_ahead_give_the_same_report_and_others_are_solved_anew(finished_run):
    # reproduce.py solves the baselines in a background thread during the training; the
    # report must be the one solved after it, and baselines of another test are not taken.
    from deepnoma.evaluation.report import BaselinesAhead, evaluate_runs, load_run, summary_rows

    cfg = load_run(finished_run).cfg
    plain = summary_rows(evaluate_runs([finished_run]))
    ahead = BaselinesAhead(cfg.scenario, cfg.eval, cfg.agent_config.gamma)
    assert summary_rows(evaluate_runs([finished_run], ahead=ahead)) == plain
    assert ahead.done and ahead.result_for(cfg.scenario, cfg.eval, cfg.agent_config.gamma) is None

    other = BaselinesAhead(cfg.scenario, cfg.eval.model_copy(update={"draws": 4}), None)
    assert not other.matches(cfg.scenario, cfg.eval, cfg.agent_config.gamma)
    assert summary_rows(evaluate_runs([finished_run], ahead=other)) == plain


def test_an_error_solving_the_baselines_ahead_reaches_the_evaluation(finished_run, monkeypatch):
    from deepnoma.evaluation import report as report_module

    def broken(*args):
        raise RuntimeError("solver failed")

    monkeypatch.setattr(report_module, "_baselines", broken)
    cfg = report_module.load_run(finished_run).cfg
    ahead = report_module.BaselinesAhead(cfg.scenario, cfg.eval, cfg.agent_config.gamma)
    with pytest.raises(RuntimeError, match="solver failed"):
        report_module.evaluate_runs([finished_run], ahead=ahead)


# ---------------------------------------------------------------------- paper figures, statistics


@pytest.fixture(scope="module")
def tiny_sweep(tmp_path_factory):
    """Two learners x two seeds of tiny_2uav (about a second each), figures at one column."""
    from deepnoma.config import load_config
    from deepnoma.training.trainer import Trainer

    root = tmp_path_factory.mktemp("sweep")
    for agent in ("central_q", "decentral_q"):
        for seed in (0, 1):
            overrides = [
                f"agent={agent}",
                f"seed={seed}",
                "train.total_frames=2560",
                "train.envs=64",
                "train.steps_per_batch=20",
                "train.progress=false",
                "eval.draws=8",
                "eval.figure_width=single",
            ]
            Trainer(load_config("tiny_2uav", overrides), root / f"{agent}_s{seed}").run()
    return root


@pytest.fixture(scope="module")
def tiny_report(tiny_sweep, tmp_path_factory):
    """The tiny sweep's report, written once as PNG and PDF: (report, folder, files)."""
    from deepnoma.evaluation.report import evaluate_runs, write_report

    report = evaluate_runs(sorted(tiny_sweep.iterdir()))
    out = tmp_path_factory.mktemp("report")
    files = write_report(report, out, tensorboard=False, formats=("png", "pdf"))
    return report, out, files


def test_the_aggregate_of_a_tiny_sweep_is_the_hand_computed_one(tiny_report):
    import json

    report, out, _ = tiny_report
    results = json.loads((out / "results.json").read_text())
    agg = results["aggregate"]
    rows = {r["method"]: r for r in results["rows"]}
    random = results["random_policy"]["steady_sum_rate"]
    best = rows["oracle_static"]["steady_sum_rate"]
    assert random == report.random.steady_state and random < best
    assert agg["normalization"] == {
        "zero": "random policy",
        "random_steady_sum_rate": random,
        "one": "oracle_static",
        "one_steady_sum_rate": best,
        "one_is_exact": True,
    }
    scores = {}
    for name in ("central_q", "decentral_q"):
        a, b = ((s - random) / (best - random) for s in report.methods[name].steady)
        scores[name] = (a, b)
        got = agg["learners"][name]
        assert got["seeds"] == 2 and got["scores"] == pytest.approx([a, b], abs=1e-12)
        # Two seeds: 25% of 2 trims nothing, so the IQM is their mean; a resample's mean is
        # a, (a + b) / 2 or b, so the 95% percentile interval is [min, max].
        for metric in ("iqm", "median", "mean"):
            assert got[metric]["point"] == pytest.approx((a + b) / 2, abs=1e-12)
            assert got[metric]["low"] == pytest.approx(min(a, b), abs=1e-12)
            assert got[metric]["high"] == pytest.approx(max(a, b), abs=1e-12)
        ca, cb = min(a, 1.0), min(b, 1.0)
        assert got["optimality_gap"]["point"] == pytest.approx(1 - (ca + cb) / 2, abs=1e-12)
        assert got["optimality_gap"]["low"] == pytest.approx(1 - max(ca, cb), abs=1e-12)
        assert got["optimality_gap"]["high"] == pytest.approx(1 - min(ca, cb), abs=1e-12)
    # P(central > decentral) over the 2 x 2 pairs of seeds, ties counting one half.
    wins = sum((x > y) + 0.5 * (x == y) for x in scores["central_q"] for y in scores["decentral_q"])
    (pair,) = agg["probability_of_improvement"]
    assert (pair["x"], pair["y"]) == ("central_q", "decentral_q")
    assert pair["point"] == pytest.approx(wins / 4)
    assert 0.0 <= pair["low"] <= pair["point"] <= pair["high"] <= 1.0
    # The profile at each threshold: the share of the learner's two seeds above it.
    taus = np.asarray(agg["performance_profile"]["thresholds"])
    frac = agg["performance_profile"]["learners"]["central_q"]["fraction"]
    a, b = scores["central_q"]
    np.testing.assert_allclose(frac, ((a > taus).astype(int) + (b > taus).astype(int)) / 2)
    # The same numbers in aggregate.md, with their meaning.
    text = (out / "aggregate.md").read_text()
    iqm = agg["learners"]["central_q"]["iqm"]
    assert f"{iqm['point']:.3f} [{iqm['low']:.3f}, {iqm['high']:.3f}]" in text
    assert "0 = the random policy" in text and "1 = best fixed placement" in text


def test_every_report_figure_prints_at_one_column_with_8pt_truetype_text(tiny_report):
    from deepnoma.evaluation.report import aggregate, report_figures

    report, out, files = tiny_report
    figs, _ = report_figures(report, aggregate(report))
    assert {
        "fig1_trajectory_central_q",
        "fig2_returns_central_q",
        "fig3_sum_rate_central_vs_optimization",
        "fig4_trajectory_decentral_q",
        "fig5_returns_decentral_q",
        "fig6_sum_rate_all_methods",
        "aggregate_metrics",
        "performance_profiles",
        "probability_of_improvement",
    } <= set(figs)
    text = (out / "report.md").read_text()
    for name, item in figs.items():
        assert print_problems(item.fig, 3.5) == [], name
        with Image.open(files[name]) as im:
            assert im.size[0] == 1050, name  # 3.5 in at 300 dpi: the page is the figure
        fonts = pdf_fonts(files[f"{name}.pdf"].read_bytes())
        assert not fonts["type3"] and fonts["truetype"], name
        assert fonts["sizes"] and min(fonts["sizes"]) >= 8.0, name
        assert fonts["width_pt"] == pytest.approx(252.0), name
        # The caption is beside the file in report.md, and is the figure's only title.
        assert f"**{item.heading}.** {item.caption}" in text
        assert f"![{item.heading}]({name}.png)" in text
    assert text.index("### Fig. 1") < text.index("### Fig. 3") < text.index("### Fig. 6")


def test_the_pdf_check_sees_type3_fonts(tmp_path):
    import matplotlib
    from matplotlib.figure import Figure

    fig = Figure(figsize=(2, 1))
    fig.text(0.5, 0.5, "Type 3")
    with matplotlib.rc_context({"pdf.fonttype": 3}):
        fig.savefig(tmp_path / "t3.pdf")
    fonts = pdf_fonts((tmp_path / "t3.pdf").read_bytes())
    assert fonts["type3"] and not fonts["truetype"] and fonts["width_pt"] == 144.0


def test_one_seed_shows_na_and_baselines_get_no_wilson_interval(finished_run, tmp_path):
    from deepnoma.evaluation.report import evaluate_runs, summary_rows, write_report

    report = evaluate_runs([finished_run])
    rows = {r["method"]: r for r in summary_rows(report)}
    assert rows["central_q"]["ci95"] is None and rows["central_q"]["gap_oracle_static_ci95"] is None
    assert rows["central_q"]["success_ci95"] is not None  # a rate over seeds, even of one
    for name in ("optimization", "oracle_static", "oracle_vi"):
        assert rows[name]["success_ci95"] is None and rows[name]["success"] in ("0/1", "1/1")
    files = write_report(report, tmp_path / "r", tensorboard=False)
    (line,) = [x for x in files["table.md"].read_text().splitlines() if x.startswith("| central_q")]
    assert line.count("± n/a") == 1 + len(report.reference) + 1  # steady, gaps, value lost
    assert "± 0.000" not in line
    baseline = next(x for x in files["table.md"].read_text().splitlines() if "| oracle_static" in x)
    assert "%)" in baseline and "(" not in baseline.split("|")[5]  # no interval on its success
    agg = files["aggregate.md"].read_text()
    assert "| central_q | 1 | " in agg and agg.count("[n/a]") == 4
    assert "aggregate_metrics" not in files and "performance_profiles" not in files
    assert "need two or more seeds" in files["report.md"].read_text()


def test_figure_3_is_skipped_with_a_note_without_central_q(tiny_sweep, tmp_path):
    from deepnoma.evaluation.report import evaluate_runs, write_report

    runs = sorted(tiny_sweep.glob("decentral_q_*"))
    files = write_report(evaluate_runs(runs), tmp_path / "r", tensorboard=False)
    assert "fig3_sum_rate_central_vs_optimization" not in files
    assert "fig6_sum_rate_all_methods" in files
    text = files["report.md"].read_text()
    assert (
        "Fig. 3 (centralized Q-learning against the optimization baseline) is not drawn: "
        "no central_q run." in text
    )
    assert "### Fig. 3" not in text


def test_evaluate_shows_the_baselines_progress_and_names_only_those_it_solved(
    finished_run, tmp_path, cli, monkeypatch
):
    from deepnoma.evaluation import report as report_module

    monkeypatch.setattr(report_module, "_VI_LIMIT", 0)  # the joint MDP is now "too large"
    code, out, err = cli(str(finished_run), f"out={tmp_path / 'r'}", "animation=false")
    assert code == 0, err
    assert "baselines solved: optimization, oracle_static, random policy" in out
    assert "oracle_vi" not in out and "oracle_vi" not in err
    # The bar names each baseline while it is solved.
    assert "baselines" in err
    for name in ("optimization", "oracle_static", "random policy"):
        assert name in err
    assert "gap to oracle_vi" not in (tmp_path / "r" / "table.md").read_text()


def test_a_bad_figure_width_exits_2_and_the_width_changes_no_result(finished_run, tmp_path, cli):
    from deepnoma.config import load_config
    from deepnoma.training.run_dir import result_differences

    code, _, err = cli(str(finished_run), f"out={tmp_path / 'r'}", "eval.figure_width=huge")
    assert code == 2 and "Traceback" not in err
    assert "figure_width='huge'" in err and "single (an IEEE column, 3.5 in)" in err
    assert not (tmp_path / "r").exists()
    # A presentation key: runs that differ only in it are the same results (reuse=true).
    a = load_config("tiny_2uav", ["eval.figure_width=single"])
    assert result_differences(a, load_config("tiny_2uav")) == []
    assert result_differences(a, load_config("tiny_2uav", ["eval.draws=3"])) == ["eval.draws"]
