"""The figure functions: each writes a readable PNG and draws what its inputs say."""

import itertools
import xml.etree.ElementTree as ET

import matplotlib.image as mpimg
import numpy as np
import pytest
from helpers import paths
from matplotlib.collections import LineCollection, PathCollection
from matplotlib.colors import to_rgb
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from deepnoma.config import load_config
from deepnoma.config.schema import Cluster, GridConfig, ScenarioConfig, UserModel
from deepnoma.evaluation.figures import (
    FIGURE_FORMATS,
    method_label,
    parse_formats,
    plot_episode_returns,
    plot_learning_curves,
    plot_slot_rewards,
    plot_trajectories,
    save_figure,
    scenario_title,
)


@pytest.fixture(scope="module")
def paper():
    return load_config("paper_2uav").scenario


@pytest.fixture(scope="module")
def n4():
    return load_config("n4_uav").scenario


def texts(fig):
    """Every text of the axes but the (empty) direction arrows."""
    return [t.get_text() for ax in fig.axes for t in ax.texts if t.get_gid() != "direction"]


def arrows(ax):
    return [t for t in ax.texts if t.get_gid() == "direction"]


def uav_path(ax, u):
    """UAV u's drawn path: its LineCollection and its cell scatter (1-based u)."""
    (lines,) = [c for c in ax.collections if c.get_label() == f"UAV {u}"]
    (dots,) = [c for c in ax.collections if c.get_label() == f"UAV {u} cells"]
    assert isinstance(lines, LineCollection) and isinstance(dots, PathCollection)
    return lines, dots


def lightness(rgba):
    return float(np.mean(np.asarray(rgba)[:3]))


def legend_texts(fig):
    return [t.get_text() for leg in fig.legends for t in leg.get_texts()]


def load_png(path):
    assert path.is_file() and path.stat().st_size > 5_000
    return mpimg.imread(path)


# ---------------------------------------------------------------- Fig. 1/4: trajectories


def test_paper_trajectories_png_annotations_and_legend(paper, tmp_path):
    # Without hover a UAV ends on its target only at the right parity: 15 moves + 24 oscillating.
    traj = paths(paper.test_start, [(5, 5), (15, 5)], 39)
    assert tuple(traj[-1, 0]) == (5, 5) and traj.shape == (40, 2, 2)
    out = tmp_path / "sub" / "fig1.png"
    fig = plot_trajectories(paper, {"centralized": traj}, path=out)
    assert isinstance(fig, Figure)
    img = load_png(out)
    h, w = img.shape[:2]
    assert w == round(7.16 * 300) and h > 400 and 1.2 < w / h < 3.0  # a 20x10 grid is wide
    assert len(fig.axes) == 2  # one grid panel + the colorbar
    grid_ax, cbar_ax = fig.axes
    assert grid_ax.get_title() == "" and not fig.texts  # one panel: its caption names it
    assert cbar_ax.get_ylabel() == "presence probability"
    assert [int(t) for t in grid_ax.get_xticks()] == list(range(1, 21))
    assert [int(t) for t in grid_ax.get_yticks()] == list(range(1, 11))
    # (5, 5) is state 45; the other UAV ends next to (15, 5), oscillating around it.
    s2 = (traj[-1, 1, 0] - 1) * 10 + traj[-1, 1, 1]
    assert sorted(texts(fig)) == sorted(["s=45", f"s={s2}"])
    assert {"UAV 1", "UAV 2"} <= set(legend_texts(fig))
    # Each UAV path goes through its T+1 cells (within the small per-UAV display shift): T
    # segments from cell t to cell t+1, and one dot per cell.
    for u in (1, 2):
        lines, dots = uav_path(grid_ax, u)
        segments = np.array(lines.get_segments())
        assert segments.shape == (39, 2, 2)
        np.testing.assert_allclose(segments[:, 0], traj[:-1, u - 1], atol=0.25)
        np.testing.assert_allclose(segments[:, 1], traj[1:, u - 1], atol=0.25)
        np.testing.assert_allclose(dots.get_offsets(), traj[:, u - 1], atol=0.25)
    assert {"start", "end", "direction"} <= set(legend_texts(fig))


def test_paths_ramp_along_time_and_arrows_follow_the_moves(paper):
    traj = paths(paper.test_start, [(5, 5), (15, 5)], 39)
    fig = plot_trajectories(paper, {"m": traj})
    ax = fig.axes[0]
    for u in (1, 2):
        lines, dots = uav_path(ax, u)
        seg_light = [lightness(c) for c in lines.get_colors()]
        dot_light = [lightness(c) for c in dots.get_facecolors()]
        # Light at slot 0, full colour at the end, never lighter later: time reads along it.
        assert len(seg_light) == 39 and len(dot_light) == 40
        assert np.all(np.diff(seg_light) <= 1e-12) and np.all(np.diff(dot_light) <= 1e-12)
        assert dot_light[0] - dot_light[-1] > 0.2
    # Every arrow points along a real move of the trajectory: its tail sits halfway along the
    # move and its tip 78% along it, so the move's cells are recovered from the two.
    moves = {(u, *traj[t, u], *traj[t + 1, u]) for u in range(2) for t in range(39)}
    shifts = (-0.18, 0.18)  # the per-UAV display shift of two UAVs
    heads = arrows(ax)
    assert len(heads) >= 4
    for head in heads:
        tail, tip = np.array(head.xyann), np.array(head.xy)
        move = (tip - tail) / 0.28
        assert np.count_nonzero(np.abs(move) > 1e-9) == 1  # along one axis, as UAVs move
        found = []
        for u in range(2):
            a = np.round(tail - 0.5 * move - shifts[u]).astype(int)
            found.append((u, *a, *(a + np.round(move).astype(int))) in moves)
        assert any(found), (tail, tip)
    # The first and the last move of each UAV carry an arrow.
    for u in range(2):
        for t in (0, 38):
            a, b = traj[t, u] + shifts[u], traj[t + 1, u] + shifts[u]
            assert any(np.allclose(h.xy, a + 0.78 * (b - a)) for h in heads), (u, t)


def test_an_oscillating_uav_gets_one_arrow_per_direction_not_one_per_slot(paper):
    # Two moves, then 30 slots back and forth between (18, 5) and (17, 5): four distinct moves.
    cells = np.array([(20, 5), (19, 5), (18, 5)] + [(17, 5), (18, 5)] * 15)
    traj = np.stack([cells, cells + np.array([0, 3])], axis=1)
    heads = arrows(plot_trajectories(paper, {"m": traj}).axes[0])
    drawn = [(tuple(np.round(h.xyann, 3)), tuple(np.round(h.xy, 3))) for h in heads]
    assert len(drawn) == len(set(drawn))  # no move marked twice
    assert 2 * 2 <= len(drawn) <= 2 * 4  # first and last move at least, four moves at most


# ---------------------------------------------------------------- formats and titles


def test_figures_are_written_as_png_pdf_and_svg(paper, tmp_path):
    traj = paths(paper.test_start, [(5, 5), (15, 5)], 10)
    plot_trajectories(paper, {"m": traj}, path=tmp_path / "fig1.png", formats=FIGURE_FORMATS)
    png, pdf, svg = (tmp_path / f"fig1.{ext}" for ext in ("png", "pdf", "svg"))
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert pdf.read_bytes().startswith(b"%PDF") and b"%%EOF" in pdf.read_bytes()[-64:]
    root = ET.parse(svg).getroot()
    assert root.tag == "{http://www.w3.org/2000/svg}svg"
    assert float(root.get("width").removesuffix("pt")) > 300  # a real page, not an empty one
    # Without formats a path is written as a PNG, whatever its suffix (as before).
    plot_slot_rewards({"m": {"expected": np.ones(5)}}, path=tmp_path / "fig3.pdf")
    assert (tmp_path / "fig3.pdf").read_bytes()[:4] == b"\x89PNG"
    # One format, no suffix: the suffix is the format's.
    written = save_figure(Figure(), tmp_path / "plain", ["svg"])
    assert written == [tmp_path / "plain.svg"] and ET.parse(written[0]).getroot() is not None


@pytest.mark.parametrize(
    ("spec", "expected"),
    [
        ("png", ("png",)),
        ("png,pdf,svg", ("png", "pdf", "svg")),
        (" PDF , png,pdf", ("pdf", "png")),
        (["svg"], ("svg",)),
    ],
)
def test_parse_formats_accepts_lists(spec, expected):
    assert parse_formats(spec) == expected


@pytest.mark.parametrize(("spec", "fragment"), [("png,tiff", "'tiff'"), ("", "empty"), (",", "")])
def test_parse_formats_names_the_bad_value_and_the_allowed_ones(spec, fragment, tmp_path):
    with pytest.raises(ValueError, match="png, pdf, svg") as err:
        parse_formats(spec)
    assert fragment in str(err.value) and f"formats={spec!r}" in str(err.value)
    with pytest.raises(ValueError, match="tiff"):
        save_figure(Figure(), tmp_path / "x", ["png", "tiff"])
    assert list(tmp_path.iterdir()) == []  # refused before anything is written


def test_titles_describe_the_scenario_in_words():
    def title(preset, *overrides):
        return scenario_title(load_config(preset, list(overrides)).scenario)

    assert title("paper_2uav") == "Two UAVs, paper scenario (20x10 grid)"
    assert title("paper_2uav_los") == "Two UAVs, paper scenario (20x10 grid, line-of-sight channel)"
    assert title("paper_2uav", "scenario.channel.cell_size_m=100") == (
        "Two UAVs, paper scenario (20x10 grid, 100 m cells)"
    )
    assert title("n4_uav") == "Four UAVs, four user clusters (40x20 grid)"
    assert title("n4_uav_moving") == "Four UAVs, four moving user clusters (40x20 grid)"
    assert title("tiny_1uav") == "One UAV, one user cluster (5x5 grid)"
    assert "paper_2uav" not in title("paper_2uav")


def test_method_labels_are_readable_and_unknown_names_pass_through():
    assert method_label("central_q") == "Centralized Q-learning"
    assert method_label("decentral_q") == "Decentralized Q-learning"
    assert method_label("my_plugin_learner") == "my_plugin_learner"


def test_several_methods_get_one_panel_each(n4, tmp_path):
    starts = n4.test_start
    targets = [(7, 5), (7, 16), (33, 5), (33, 16)]
    trajs = {
        "centralized": paths(starts, targets, n4.episode_length),
        "decentralized": paths(starts, targets[::-1], n4.episode_length),
        "optimization": paths(targets, targets, 3),
    }
    out = tmp_path / "fig4.png"
    fig = plot_trajectories(n4, trajs, path=out)
    img = load_png(out)
    assert min(img.shape[:2]) > 600 and img.shape[1] == round(7.16 * 300)
    assert len(fig.axes) == 3 + 1
    assert [ax.get_title(loc="left") for ax in fig.axes[:3]] == [
        f"({k}) {name}" for k, name in zip("abc", trajs, strict=True)
    ]
    assert {f"UAV {u}" for u in range(1, 5)} <= set(legend_texts(fig))
    assert len(texts(fig)) == 3 * 4
    assert "s=125" in texts(fig)  # (7, 5) on the 40x20 grid: (7-1)*20+5


def test_large_grid_many_uavs_stays_legible(tmp_path):
    scen = ScenarioConfig(
        name="big",
        grid=GridConfig(nx=64, ny=32),
        n_uavs=8,
        users=UserModel(clusters=[Cluster(x=[10, 14], y=[5, 9]), Cluster(x=[50, 54], y=[20, 26])]),
    )
    starts = [(64, 10 + u) for u in range(8)]
    targets = [(12, 7), (52, 23), (20, 20), (40, 5), (30, 30), (5, 28), (60, 2), (33, 16)]
    fig = plot_trajectories(scen, {"a": paths(starts, targets, 90)}, path=tmp_path / "big.png")
    h, w = load_png(tmp_path / "big.png").shape[:2]
    assert w > 1200 and w / h > 1.3
    w_in, h_in = fig.get_size_inches()
    assert w_in == 7.16 and h_in < 6
    # 64 cells across 6 in: labels every other cell, none overlapping its neighbour.
    assert [int(t) for t in fig.axes[0].get_xticks()] == list(range(2, 65, 2))
    fig.canvas.draw()
    boxes = [t.get_window_extent() for t in fig.axes[0].get_xticklabels()]
    assert all(a.x1 < b.x0 for a, b in itertools.pairwise(boxes))


@pytest.mark.parametrize(
    ("bad", "match"),
    [
        (np.ones((41, 2), dtype=int), r"\[T\+1, N, 2\]"),
        (np.ones((41, 2, 3), dtype=int), r"\[T\+1, N, 2\]"),
        (np.ones((41, 3, 2), dtype=int), "n_uavs=2"),
        (np.full((41, 2, 2), 21), "off the 1-based 20x10 grid"),
        (np.full((41, 2, 2), 1.5), "integer"),
    ],
)
def test_bad_trajectories_raise(paper, bad, match):
    with pytest.raises(ValueError, match=match):
        plot_trajectories(paper, {"m": bad})


def test_no_methods_raise(paper):
    with pytest.raises(ValueError, match="non-empty dict"):
        plot_trajectories(paper, {})


# ---------------------------------------------------------------- Fig. 2/5: episode returns


def synthetic_returns(rng, n_episodes, level, seed_lengths):
    out = []
    for length in seed_lengths:
        e = np.arange(length)
        ret = level * (1 - np.exp(-e / (n_episodes / 5))) * 40 + rng.normal(0, 80, length)
        ret[rng.random(length) < 0.05] -= 50  # the occasional collision penalty
        out.append((e, ret))
    return out


def test_episode_returns_truncate_and_band(tmp_path):
    rng = np.random.default_rng(0)
    curves = {
        "centralized": synthetic_returns(rng, 3000, 45.0, [3000, 2800, 2900]),
        "decentralized": synthetic_returns(rng, 3000, 43.0, [3000]),
    }
    out = tmp_path / "fig2.png"
    fig = plot_episode_returns(curves, path=out, smooth=25, band="minmax")
    img = load_png(out)
    assert img.shape[1] > img.shape[0] > 400
    (ax,) = fig.axes
    lines = ax.get_lines()
    assert len(lines) == 2
    assert len(lines[0].get_xdata()) == 2800  # truncated to the shortest seed
    assert len(lines[1].get_xdata()) == 3000
    assert ax.get_xlabel() == "episode"
    assert ax.get_ylabel() == "cumulative reward"
    assert legend_texts(fig) == ["centralized (3 seeds)", "decentralized (1 seed)"]
    (legend,) = fig.legends
    assert "25 episodes" in legend.get_title().get_text()
    # The min-max band: the seeds' smoothed range (one seed gets none).
    (band,) = ax.collections
    ys = np.stack([y[:2800] for _, y in curves["centralized"]])
    ys = np.stack(
        [np.convolve(y, np.ones(25))[: y.size] / np.minimum(np.arange(1, 2801), 25) for y in ys]
    )
    top = band.get_paths()[0].vertices[:, 1]
    assert top.max() == pytest.approx(ys.max()) and top.min() == pytest.approx(ys.min())
    # Smoothing is a trailing mean: the first point is the seeds' mean first return.
    first = np.mean([y[0] for _, y in curves["centralized"]])
    assert lines[0].get_ydata()[0] == pytest.approx(first)


def test_episode_returns_std_band_and_smoothing_value():
    e = np.arange(10)
    curves = {"m": [(e, np.arange(10.0)), (e, np.arange(10.0) + 2)]}
    fig = plot_episode_returns(curves, smooth=3, band="std")
    y = fig.axes[0].get_lines()[0].get_ydata()
    # mean of the seeds is arange + 1; trailing 3-mean at index 5 is mean(5, 6, 7) - 1 + 1 = 5.
    assert y[5] == pytest.approx(5.0)
    assert y[0] == pytest.approx(1.0)
    # ±1 std (ddof 0) of the two seeds, which differ by 2 everywhere: mean ± 1.
    (band,) = fig.axes[0].collections
    edge = band.get_paths()[0].vertices[:, 1]
    assert edge.max() == pytest.approx(y.max() + 1) and edge.min() == pytest.approx(y.min() - 1)


@pytest.mark.parametrize(
    ("curves", "kwargs", "match"),
    [
        ({"m": []}, {}, "empty"),
        ({"m": [(np.arange(5), np.arange(4))]}, {}, "5 episode indices but 4 returns"),
        ({"m": [(np.arange(5), np.arange(5))]}, {"smooth": 0}, "smooth"),
        ({"m": [(np.arange(5), np.arange(5))]}, {"band": "iqr"}, "band"),
        ({"m": [(np.arange(5), np.arange(5))]}, {"width": "triple"}, "width='triple'"),
        ({"m": [(np.arange(5), np.arange(5))]}, {"width": 1.0}, "2.5 to 20"),
    ],
)
def test_episode_returns_bad_input(curves, kwargs, match):
    with pytest.raises(ValueError, match=match):
        plot_episode_returns(curves, **kwargs)


# ---------------------------------------------------------------- Fig. 3/6: slot rewards


def test_slot_rewards_two_panels_identical_curves_distinct(tmp_path):
    rng = np.random.default_rng(1)
    t = np.arange(40)
    ramp = 48.5 - 30 * np.exp(-t / 5)
    flat = np.full(40, 48.54)
    results = {
        "centralized": {
            "expected": ramp,
            "std_error": np.full(40, 0.4),
            "realization": ramp + rng.normal(0, 3, 40),
        },
        "decentralized": {"expected": ramp - 1, "realization": ramp - 1 + rng.normal(0, 3, 40)},
        "optimization": {"expected": flat, "realization": flat + rng.normal(0, 3, 40)},
        "oracle_static": {"expected": flat.copy(), "realization": flat + rng.normal(0, 3, 40)},
    }
    out = tmp_path / "fig6.png"
    fig = plot_slot_rewards(results, path=out, zoom_slots=20)
    img = load_png(out)
    assert img.shape[1] > 2.5 * img.shape[0]
    assert len(fig.axes) == 3 and not fig.texts  # no figure title
    ax_exp, ax_zoom, _ = fig.axes
    assert [ax.get_title(loc="left") for ax in fig.axes] == ["(a)", "(b)", "(c)"]
    assert [ax.get_title() for ax in fig.axes] == ["", "", ""]
    assert ax_exp.get_xlabel() == "time slot" and ax_exp.get_ylabel() == "sum-rate (bit/s/Hz)"
    for ax in fig.axes:
        lines = ax.get_lines()
        assert len(lines) == 4
        assert list(lines[0].get_xdata()) == list(range(1, 41))
        styles = {(ln.get_linestyle(), ln.get_marker()) for ln in lines}
        assert len(styles) == 4
    opt, orc = ax_exp.get_lines()[2:]
    np.testing.assert_array_equal(opt.get_ydata(), orc.get_ydata())
    assert opt.get_linewidth() != orc.get_linewidth()
    assert opt.get_markevery() != orc.get_markevery()
    assert "oracle_static" in legend_texts(fig)
    # The zoomed panel shows the last 20 slots on a y axis fitted to them (lines and the 1.96
    # s.e. band, 12% margins), so the 1 bit/s/Hz steady-state gap fills most of it.
    assert ax_zoom.get_xlim() == (20.5, 40.5)
    lo, hi = ax_zoom.get_ylim()
    low = min(ramp[20:].min() - 1.96 * 0.4, (ramp[20:] - 1).min())
    high = max(ramp[20:].max() + 1.96 * 0.4, 48.54)
    assert lo == pytest.approx(low - 0.12 * (high - low))
    assert hi == pytest.approx(high + 0.12 * (high - low))
    assert ax_exp.get_ylim()[1] - ax_exp.get_ylim()[0] > 5 * (hi - lo)


def band_patches(fig):
    """The patch of each legend entry drawn as a line over its band (first of its tuple)."""
    (legend,) = fig.legends
    return [h for h in legend.legend_handles if isinstance(h, Patch)]


def test_slot_rewards_band_patches_match_their_bands():
    t = np.arange(10.0)
    results = {
        "a": {"expected": t, "std_error": np.full(10, 0.5)},
        "b": {"expected": t + 1, "std_error": np.full(10, 0.25)},
    }
    fig = plot_slot_rewards(results, width="single")
    ax = fig.axes[0]
    fills = [c.get_facecolor()[0] for c in ax.collections]
    patches = band_patches(fig)
    assert len(patches) == len(fills) == 2
    # Each entry shows its band's own colour and opacity, which is its line's colour.
    for patch, fill, line in zip(patches, fills, ax.get_lines(), strict=True):
        np.testing.assert_allclose(patch.get_facecolor(), fill)
        np.testing.assert_allclose(fill[:3], to_rgb(line.get_color()))
    # The band is ±1.96 standard errors.
    edge = ax.collections[0].get_paths()[0].vertices[:, 1]
    assert edge.max() == pytest.approx(9 + 0.98) and edge.min() == pytest.approx(-0.98)


def test_slot_rewards_bad_input():
    with pytest.raises(ValueError, match="no 'expected'"):
        plot_slot_rewards({"m": {"realization": np.ones(5)}})
    with pytest.raises(ValueError, match="has 4 slots but 'expected' has 5"):
        plot_slot_rewards({"m": {"expected": np.ones(5), "std_error": np.ones(4)}})
    with pytest.raises(ValueError, match="1-D"):
        plot_slot_rewards({"m": {"expected": np.ones((5, 2))}})


# ---------------------------------------------------------------- learning curves


def synthetic_run(rng, n_points, frames_per_point, seconds_per_frame, level):
    frames = np.arange(1, n_points + 1) * frames_per_point
    value = level * (1 - np.exp(-frames / (frames[-1] / 4))) + rng.normal(0, 0.5, n_points)
    wall = np.cumsum(rng.uniform(0.8, 1.2, n_points) * frames_per_point * seconds_per_frame)
    return {"frames": frames, "wall_time": wall, "value": value}


def test_learning_curves_two_panels_reference_and_interpolation(tmp_path):
    rng = np.random.default_rng(2)
    curves = {
        "tabular_q": [synthetic_run(rng, k, 10_000, 2e-5, 47.0) for k in (30, 25, 28)],
        "dqn": [synthetic_run(rng, k, 20_000, 1e-4, 48.0) for k in (15, 12)],
        "single": [synthetic_run(rng, 10, 5_000, 1e-5, 40.0)],
    }
    out = tmp_path / "learning.png"
    fig = plot_learning_curves(
        curves, path=out, reference={"oracle_static": 48.54}, xscale="linear"
    )
    img = load_png(out)
    assert img.shape[1] > 1.8 * img.shape[0]
    assert len(fig.axes) == 2
    ax_f, ax_w = fig.axes
    assert ax_f.get_xlabel() == "env steps" and ax_w.get_xlabel() == "wall time (s)"
    assert ax_f.get_xscale() == ax_w.get_xscale() == "linear"
    for ax in fig.axes:
        lines = ax.get_lines()
        assert len(lines) == 3 + 1
        assert list(lines[-1].get_ydata()) == [48.54, 48.54]
    # The common frame grid spans only what every tabular_q seed covers: 10k..250k.
    x = ax_f.get_lines()[0].get_xdata()
    assert x[0] == pytest.approx(10_000) and x[-1] == pytest.approx(250_000)
    assert "oracle_static = 48.54" in legend_texts(fig)
    assert "tabular_q (3 seeds)" in legend_texts(fig)
    # A single seed is drawn on its own points, with no band.
    assert len(ax_f.get_lines()[2].get_xdata()) == 10
    assert len(ax_f.collections) == 2 and len(band_patches(fig)) == 2


def test_learning_curve_bands_are_t_intervals_over_seeds():
    frames, wall = np.array([1.0, 2.0, 3.0]), np.array([0.1, 0.2, 0.3])
    values = [np.array([1.0, 2.0, 3.0]), np.array([2.0, 4.0, 3.0]), np.array([3.0, 6.0, 3.0])]
    seeds = [{"frames": frames, "wall_time": wall, "value": v} for v in values]
    fig = plot_learning_curves({"m": seeds}, xscale="linear")
    ax = fig.axes[0]
    (band,) = ax.collections
    # Up to frame 2 seed k is k * frame (mean 2 x, s = x): the band is 2 x ± t x / sqrt(3)
    # with t_{0.975, 2} = 4.303; at frame 3 the seeds agree and the band closes.
    t = 4.302652729749464
    edge = band.get_paths()[0].vertices
    x, y = edge[edge[:, 0] <= 2.0].T
    assert x.size > 100
    np.testing.assert_allclose(np.abs(y - 2 * x), t * x / np.sqrt(3))
    assert np.allclose(edge[np.isclose(edge[:, 0], 3.0), 1], 3.0)
    (patch,) = band_patches(fig)
    np.testing.assert_allclose(patch.get_facecolor(), band.get_facecolor()[0])


def test_learners_of_different_budgets_get_a_log_axis():
    rng = np.random.default_rng(3)
    curves = {
        "tabular": [synthetic_run(rng, 30, 1_000_000, 2e-6, 47.0) for _ in range(2)],
        "deep": [synthetic_run(rng, 20, 20_000, 1e-3, 48.0) for _ in range(2)],
    }
    fig = plot_learning_curves(curves)  # 30M against 400k frames
    ax_f, _ = fig.axes
    assert ax_f.get_xscale() == "log" and ax_f.get_xlabel() == "env steps (log scale)"
    # Spread evenly on the log axis: the deep learner's points are not squeezed at the start.
    x = ax_f.get_lines()[1].get_xdata()
    np.testing.assert_allclose(np.diff(np.log(x)), np.log(x[1] / x[0]))
    same = {"a": curves["tabular"], "b": [synthetic_run(rng, 25, 1_000_000, 2e-6, 47.0)]}
    assert plot_learning_curves(same).axes[0].get_xscale() == "linear"


def test_learning_curves_bad_input():
    good = {"frames": np.arange(3), "wall_time": np.arange(3.0), "value": np.ones(3)}
    with pytest.raises(ValueError, match="no 'wall_time'"):
        plot_learning_curves({"m": [{"frames": np.arange(3), "value": np.ones(3)}]})
    with pytest.raises(ValueError, match="non-decreasing"):
        plot_learning_curves({"m": [{**good, "frames": np.array([0, 2, 1])}]})
    with pytest.raises(ValueError, match="no common"):
        late = {**good, "frames": np.arange(10, 13)}
        plot_learning_curves({"m": [good, late]})
    with pytest.raises(ValueError, match="empty"):
        plot_learning_curves({"m": []})


def test_figures_render_for_tensorboard(paper):
    from torch.utils.tensorboard._utils import figure_to_image

    traj = paths(paper.test_start, [(5, 5), (15, 5)], 10)
    img = figure_to_image(plot_trajectories(paper, {"m": traj}), close=False)
    assert img.ndim == 3 and img.shape[0] in (3, 4) and img.shape[1] > 100


def test_the_print_check_finds_what_a_screen_figure_gets_wrong():
    from helpers import print_problems

    fig = Figure(figsize=(8.0, 4.0))
    ax = fig.subplots()
    ax.plot([0, 1], [0, 1])
    ax.set_title("a title")
    fig.suptitle("another")
    ax.text(0.5, 0.5, "small", fontsize=6)
    handles = [Line2D([], [], label=f"m{i}") for i in range(5)]
    fig.legend(handles=handles, ncol=4)
    problems = print_problems(fig, 3.5)
    assert "8.0 in wide, not 3.5" in problems
    assert "'small' at 6.0 pt" in problems
    assert "an axes title 'a title'" in problems and "a figure title 'another'" in problems
    assert "a legend of 5 entries in 4 columns leaves one alone" in problems


@pytest.mark.parametrize("width", ["single", "double", 5.0])
def test_every_figure_function_prints_at_its_width(paper, width):
    from helpers import print_problems

    from deepnoma import stats
    from deepnoma.evaluation.figures import (
        figure_width,
        plot_aggregate_intervals,
        plot_performance_profiles,
        plot_probability_of_improvement,
    )

    rng = np.random.default_rng(4)
    names = ["Centralized Q-learning", "Decentralized Q-learning", "Independent Q-learning"]
    traj = paths(paper.test_start, [(5, 5), (15, 5)], 39)
    e = np.arange(400)
    est = {n: stats.aggregate_estimates(rng.uniform(0.8, 1, (3, 1)), 0, 200) for n in names}
    taus = np.linspace(0, 1, 11)
    figs = [
        plot_trajectories(paper, {"m": traj}, width=width),
        plot_trajectories(paper, {"a": traj, "b": traj, "c": traj}, width=width),
        plot_episode_returns({n: [(e, rng.normal(0, 1, 400))] * 2 for n in names}, width=width),
        plot_slot_rewards(
            {n: {"expected": np.ones(40), "realization": np.ones(40)} for n in names},
            zoom_slots=20,
            width=width,
        ),
        plot_learning_curves(
            {n: [synthetic_run(rng, 10, 1000 * (i + 1), 1e-4, 40.0)] for i, n in enumerate(names)},
            reference={"Best fixed placement (oracle_static)": 48.5},
            width=width,
        ),
        plot_aggregate_intervals(est, width=width),
        plot_performance_profiles(
            taus, {n: {"fraction": 1 - taus, "low": None, "high": None} for n in names}, width=width
        ),
        plot_probability_of_improvement([(names[0], names[1], (0.6, 0.4, 0.8))], width=width),
    ]
    for fig in figs:
        assert print_problems(fig, figure_width(width)) == []
