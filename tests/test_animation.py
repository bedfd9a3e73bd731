"""The test-episode animation: frames show the trajectory, GIFs decode, TensorBoard holds them."""

import io
import shutil
import subprocess

import numpy as np
import pytest
from helpers import paths
from matplotlib.text import Text
from PIL import Image
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
from torch.utils.tensorboard import SummaryWriter

from deepnoma.config import load_config
from deepnoma.envs import draw_user_sequence
from deepnoma.evaluation import animation
from deepnoma.evaluation.animation import (
    TrajectoryAnimation,
    add_gif,
    gif_summary,
    slot_demand_maps,
    write_animation,
)


@pytest.fixture(scope="module")
def paper():
    return load_config("paper_2uav")


@pytest.fixture(scope="module")
def traj(paper):
    return paths(paper.scenario.test_start, [(5, 5), (15, 5)], 40)  # [41, 2, 2]


def rgba_of_full_redraw(anim):
    """The current frame rendered by matplotlib from scratch (no cached background)."""
    buf = io.BytesIO()
    anim.fig.savefig(buf, format="rgba", dpi=anim.dpi)
    w, h = anim.size
    return np.frombuffer(buf.getvalue(), np.uint8).reshape(h, w, 4)


def test_the_gif_has_a_frame_per_slot_each_showing_that_slots_cells(paper, traj, tmp_path):
    rate = np.linspace(30.0, 48.0, 40)
    out = write_animation(paper.scenario, traj, tmp_path / "a.gif", sum_rate=rate, title="t")
    assert out.gif == tmp_path / "a.gif" and out.n_frames == 41
    with Image.open(out.gif) as im:
        assert im.format == "GIF" and im.n_frames == 41
        assert im.size == out.size
        assert im.info["loop"] == 0 and im.info["duration"] == pytest.approx(
            1000 / 6, abs=10
        )  # GIF: 10 ms units
    w, h = out.size
    assert 800 <= w <= 820 and 300 <= h <= 820  # readable, and no larger than needs be
    # Every text of the frame is at least 14 pixels tall (7 pt at the frame's resolution).
    anim = TrajectoryAnimation(paper.scenario, traj, sum_rate=rate, title="t")
    sizes = [t.get_fontsize() for t in anim.fig.findobj(Text) if t.get_text()]
    assert sizes and min(sizes) * anim.dpi / 72 >= 14
    # What the UAV markers held when each frame was grabbed: frame k is slot k's cells.
    np.testing.assert_array_equal(out.slots, np.arange(41))
    np.testing.assert_array_equal(out.positions, traj.astype(float))


def test_frame_k_draws_slot_k_with_its_title_and_trail(paper, traj):
    rate = np.linspace(30.0, 48.0, 40)
    collided = np.zeros(40, dtype=bool)
    collided[6] = True
    anim = TrajectoryAnimation(paper.scenario, traj, sum_rate=rate, collisions=collided, trail=3)
    for k in (0, 1, 7, 25, 40):
        anim.draw_frame(k)
        np.testing.assert_array_equal(anim.positions(), traj[k])
        status = anim.ax.get_title()
        assert status.startswith(f"slot {k}/40")
        if k == 0:
            assert status.endswith("start")
        else:
            assert f"sum-rate {rate[k - 1]:.2f} bit/s/Hz" in status
        assert ("collision" in status) == (k == 7)
        # The trail: the last min(k, 3) moves, ending at the current cell, newest strongest.
        for u, lines in enumerate(anim.trails):
            segs = np.array(lines.get_segments())
            assert len(segs) == min(k, 3)
            if k:
                np.testing.assert_array_equal(segs[-1][1], traj[k, u])
                np.testing.assert_array_equal(segs[0][0], traj[k - min(k, 3), u])
                alpha = lines.get_colors()[:, 3]
                assert np.all(np.diff(alpha) > 0)
    with pytest.raises(IndexError):
        anim.draw_frame(41)


def test_blitted_frames_equal_a_full_redraw(paper, traj):
    anim = TrajectoryAnimation(paper.scenario, traj, sum_rate=np.ones(40), title="same")
    for k in (0, 13, 40):
        np.testing.assert_array_equal(anim.render(k), rgba_of_full_redraw(anim))


def test_moving_users_show_the_map_of_each_slot(tmp_path):
    cfg = load_config("n4_uav_moving")
    scen = cfg.scenario
    test = cfg.eval.model_copy(update={"slots": 24, "draws": 8})
    maps = slot_demand_maps(scen, test)
    assert maps.shape == (25, 40, 20)
    # The map of realization 0 of the test's own draws, shifted so that entry k is what the
    # users served at cells[k] were drawn from.
    _, prob = draw_user_sequence(scen, 24, batch_size=8, seed=test.seed, with_probability=True)
    np.testing.assert_allclose(maps[3].reshape(-1), prob[2, 0].numpy())
    np.testing.assert_allclose(maps[0], maps[1])
    assert np.ptp(maps, axis=0).max() > 0  # the clusters move
    np.testing.assert_allclose(maps[1], scen.probability_map().numpy())  # they start as set
    starts = scen.test_start
    traj = paths(starts, [(7, 5), (7, 16), (33, 5), (33, 16)], 24)
    anim = TrajectoryAnimation(scen, traj, demand=maps)
    for k in (0, 10, 24):
        anim.draw_frame(k)
        np.testing.assert_allclose(anim.demand_mesh.get_array().reshape(20, 40), maps[k].T)
        # The blitted frame redraws the map; only the antialiased frame corners may differ.
        diff = np.abs(anim.render(k).astype(int) - rgba_of_full_redraw(anim).astype(int))
        assert (diff.max(-1) > 0).sum() <= 24
    assert "draw 0" in anim.fig.axes[1].get_ylabel()


def test_static_users_give_one_map(paper):
    maps = slot_demand_maps(paper.scenario, paper.eval)
    assert maps.shape == (41, 20, 10) and np.ptp(maps, axis=0).max() == 0
    np.testing.assert_array_equal(maps[0], paper.scenario.probability_map().numpy())


def test_a_long_test_is_shown_at_evenly_spaced_slots(paper):
    long = paths(paper.scenario.test_start, [(5, 5), (15, 5)], 500)
    anim = TrajectoryAnimation(paper.scenario, long, max_frames=50)
    assert anim.n_frames == 50 and anim.slots[0] == 0 and anim.slots[-1] == 500
    anim.draw_frame(49)
    np.testing.assert_array_equal(anim.positions(), long[500])
    assert anim.ax.get_title().startswith("slot 500/500")


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"sum_rate": np.ones(39)}, r"sum_rate has shape \(39,\); it must be \[40\]"),
        ({"collisions": np.ones(41, dtype=bool)}, r"collisions has shape \(41,\)"),
        ({"demand": np.ones((40, 20, 10))}, r"give \[41, 20, 10\]"),
        ({"trail": -1}, "trail"),
    ],
)
def test_bad_inputs_are_refused(paper, traj, kwargs, match):
    with pytest.raises(ValueError, match=match):
        TrajectoryAnimation(paper.scenario, traj, **kwargs)


def test_the_mp4_is_skipped_silently_without_ffmpeg(paper, traj, tmp_path, monkeypatch):
    monkeypatch.setattr(animation.mpl_animation.writers, "is_available", lambda name: False)
    out = write_animation(paper.scenario, traj[:6], tmp_path / "a", mp4=True)
    assert out.mp4 is None and out.gif == tmp_path / "a.gif"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.gif"]
    with pytest.raises(RuntimeError, match="ffmpeg"):
        TrajectoryAnimation(paper.scenario, traj[:6]).save(tmp_path / "a.mp4")


@pytest.mark.skipif(
    not animation.mpl_animation.writers.is_available("ffmpeg"), reason="needs ffmpeg"
)
def test_an_mp4_is_written_where_ffmpeg_is(paper, traj, tmp_path):
    out = write_animation(paper.scenario, traj[:6], tmp_path / "a.gif")
    assert out.mp4 == tmp_path / "a.mp4" and out.mp4.stat().st_size > 1000
    np.testing.assert_array_equal(out.positions, traj[:6].astype(float))
    if shutil.which("ffprobe"):  # the movie's frames are the GIF's: 800 px wide or more
        probe = subprocess.run(
            [
                "ffprobe",
                "-v",
                "error",
                "-select_streams",
                "v:0",
                "-show_entries",
                "stream=width,height",
                "-of",
                "csv=p=0",
                str(out.mp4),
            ],
            capture_output=True,
            text=True,
            check=True,
            timeout=60,
        )
        assert tuple(int(v) for v in probe.stdout.strip().split(",")) == out.size
        assert out.size[0] >= 800


def test_tensorboard_holds_the_gif_as_an_animated_image(paper, traj, tmp_path):
    out = write_animation(paper.scenario, traj[:11], tmp_path / "a.gif", sum_rate=np.ones(10))
    writer = SummaryWriter(log_dir=str(tmp_path / "tb"))
    add_gif(writer, "animation/central_q", out.gif.read_bytes(), global_step=3)
    writer.close()
    acc = EventAccumulator(str(tmp_path / "tb"), size_guidance={"images": 0})
    acc.Reload()
    assert acc.Tags()["images"] == ["animation/central_q"]
    (event,) = acc.Images("animation/central_q")
    assert event.step == 3 and (event.width, event.height) == out.size
    assert event.encoded_image_string == out.gif.read_bytes()
    with Image.open(io.BytesIO(event.encoded_image_string)) as im:
        assert im.format == "GIF" and im.n_frames == 11


def test_gif_summary_refuses_other_bytes():
    with pytest.raises(ValueError, match="not a GIF"):
        gif_summary("x", b"\x89PNG\r\n\x1a\n....")
