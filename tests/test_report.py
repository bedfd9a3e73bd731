import contextlib
import io
import sys
import xml.etree.ElementTree as ET

import pytest
from helpers import snapshot as _snapshot
from PIL import Image
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from deepnoma.evaluation.report import ci95, wilson95


@pytest.mark.parametrize(
    ("k", "n", "lo", "hi"),
    [(0, 10, 0.0, 0.2775), (5, 10, 0.2366, 0.7634), (10, 10, 0.7225, 1.0), (4, 5, 0.3755, 0.9638)],
)
def test_wilson_interval_matches_the_textbook_values(k, n, lo, hi):
    a, b = wilson95(k, n)
    assert a == pytest.approx(lo, abs=5e-5) and b == pytest.approx(hi, abs=5e-5)


def test_ci95_is_the_student_t_interval():
    mean, half = ci95([1.0, 2.0, 3.0])
    assert mean == 2.0 and half == pytest.approx(4.303 * 1.0 / 3**0.5)
    assert ci95([5.0]) == (5.0, 0.0)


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
    # Titles for people: the scenario in words and the method's name (matplotlib's SVG keeps
    # each text as a comment beside its glyph paths).
    svg = (report / "fig1_trajectory_central_q.svg").read_text()
    assert "Two UAVs, two user clusters (5x5 grid)" in svg and "Centralized Q-learning" in svg
    assert "tiny_2uav:" not in svg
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
    from deepnoma.commands import evaluate
    from deepnoma.evaluation.report import write_report

    seen = {}

    def spy(report, out, **kwargs):
        seen.update(kwargs)
        # write_report's own defaults: what reproduce.py writes (tensorboard aside, for speed).
        return write_report(report, out, tensorboard=False)

    monkeypatch.setattr(evaluate, "write_report", spy)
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
