"""The test episode as an animation: the UAVs flying over the demand map, one frame a slot.

* ``slot_demand_maps`` — the user presence probability the test's users were drawn from, per
  slot: the static map for static user models, and for moving or time-varying users the map of
  realization 0 of the test's common draws (the realization ``TestResult.cells`` shows), slot by
  slot, from ``draw_user_sequence(..., with_probability=True)`` with the test's own seed and
  number of draws (so it is exactly the map those users came from; nothing to compute for
  static users).
* ``TrajectoryAnimation`` — the figure and its per-frame artists: the grid shaded by the demand
  map, each UAV at its slot-``t`` cell with a fading trail of its last moves, its start cell, and
  the slot number and the slot's expected sum-rate in the title.
* ``write_animation`` — render it to a GIF (matplotlib's ``PillowWriter``) and, where ffmpeg is
  installed (``matplotlib.animation.writers.is_available("ffmpeg")``: ``shutil.which`` of
  matplotlib's ``animation.ffmpeg_path``, ``ffmpeg`` by default), an MP4 (``FFMpegWriter``);
  without ffmpeg the MP4 is skipped silently and the GIF is the animation. Frames are at least
  ``MIN_WIDTH_PX`` (800) pixels wide, with text of at least 14 pixels.
* ``add_gif`` — log a GIF to TensorBoard as an animated image: the image dashboard plays an
  image summary whose encoded bytes are a GIF, which is what ``SummaryWriter.add_video`` writes
  too, but add_video needs moviepy to encode; here the GIF is already encoded.

Like ``deepnoma.evaluation.figures``, nothing here imports pyplot: figures are plain
``matplotlib.figure.Figure`` objects, rendered by the Agg canvas, with no GUI backend.
"""

from __future__ import annotations

import io
import math
import textwrap
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import matplotlib
import numpy as np
import torch
from matplotlib import animation as mpl_animation
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection, QuadMesh
from matplotlib.colors import ListedColormap
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from deepnoma.envs import draw_user_sequence
from deepnoma.evaluation.figures import _check_trajectory, _colour

if TYPE_CHECKING:
    from matplotlib.artist import Artist
    from PIL import Image
    from torch.utils.tensorboard import SummaryWriter

    from deepnoma.config.schema import EvalConfig, ScenarioConfig

__all__ = [
    "MIN_WIDTH_PX",
    "AnimationFiles",
    "TrajectoryAnimation",
    "add_encoded_image",
    "add_gif",
    "frame_dpi",
    "gif_summary",
    "image_summary",
    "slot_demand_maps",
    "write_animation",
]

MIN_WIDTH_PX = 800
"""Least width of a frame in pixels: the resolution is chosen to reach it (``frame_dpi``)."""
FPS = 6
"""Frames (slots) per second of the GIF and the MP4."""
TRAIL = 6
"""Moves of each UAV's trail, fading from its current cell backwards."""
MAX_FRAMES = 200
"""At most this many frames: a longer test is shown at evenly spaced slots (first and last kept)."""

_WIDTH_IN = 5.6  # figure width; the grid takes what the margins leave
_MAX_GRID_H_IN = 4.2  # tall grids are limited by height instead
_LEFT, _RIGHT, _BOTTOM, _LEGEND, _TOP = 0.42, 0.78, 0.36, 0.26, 0.62  # margins in inches
_FS = 8.5  # font size of the frame's text, in points (about 17 px at 800 px wide)


def slot_demand_maps(scenario: ScenarioConfig, cfg: EvalConfig) -> np.ndarray:
    """The user presence probability of each slot of the test, aligned with its cells.

    Entry ``k`` is the map the users of slot ``k`` were drawn from, i.e. the users served at
    ``TestResult.cells[k]`` and counted in ``TestResult.reward[:, k - 1]``; entry 0 (the
    start, before any users) repeats slot 1's. Static user models give their one map in every
    entry; moving and time-varying models give realization 0 of the common draws
    (``common_draws(scenario, cfg)``: the same seed and number of draws, so the same users;
    ``draw_user_sequence`` keeps that one realization's probabilities).

    Args:
        scenario: The scenario.
        cfg: The test (``slots``, ``draws`` and ``seed`` are used).

    Returns:
        ``[T + 1, Nx, Ny]`` float64 in [0, 1], ``[k, x - 1, y - 1]`` for cell ``(x, y)``, with
        ``T = cfg.slots``. Read-only when one map is broadcast over the slots.
    """
    nx, ny, slots = scenario.grid.nx, scenario.grid.ny, cfg.slots
    pmap = scenario.probability_map(torch.float64).cpu().numpy()
    if scenario.users.is_static:
        return np.broadcast_to(pmap, (slots + 1, nx, ny))
    index = scenario.users.build(nx, ny, 1, torch.device("cpu")).candidate_index.cpu().numpy()
    _, prob = draw_user_sequence(
        scenario,
        slots,
        batch_size=cfg.draws,
        seed=cfg.seed,
        with_probability=True,
        probability_rows=1,
    )  # prob: [T + 1, 1, C] over the candidate cells; row t drew the users of step t
    grid = np.zeros((slots + 1, nx * ny))
    grid[:, index] = prob[:, 0].cpu().numpy()
    # The users served at cells[k] (k >= 1) came from step k - 1's probabilities.
    return grid[np.maximum(np.arange(slots + 1) - 1, 0)].reshape(slots + 1, nx, ny)


def frame_dpi(width_in: float) -> float:
    """The least whole resolution at which a frame ``width_in`` inches wide is 800 px or more."""
    return float(math.ceil(MIN_WIDTH_PX / width_in))


def _frame_slots(n_slots: int, max_frames: int | None) -> np.ndarray:
    """The slot shown by each frame: ``0..T``, or ``max_frames`` of them evenly spread."""
    if max_frames is None or n_slots + 1 <= max_frames:
        return np.arange(n_slots + 1)
    if max_frames < 2:
        raise ValueError(f"max_frames must be at least 2 (first and last slot), got {max_frames}")
    return np.unique(np.round(np.linspace(0, n_slots, max_frames)).astype(np.int64))


def _tick_step(cell_pt: float) -> int:
    """Label every k-th cell so that two-digit labels at ``_FS`` points do not collide."""
    return max(1, int(np.ceil(2.2 * _FS / max(cell_pt, 1e-6))))


class TrajectoryAnimation:
    """The test episode of one method as a figure whose artists ``draw_frame`` sets per slot.

    Frame ``k`` shows slot ``t = slots[k]`` (``0..T``, all of them unless the test is longer
    than ``max_frames``): the grid shaded by the demand map of slot ``t``, each UAV at
    ``cells[t]`` (a dot in its colour) with a trail of its last ``trail`` moves fading out
    with age, the start cells as hollow squares, and the title ``slot t/T · sum-rate r bit/s/Hz``
    (``r = sum_rate[t - 1]``, the reward earned at ``cells[t]``; "start" at slot 0).

    Attributes:
        fig: The figure, ``fig.get_size_inches() * dpi`` pixels.
        ax: The grid axes.
        slots: ``[F]`` int64 slot of each frame.
        dpi: Resolution the frames are rendered at.
        cells: ``[T + 1, N, 2]`` int64 1-based cells, as given.
    """

    def __init__(
        self,
        scenario: ScenarioConfig,
        cells: np.ndarray | torch.Tensor,
        sum_rate: np.ndarray | Sequence[float] | None = None,
        demand: np.ndarray | None = None,
        title: str | None = None,
        collisions: np.ndarray | Sequence[bool] | None = None,
        trail: int = TRAIL,
        max_frames: int | None = MAX_FRAMES,
        dpi: float | None = None,
        demand_label: str | None = None,
    ) -> None:
        """Build the figure and its artists at frame 0.

        Args:
            scenario: The scenario: grid, ``n_uavs`` and (without ``demand``) its map.
            cells: ``[T + 1, N, 2]`` 1-based ``(x, y)`` cells, slot 0 the start
                (``TestResult.cells``).
            sum_rate: ``[T]`` sum-rate of slots ``1..T`` (e.g. ``TestResult.expected``); the
                title shows no rate when None.
            demand: ``[T + 1, Nx, Ny]`` per-slot map aligned with ``cells``
                (``slot_demand_maps``) or ``[Nx, Ny]`` for every slot; None:
                ``scenario.probability_map()`` (slot 0's map, static).
            title: Text above the frames (e.g. the scenario and the method).
            collisions: ``[T]`` True where the UAVs shared a cell; such frames say so.
            trail: Moves shown behind each UAV (0: none).
            max_frames: Most frames; a longer test shows evenly spaced slots. None: all.
            dpi: Frame resolution; None: the least that makes a frame ``MIN_WIDTH_PX`` wide.
            demand_label: The colorbar's label. By default "presence probability", with
                "(draw 0)" for a per-slot map (realization 0 of the test's draws) and
                "(slot 0)" for a dynamic user model shown by one map.

        Raises:
            ValueError: For cells that are not ``[T + 1, N, 2]`` on the grid, a ``sum_rate``
                or ``collisions`` that is not ``[T]``, a ``demand`` of the wrong shape, or a
                negative ``trail``.
        """
        self.cells = _check_trajectory(cells, "cells", scenario)
        n_slots, n = self.cells.shape[0] - 1, self.cells.shape[1]
        nx, ny = scenario.grid.nx, scenario.grid.ny
        self._n_slots = n_slots
        self._rate = None if sum_rate is None else self._per_slot(sum_rate, n_slots, "sum_rate")
        self._collided = (
            None
            if collisions is None
            else self._per_slot(collisions, n_slots, "collisions").astype(bool)
        )
        if trail < 0:
            raise ValueError(f"trail must be 0 or more moves, got {trail}")
        self._trail = trail
        if demand is None:
            demand = scenario.probability_map(torch.float64).cpu().numpy()
        demand = np.asarray(demand, dtype=np.float64)
        if demand.shape == (nx, ny):
            demand = demand[None]
        elif demand.shape != (n_slots + 1, nx, ny):
            raise ValueError(
                f"demand has shape {demand.shape}; give [{n_slots + 1}, {nx}, {ny}] (one map "
                f"per slot 0..{n_slots}) or [{nx}, {ny}]"
            )
        # A map that never changes is drawn once: no per-frame mesh update to render.
        self._maps = demand if np.ptp(demand, axis=0).max(initial=0.0) > 0 else demand[:1]
        self.slots = _frame_slots(n_slots, max_frames)
        self._colours = [_colour(u) for u in range(n)]

        grid_w = _WIDTH_IN - _LEFT - _RIGHT
        cell_in = min(grid_w / nx, _MAX_GRID_H_IN / ny)
        grid_w, grid_h = cell_in * nx, cell_in * ny
        width = _LEFT + grid_w + _RIGHT
        height = _BOTTOM + _LEGEND + grid_h + _TOP
        self.dpi = frame_dpi(width) if dpi is None else float(dpi)
        # Even pixel sizes, which H.264 needs: the GIF and the MP4 then have the same frames.
        width, height = mpl_animation.adjusted_figsize(width, height, self.dpi, 2)
        # A fixed layout (no layout engine): every frame is drawn without re-solving it.
        self.fig = Figure(figsize=(width, height), dpi=self.dpi)
        ax = self.fig.add_axes(
            (_LEFT / width, (_BOTTOM + _LEGEND) / height, grid_w / width, grid_h / height)
        )
        self.ax = ax
        cmap = ListedColormap(matplotlib.colormaps["Greys"](np.linspace(0.0, 0.42, 256)))
        self._mesh = ax.pcolormesh(
            np.arange(nx + 1) + 0.5,
            np.arange(ny + 1) + 0.5,
            self._maps[0].T,
            cmap=cmap,
            vmin=0.0,
            vmax=1.0,
            shading="flat",
            zorder=0,
        )
        cell_pt = cell_in * 72.0
        step = _tick_step(cell_pt)
        ax.set_xticks(np.arange(1, nx + 1, step))
        ax.set_yticks(np.arange(1, ny + 1, step))
        ax.tick_params(labelsize=_FS - 0.5, length=2, pad=1.5)
        self._cell_lines = None
        if cell_pt >= 5.0:  # cell lines only where cells are wide enough to be told apart
            # One collection, not a minor tick per line: ticks are what a frame costs most.
            xs, ys = np.arange(nx + 1) + 0.5, np.arange(ny + 1) + 0.5
            edges = [((x, 0.5), (x, ny + 0.5)) for x in xs]
            edges += [((0.5, y), (nx + 0.5, y)) for y in ys]
            self._cell_lines = LineCollection(edges, colors="0.8", linewidths=0.4, zorder=1)
            ax.add_collection(self._cell_lines, autolim=False)
        ax.set_xlim(0.5, nx + 0.5)
        ax.set_ylim(0.5, ny + 0.5)
        ax.set_xlabel("x", fontsize=_FS, labelpad=0)
        ax.set_ylabel("y", fontsize=_FS, labelpad=0)
        cax = self.fig.add_axes(
            (
                (_LEFT + grid_w + 0.12) / width,
                (_BOTTOM + _LEGEND) / height,
                0.1 / width,
                grid_h / height,
            )
        )
        cbar = self.fig.colorbar(self._mesh, cax=cax)
        if demand_label is None:
            demand_label = "presence probability"
            if self._maps.shape[0] > 1:
                demand_label += " (draw 0)"
            elif not scenario.users.is_static:  # a dynamic model shown by its first map
                demand_label += " (slot 0)"
        cbar.set_label(demand_label, fontsize=_FS - 0.5, labelpad=2)
        cbar.ax.tick_params(labelsize=_FS - 1, length=2, pad=1)

        marker_pt = float(np.clip(cell_pt * 0.7, 4.0, 11.0))
        start = self.cells[0]
        self._starts = ax.scatter(
            start[:, 0],
            start[:, 1],
            s=(marker_pt * 1.25) ** 2,
            marker="s",
            facecolors="none",
            edgecolors=self._colours,
            linewidths=1.2,
            zorder=2,
        )
        self._trails = []
        for _ in range(n):
            lines = LineCollection(
                [], linewidths=max(1.0, marker_pt * 0.3), capstyle="round", zorder=3
            )
            ax.add_collection(lines, autolim=False)
            self._trails.append(lines)
        self._uavs = ax.scatter(
            start[:, 0],
            start[:, 1],
            s=marker_pt**2,
            c=self._colours,
            edgecolors="black",
            linewidths=0.7,
            zorder=4,
        )
        self._status = ax.set_title("", fontsize=_FS + 0.5, pad=3)
        if title:
            chars = max(30, int(width * 72 / (0.52 * (_FS + 0.5))))
            self.fig.text(
                0.5,
                1.0 - 0.06 / height,
                textwrap.fill(title, chars),
                ha="center",
                va="top",
                fontsize=_FS + 0.5,
            )
        handles = [
            Line2D([], [], ls="", marker="o", color=c, mec="black", ms=5, label=f"UAV {u + 1}")
            for u, c in enumerate(self._colours)
        ]
        handles.append(
            Line2D([], [], ls="", marker="s", color="none", mec="0.3", ms=5, label="start")
        )
        self.fig.legend(
            handles=handles,
            loc="lower center",
            bbox_to_anchor=(0.5, 0.0),
            ncol=min(len(handles), 5),
            fontsize=_FS - 0.5,
            frameon=False,
            handletextpad=0.2,
            columnspacing=0.8,
            borderaxespad=0.1,
        )
        # Blitting: everything that stays is rendered once into a cached background; a frame
        # restores it and draws only the artists that change (a full redraw costs 20x more,
        # mostly the tick labels). A per-slot map is redrawn too, so the artists above it
        # (cell lines, start squares, the axes frame) are redrawn with it, in z-order.
        moving: list[Artist] = [*self._trails, self._uavs, self._status]
        if self._maps.shape[0] > 1:
            moving += [self._mesh, self._starts, *ax.spines.values()]
            if self._cell_lines is not None:
                moving.append(self._cell_lines)
        self._animated = sorted(moving, key=lambda a: a.get_zorder())
        for artist in self._animated:
            artist.set_animated(True)
        self.draw_frame(0)
        self._canvas = FigureCanvasAgg(self.fig)
        self._canvas.draw()
        self._background = self._canvas.copy_from_bbox(self.fig.bbox)

    @staticmethod
    def _per_slot(values: object, n_slots: int, what: str) -> np.ndarray:
        arr = np.asarray(values.detach().cpu() if isinstance(values, torch.Tensor) else values)
        if arr.shape != (n_slots,):
            raise ValueError(
                f"{what} has shape {arr.shape}; it must be [{n_slots}], one value per slot "
                f"1..{n_slots} of the {n_slots + 1} cells"
            )
        return arr

    @property
    def trails(self) -> list[LineCollection]:
        """Each UAV's trail: the ``min(t, trail)`` moves up to the frame's slot, oldest first."""
        return list(self._trails)

    @property
    def demand_mesh(self) -> QuadMesh:
        """The ``QuadMesh`` of the demand map; its array is ``[Ny, Nx]`` (rows are y)."""
        return self._mesh

    @property
    def n_frames(self) -> int:
        """How many frames the animation has."""
        return int(self.slots.size)

    @property
    def size(self) -> tuple[int, int]:
        """``(width, height)`` of a frame in pixels (the canvas the frames are rendered on)."""
        w, h = self._canvas.get_width_height()
        return int(w), int(h)

    def status(self, slot: int) -> str:
        """The title of the frame showing ``slot``: slot number, sum-rate, collision."""
        text = f"slot {slot}/{self._n_slots}"
        if slot == 0:
            return text + " · start"
        if self._rate is not None:
            text += f" · sum-rate {float(self._rate[slot - 1]):.2f} bit/s/Hz"
        if self._collided is not None and self._collided[slot - 1]:
            text += " · collision"
        return text

    def draw_frame(self, k: int) -> list[Artist]:
        """Set every moving artist to frame ``k`` (slot ``slots[k]``); return those artists.

        Args:
            k: Frame index in ``0..n_frames - 1``.

        Returns:
            The artists changed: the UAV markers, the trails, the title and (for a per-slot
            map) the demand mesh.
        """
        if not 0 <= k < self.n_frames:
            raise IndexError(f"frame {k} is outside 0..{self.n_frames - 1}")
        t = int(self.slots[k])
        changed: list[Artist] = []
        if self._maps.shape[0] > 1:
            self._mesh.set_array(self._maps[t].T)
            changed.append(self._mesh)
        here = self.cells[t].astype(np.float64)  # [N, 2]
        self._uavs.set_offsets(here)
        changed.append(self._uavs)
        first = max(0, t - self._trail)
        for u, lines in enumerate(self._trails):
            pts = self.cells[first : t + 1, u].astype(np.float64)  # [L + 1, 2], oldest first
            segs = np.stack([pts[:-1], pts[1:]], axis=1) if len(pts) > 1 else np.zeros((0, 2, 2))
            # The newest move is strongest; older ones fade towards the background.
            colours = np.tile(np.asarray(self._colours[u], dtype=np.float64), (len(segs), 1))
            colours[:, 3] = np.linspace(0.15, 0.9, len(segs) + 1)[1:]
            # Arrays of segments and RGBA rows, which matplotlib's stubs type as sequences.
            lines.set_segments(segs)  # type: ignore[arg-type]
            lines.set_color(colours)  # type: ignore[arg-type]
            changed.append(lines)
        self._status.set_text(self.status(t))
        changed.append(self._status)
        return changed

    def render(self, k: int) -> np.ndarray:
        """Frame ``k`` as pixels: the cached background with the changing artists on top.

        Args:
            k: Frame index in ``0..n_frames - 1``.

        Returns:
            ``[H, W, 4]`` uint8 RGBA (a copy), ``(W, H) = size``.
        """
        self.draw_frame(k)
        self._canvas.restore_region(self._background)
        for artist in self._animated:
            self.fig.draw_artist(artist)
        return np.asarray(self._canvas.buffer_rgba()).copy()

    def positions(self) -> np.ndarray:
        """``[N, 2]`` the UAV positions the markers show now (read back from the artist)."""
        return np.asarray(self._uavs.get_offsets(), dtype=np.float64).copy()

    def save(self, path: Path | str, fps: float = FPS) -> np.ndarray:
        """Render every frame into ``path``: a GIF (``.gif``) or an MP4 (``.mp4``, ffmpeg).

        Args:
            path: The file; its suffix picks the writer. Parents are created.
            fps: Frames per second.

        Returns:
            ``[F, N, 2]`` the UAV positions each written frame showed, read from the marker
            artist right after the frame was grabbed.

        Raises:
            ValueError: For a suffix other than ``.gif`` and ``.mp4``.
            RuntimeError: For ``.mp4`` without ffmpeg.
        """
        path = Path(path)
        suffix = path.suffix.lower()
        if suffix not in (".gif", ".mp4"):
            raise ValueError(f"{path}: an animation is written as .gif or .mp4")
        if suffix == ".mp4" and not mpl_animation.writers.is_available("ffmpeg"):
            raise RuntimeError("writing an MP4 needs ffmpeg, which is not installed")
        path.parent.mkdir(parents=True, exist_ok=True)
        shown = []
        if suffix == ".gif":
            gif = _FramePillowWriter(fps=fps)  # type: ignore[arg-type]  # a float fps works
            with gif.saving(self.fig, str(path), dpi=self.dpi):
                for k in range(self.n_frames):
                    gif.add_frame(self.render(k))
                    shown.append(self.positions())
        else:
            # ffmpeg gets matplotlib's own full redraw per frame (a saving canvas draws the
            # animated artists too): the writer may resize the figure to even pixel sizes,
            # which the cached background would not survive.
            # A float fps works (ffmpeg's -r); matplotlib's stubs type it int.
            movie = mpl_animation.FFMpegWriter(
                fps=fps,  # type: ignore[arg-type]
                codec="h264",
                bitrate=800,
            )
            with movie.saving(self.fig, str(path), dpi=self.dpi):
                for k in range(self.n_frames):
                    self.draw_frame(k)
                    movie.grab_frame()
                    shown.append(self.positions())
            self._canvas = FigureCanvasAgg(self.fig)  # the writer's size change is undone
            self._canvas.draw()
            self._background = self._canvas.copy_from_bbox(self.fig.bbox)
        return np.stack(shown)


class _FramePillowWriter(mpl_animation.PillowWriter):
    """matplotlib's ``PillowWriter`` fed ready frames (``add_frame``) instead of a savefig each.

    ``setup``, ``saving`` and the GIF encoding (Pillow, looping forever) are PillowWriter's;
    ``finish`` first maps every frame onto one shared palette, which saves Pillow's
    per-frame adaptive palettes, keeps colours from flickering between frames and makes the
    file smaller (the frames are flat graphics: no dithering).
    """

    _PALETTE_FRAMES = 6  # frames the shared palette is taken from, evenly spread
    _frames: list[Image.Image]  # PillowWriter's frames (setup makes the list)

    def add_frame(self, rgba: np.ndarray) -> None:
        """Append one ``[H, W, 4]`` uint8 frame (opaque: its alpha is dropped)."""
        from PIL import Image

        self._frames.append(Image.fromarray(np.ascontiguousarray(rgba[..., :3]), "RGB"))

    def finish(self) -> None:
        """Quantize the frames onto one palette, then write the GIF."""
        from PIL import Image

        if self._frames:
            picks = np.unique(
                np.linspace(0, len(self._frames) - 1, self._PALETTE_FRAMES).round().astype(int)
            )
            w, h = self._frames[0].size
            mosaic = Image.new("RGB", (w, h * len(picks)))
            for row, k in enumerate(picks):
                mosaic.paste(self._frames[int(k)], (0, h * row))
            palette = mosaic.quantize(colors=256, method=Image.Quantize.MEDIANCUT)
            self._frames = [
                f.quantize(palette=palette, dither=Image.Dither.NONE) for f in self._frames
            ]
        super().finish()


@dataclass(frozen=True)
class AnimationFiles:
    """What ``write_animation`` wrote.

    Attributes:
        gif: The GIF.
        mp4: The MP4, or None (ffmpeg missing, or not asked for).
        n_frames: Frames of each file.
        size: ``(width, height)`` of a frame in pixels.
        slots: ``[F]`` slot shown by each frame.
        positions: ``[F, N, 2]`` UAV positions each frame showed (from the marker artist).
    """

    gif: Path
    mp4: Path | None
    n_frames: int
    size: tuple[int, int]
    slots: np.ndarray
    positions: np.ndarray


def write_animation(
    scenario: ScenarioConfig,
    cells: np.ndarray | torch.Tensor,
    path: Path | str,
    *,
    sum_rate: np.ndarray | Sequence[float] | None = None,
    demand: np.ndarray | None = None,
    title: str | None = None,
    collisions: np.ndarray | Sequence[bool] | None = None,
    fps: float = FPS,
    dpi: float | None = None,
    trail: int = TRAIL,
    max_frames: int | None = MAX_FRAMES,
    mp4: bool = True,
) -> AnimationFiles:
    """Write the test episode as a GIF at ``path`` (and an MP4 beside it where ffmpeg is).

    One frame per slot ``0..T`` (``TrajectoryAnimation``): 41 frames for the paper's 40-slot
    test.

    Args:
        scenario: The scenario.
        cells: ``[T + 1, N, 2]`` 1-based cells, slot 0 the start (``TestResult.cells``).
        path: The GIF; ``.gif`` is appended when it has another suffix. The MP4, if any, is
            the same path with ``.mp4``.
        sum_rate: ``[T]`` sum-rate of slots ``1..T`` shown in each frame's title.
        demand: ``[T + 1, Nx, Ny]`` or ``[Nx, Ny]`` demand map (``slot_demand_maps``); None:
            the scenario's static map.
        title: Text above the frames.
        collisions: ``[T]`` True where the UAVs shared a cell.
        fps: Frames per second.
        dpi: Frame resolution; None: the least that makes a frame ``MIN_WIDTH_PX`` wide.
        trail: Moves of each UAV's fading trail.
        max_frames: Most frames (evenly spaced slots beyond); None: every slot.
        mp4: Also write an MP4 when ffmpeg is available (skipped silently without it).

    Returns:
        The files, frame count and size, and what each frame showed.

    Raises:
        ValueError: For inputs ``TrajectoryAnimation`` refuses.
    """
    gif = Path(path)
    if gif.suffix.lower() != ".gif":
        gif = gif.with_name(gif.name + ".gif")
    anim = TrajectoryAnimation(
        scenario,
        cells,
        sum_rate=sum_rate,
        demand=demand,
        title=title,
        collisions=collisions,
        trail=trail,
        max_frames=max_frames,
        dpi=dpi,
    )
    positions = anim.save(gif, fps=fps)
    movie = None
    if mp4 and mpl_animation.writers.is_available("ffmpeg"):
        movie = gif.with_suffix(".mp4")
        anim.save(movie, fps=fps)
    return AnimationFiles(gif, movie, anim.n_frames, anim.size, anim.slots, positions)


_COLORSPACES = {"L": 1, "LA": 2, "RGB": 3, "P": 3, "RGBA": 4}  # TensorBoard's image channels


def image_summary(tag: str, encoded: bytes, kind: str = "GIF") -> object:
    """A TensorBoard ``Summary`` holding an encoded image (GIF or PNG) under ``tag``.

    TensorBoard's image dashboard shows the encoded bytes as the browser decodes them, so a GIF
    plays (the summary ``SummaryWriter.add_video`` builds after encoding with moviepy) and a PNG
    written by ``savefig`` is shown as it is on disk, without rendering the figure again.

    Args:
        tag: The image's tag, e.g. ``"animation/central_q"``.
        encoded: The bytes of the image file.
        kind: ``"GIF"`` or ``"PNG"``, the format the bytes must be in.

    Returns:
        A ``tensorboard.compat.proto.summary_pb2.Summary``.

    Raises:
        ValueError: If the bytes are not of that format.
    """
    from PIL import Image
    from tensorboard.compat.proto.summary_pb2 import Summary

    magic = {"GIF": (b"GIF87a", b"GIF89a"), "PNG": (b"\x89PNG\r\n\x1a\n",)}[kind]
    if not encoded.startswith(magic):
        raise ValueError(f"{tag}: the bytes are not a {kind} (they start with {encoded[:6]!r})")
    with Image.open(io.BytesIO(encoded)) as im:
        (width, height), mode = im.size, im.mode
    image = Summary.Image(
        height=height,
        width=width,
        colorspace=_COLORSPACES.get(mode, 3),
        encoded_image_string=encoded,
    )
    return Summary(value=[Summary.Value(tag=tag, image=image)])


def gif_summary(tag: str, gif: bytes) -> object:
    """``image_summary`` of a GIF: ``gif`` as an (animated) image under ``tag``.

    Raises:
        ValueError: If ``gif`` is not a GIF.
    """
    return image_summary(tag, gif, "GIF")


def add_gif(writer: SummaryWriter, tag: str, gif: bytes, global_step: int = 0) -> None:
    """Log ``gif`` to TensorBoard through ``writer`` as an animated image under ``tag``.

    Args:
        writer: An open ``torch.utils.tensorboard.SummaryWriter``.
        tag: The image's tag.
        gif: The bytes of a GIF file.
        global_step: The step it is shown at.
    """
    add_encoded_image(writer, tag, gif, "GIF", global_step)


def add_encoded_image(
    writer: SummaryWriter, tag: str, encoded: bytes, kind: str, global_step: int = 0
) -> None:
    """Log the bytes of an image file (``kind`` ``"GIF"`` or ``"PNG"``) under ``tag``.

    Args:
        writer: An open ``torch.utils.tensorboard.SummaryWriter``.
        tag: The image's tag.
        encoded: The bytes of the file.
        kind: Its format (see ``image_summary``).
        global_step: The step it is shown at.
    """
    # SummaryWriter has no public call for a pre-encoded image: add_image re-encodes a tensor
    # as a PNG (one frame) and add_video needs moviepy. _get_file_writer is what both use.
    writer._get_file_writer().add_summary(image_summary(tag, encoded, kind), global_step)
