"""The paper's figures and the learner comparison plots, as pure functions.

* ``plot_trajectories`` — Fig. 1/4: the path each UAV follows in the test scenario after learning.
* ``plot_episode_returns`` — Fig. 2/5: the cumulative reward of each training episode.
* ``plot_slot_rewards`` — Fig. 3/6: the instantaneous sum-rate of each time slot of the test.
* ``plot_learning_curves`` — a learner comparison: a test metric against env steps and wall time.

Every function builds a fresh ``matplotlib.figure.Figure`` (pyplot is never imported, so nothing
is registered in pyplot's global state and no GUI backend is needed), saves it when a ``path`` is
given (a PNG by default; ``formats=("png", "pdf", "svg")`` writes each format beside it, see
``save_figure``), and returns it, e.g. for ``SummaryWriter.add_figure``. Cells are 1-based
``(x, y)`` and annotated with the paper's state number ``s = (x - 1) * Ny + y``.

Titles are for people: ``scenario_title`` describes a scenario in words ("Two UAVs, paper
scenario (20x10 grid)") and ``method_label`` names a method ("Centralized Q-learning"), falling
back to the raw name for methods it does not know (plugin learners, for instance).
"""

from __future__ import annotations

import math
import textwrap
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Literal

import matplotlib
import numpy as np
import torch
from matplotlib.collections import LineCollection
from matplotlib.colors import ListedColormap
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch
from matplotlib.ticker import EngFormatter

from deepnoma.grid import state_number

if TYPE_CHECKING:
    from matplotlib.axes import Axes

    from deepnoma.config.schema import ScenarioConfig

__all__ = [
    "FIGURE_FORMATS",
    "METHOD_LABELS",
    "method_label",
    "parse_formats",
    "plot_episode_returns",
    "plot_learning_curves",
    "plot_slot_rewards",
    "plot_trajectories",
    "save_figure",
    "scenario_title",
    "time_ramp",
]

Band = Literal["minmax", "std"]

DPI = 130
# Line styles that keep identical curves apart: a wide solid line under narrower broken ones.
_STYLES = (
    ("-", "o"),
    ("--", "s"),
    (":", "^"),
    ("-.", "D"),
    ((0, (5, 1, 1, 1, 1, 1)), "v"),
    ((0, (1, 2)), "P"),
    ((0, (8, 3)), "X"),
    ((0, (3, 1, 1, 1)), "<"),
)
_BAND_LABEL = {"minmax": "min–max over seeds", "std": "±1 std over seeds"}


# tab10 with its grey last, so that the first nine colours stand out from the grey shading.
_PALETTE = (0, 1, 2, 3, 4, 5, 6, 8, 9, 7)


def _colour(i: int) -> tuple[float, float, float, float]:
    """The ``i``-th categorical colour (tab10, grey last, then tab20 beyond ten)."""
    if i < len(_PALETTE):
        return matplotlib.colormaps["tab10"](_PALETTE[i])
    cmap = matplotlib.colormaps["tab20"]
    return cmap(i % cmap.N)


FIGURE_FORMATS: tuple[str, ...] = ("png", "pdf", "svg")
"""The file formats a figure can be written in: a raster PNG and two vector formats."""


def parse_formats(spec: str | Iterable[str]) -> tuple[str, ...]:
    """The figure formats named by ``spec``, validated, in order and without repeats.

    Args:
        spec: A comma-separated list (``"png,pdf,svg"``, as ``evaluate.py formats=`` takes it)
            or an iterable of names; case and surrounding blanks are ignored.

    Returns:
        A non-empty tuple of names from ``FIGURE_FORMATS``, e.g. ``("png", "pdf")``.

    Raises:
        ValueError: For an empty list or a name outside ``FIGURE_FORMATS``, naming the value
            and the allowed ones.
    """
    items = spec.split(",") if isinstance(spec, str) else list(spec)
    names = [str(item).strip().lower() for item in items]
    allowed = ", ".join(FIGURE_FORMATS)
    bad = [n for n in names if n not in FIGURE_FORMATS]
    if bad or not any(names):
        shown = ",".join(map(str, items)) if not isinstance(spec, str) else spec
        what = f"unknown format {bad[0]!r}" if bad and bad[0] else "an empty format"
        raise ValueError(
            f"formats={shown!r}: {what}; give one or more of {allowed}, comma-separated "
            "(e.g. formats=png,pdf)"
        )
    return tuple(dict.fromkeys(names))


def _format_paths(path: Path, formats: Sequence[str]) -> list[Path]:
    """One path per format: ``path`` with its figure suffix (if any) replaced by each format's."""
    stem = path.with_suffix("") if path.suffix.lower().lstrip(".") in FIGURE_FORMATS else path
    return [stem.with_name(f"{stem.name}.{fmt}") for fmt in formats]


def save_figure(
    fig: Figure,
    path: Path | str,
    formats: Iterable[str] = ("png",),
    dpi: float = DPI,
    **savefig_kwargs: object,
) -> list[Path]:
    """Write ``fig`` once per format beside ``path`` (parents created).

    ``path`` names the file without caring for its figure suffix: ``out/fig1.png`` and
    ``out/fig1`` both give ``out/fig1.png``, ``out/fig1.pdf``, ... for the formats asked.
    PNG is rendered at ``dpi``; PDF and SVG are vector formats (text stays text-sized at any
    zoom; the PNG's ``dpi`` only sets the resolution of rasterized parts, of which these
    figures have none).

    Args:
        fig: The figure.
        path: Where to write; the suffix of each file is its format's.
        formats: Names from ``FIGURE_FORMATS`` (validated by ``parse_formats``).
        dpi: Resolution of the PNG.
        **savefig_kwargs: Passed on to ``Figure.savefig`` (e.g. ``bbox_inches="tight"``).

    Returns:
        The paths written, in the order of ``formats``.

    Raises:
        ValueError: For an unknown format (before anything is written).
    """
    fmts = parse_formats(formats)
    paths = _format_paths(Path(path), fmts)
    paths[0].parent.mkdir(parents=True, exist_ok=True)
    for fmt, out in zip(fmts, paths, strict=True):
        # A fixed metadata date would make PDFs reproducible, but matplotlib's default (now)
        # is what a reader expects to see; SVGs carry none of their own beyond matplotlib's.
        fig.savefig(out, dpi=dpi, format=fmt, **savefig_kwargs)
    return paths


def _save(fig: Figure, path: Path | str | None, formats: Iterable[str] | None = None) -> None:
    """Write ``fig`` to ``path`` unless it is None.

    Without ``formats``: a PNG at exactly ``path``, whatever its suffix (the historical
    behaviour). With ``formats``: one file per format beside it (``save_figure``).
    """
    if path is None:
        return
    if formats is None:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, dpi=DPI, format="png")
        return
    save_figure(fig, path, formats)


# --------------------------------------------------------------------------------------------
# Titles and labels for people
# --------------------------------------------------------------------------------------------

METHOD_LABELS: dict[str, str] = {
    "optimization": "Optimization (eq. 14)",
    "oracle_static": "Best fixed placement",
    "oracle_vi": "Optimal policy (value iteration)",
    "per_slot_bound": "Per-slot upper bound",
    "even_split_bound": "Even-split upper bound",
}
"""Readable names of the baselines and bounds; a learner's comes from its ``label``."""


def method_label(name: str) -> str:
    """A readable name for method ``name``: ``"central_q"`` -> ``"Centralized Q-learning"``.

    A registered learner's ``label`` (``Agent.label``), a baseline's entry of
    ``METHOD_LABELS``; other names (a learner without a label, panel keys the caller built)
    come back unchanged.
    """
    from deepnoma.agents import AGENTS

    learner = AGENTS.get(name)
    if learner is not None and learner.label:
        return learner.label
    return METHOD_LABELS.get(name, name)


_COUNT_WORDS = ("no", "one", "two", "three", "four", "five", "six", "seven", "eight", "nine")


def _count(n: int, noun: str) -> str:
    """``"two UAVs"``, ``"one user cluster"``, ``"12 UAVs"``: a count in words up to nine."""
    word = _COUNT_WORDS[n] if 0 <= n < len(_COUNT_WORDS) else str(n)
    return f"{word} {noun}{'' if n == 1 else 's'}"


def _channel_notes(scenario: ScenarioConfig, reference: ScenarioConfig) -> list[str]:
    """What sets the scenario's channel apart from the paper's, in words (may be empty)."""
    ch, ref = scenario.channel, reference.channel
    notes = []
    model = ch.model
    if model == "los":
        notes.append("line-of-sight channel")
    elif model != "free_space":
        notes.append(f"{model} channel")
    fading = ch.fading
    if fading not in (None, "none"):
        notes.append(f"{fading} fading")
    if ch.cell_size_m != ref.cell_size_m:
        notes.append(f"{ch.cell_size_m:g} m cells")
    if ch.altitude_m != ref.altitude_m:
        notes.append(f"UAVs at {ch.altitude_m:g} m")
    return notes


def _users_words(scenario: ScenarioConfig) -> str:
    """The user model in words: ``"four user clusters"``, ``"four moving user clusters"``."""
    users = scenario.users
    model = users.model
    adjective = {"static": "", "moving": "moving ", "time_varying": "time-varying "}
    if model not in adjective:
        return f"{model} users"  # a registered model of someone else's: its own name
    if users.prob_map is not None:
        return f"a {adjective[model]}user presence map"
    return _count(len(users.clusters), f"{adjective[model]}user cluster")


def scenario_title(scenario: ScenarioConfig) -> str:
    """A scenario in words, for figure titles: ``"Two UAVs, paper scenario (20x10 grid)"``.

    The paper's geometry (its 20x10 grid and two clusters) is called the paper scenario; any
    other is described by its users (``"Four UAVs, four moving user clusters (40x20 grid)"``).
    Differences in the channel from the paper's (model, fading, cell size, altitude) and a
    hover action are named inside the brackets.

    Args:
        scenario: The scenario.

    Returns:
        One line, capitalized, without a final full stop.
    """
    from deepnoma.config.schema import ScenarioConfig

    paper = ScenarioConfig()  # the defaults are the paper's scenario (section III-A)
    is_paper = scenario.grid == paper.grid and scenario.users == paper.users
    what = "paper scenario" if is_paper else _users_words(scenario)
    inside = [f"{scenario.grid.nx}x{scenario.grid.ny} grid", *_channel_notes(scenario, paper)]
    if scenario.hover:
        inside.append("with hover")
    uavs = _count(scenario.n_uavs, "UAV")
    return f"{uavs[0].upper()}{uavs[1:]}, {what} ({', '.join(inside)})"


def _require_methods(data: Mapping, what: str) -> None:
    if not isinstance(data, Mapping) or len(data) == 0:
        raise ValueError(f"{what} must be a non-empty dict keyed by method name, got {data!r}")


def _as_1d(values: object, what: str) -> np.ndarray:
    """``values`` as a non-empty 1-D float array, or a ValueError naming ``what``."""
    arr = np.asarray(values.detach().cpu() if isinstance(values, torch.Tensor) else values)
    if arr.ndim != 1 or arr.size == 0:
        raise ValueError(f"{what} must be a non-empty 1-D array, got shape {arr.shape}")
    return arr.astype(np.float64)


def _moving_average(y: np.ndarray, window: int) -> np.ndarray:
    """Trailing moving average over ``window`` samples along the last axis, same length.

    The first ``window - 1`` samples average over what is available so far.
    """
    if window <= 1:
        return y
    c = np.cumsum(y, axis=-1, dtype=np.float64)
    out = c.copy()
    out[..., window:] = c[..., window:] - c[..., :-window]
    counts = np.minimum(np.arange(1, y.shape[-1] + 1), window)
    return out / counts


def _mean_and_band(
    ax: Axes, x: np.ndarray, ys: np.ndarray, method: str, colour: object, band: Band, width: float
) -> None:
    """Draw the mean over seeds of ``ys`` ``[S, L]`` against ``x`` ``[L]``, shaded by ``band``.

    The label names the method and the number of seeds; one seed gets no band.
    """
    n_seeds = ys.shape[0]
    label = f"{method} (mean of {n_seeds} seed{'s' if n_seeds > 1 else ''})"
    ax.plot(x, ys.mean(axis=0), color=colour, linewidth=width, label=label, zorder=3)
    if n_seeds > 1:
        lo, hi = _band_limits(ys, band)
        ax.fill_between(x, lo, hi, color=colour, alpha=0.2, linewidth=0, zorder=2)


def _band_limits(ys: np.ndarray, band: Band) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper band edges over seeds of ``ys`` ``[S, L]``, each ``[L]``."""
    if band == "minmax":
        return ys.min(axis=0), ys.max(axis=0)
    if band == "std":
        mean, std = ys.mean(axis=0), ys.std(axis=0)
        return mean - std, mean + std
    raise ValueError(f"band must be 'minmax' or 'std', got {band!r}")


# --------------------------------------------------------------------------------------------
# Fig. 1/4: followed paths
# --------------------------------------------------------------------------------------------


def _check_trajectory(traj: object, method: str, scenario: ScenarioConfig) -> np.ndarray:
    """Validate one ``[T+1, N, 2]`` trajectory of 1-based cells; return it as int64."""
    nx, ny, n = scenario.grid.nx, scenario.grid.ny, scenario.n_uavs
    arr = np.asarray(traj.detach().cpu() if isinstance(traj, torch.Tensor) else traj)
    if arr.ndim != 3 or arr.shape[0] < 1 or arr.shape[2] != 2:
        raise ValueError(
            f"trajectories[{method!r}] has shape {arr.shape}; it must be [T+1, N, 2] 1-based "
            f"(x, y) cells (slot 0 = start), e.g. [41, {n}, 2]"
        )
    if arr.shape[1] != n:
        raise ValueError(
            f"trajectories[{method!r}] has {arr.shape[1]} UAVs (shape {arr.shape}) but the "
            f"scenario has n_uavs={n}"
        )
    if not np.issubdtype(arr.dtype, np.integer):
        if not np.all(np.isfinite(arr)) or not np.all(arr == np.round(arr)):
            raise ValueError(f"trajectories[{method!r}] must hold integer cells")
    arr = arr.astype(np.int64)
    bad = (arr[..., 0] < 1) | (arr[..., 0] > nx) | (arr[..., 1] < 1) | (arr[..., 1] > ny)
    if bad.any():
        t, u = np.argwhere(bad)[0]
        raise ValueError(
            f"trajectories[{method!r}] slot {t} UAV {u + 1} is at cell {tuple(arr[t, u])}, off "
            f"the 1-based {nx}x{ny} grid (x in 1..{nx}, y in 1..{ny})"
        )
    return arr


def _fit_title(text: str, suffix: str, width_in: float, fontsize: float) -> str:
    """``text`` and ``suffix`` on one line if they fit ``width_in`` inches, else wrapped.

    Readable method names are longer than registry names; on a small grid a panel is only a
    few inches wide, so the title wraps rather than run into the colorbar.
    """
    chars = max(12, int(width_in * 72.0 / (0.5 * fontsize)))  # ~0.5 em per character
    line = f"{text}  {suffix}" if suffix else text
    if len(line) <= chars:
        return line
    wrapped = textwrap.fill(text, chars, break_on_hyphens=False)
    return f"{wrapped}\n{suffix}" if suffix else wrapped


def _trajectory_layout(nx: int, ny: int, m: int) -> tuple[int, int, float]:
    """Rows, columns and the side of one cell in inches for ``m`` panels of an ``nx x ny`` grid."""
    cell_in = float(np.clip(min(9.0 / nx, 6.0 / ny), 0.16, 0.42))
    # Wide grids stack vertically, tall ones side by side; beyond three panels, two per line.
    if nx >= ny:
        ncols = 1 if m <= 3 else 2
    else:
        ncols = m if m <= 3 else math.ceil(m / 2)
    return math.ceil(m / ncols), ncols, cell_in


def _draw_grid(ax: Axes, pmap: np.ndarray, cmap: ListedColormap, tick_fs: float) -> object:
    """Shade the cells of ``ax`` by ``pmap`` ``[Nx, Ny]``, draw cell lines and integer ticks."""
    nx, ny = pmap.shape
    mesh = ax.pcolormesh(
        np.arange(nx + 1) + 0.5,
        np.arange(ny + 1) + 0.5,
        pmap.T,
        cmap=cmap,
        vmin=0.0,
        vmax=1.0,
        shading="flat",
        zorder=0,
    )
    ax.set_xticks(np.arange(1, nx + 1))
    ax.set_yticks(np.arange(1, ny + 1))
    ax.set_xticks(np.arange(nx + 1) + 0.5, minor=True)
    ax.set_yticks(np.arange(ny + 1) + 0.5, minor=True)
    ax.tick_params(which="major", labelsize=tick_fs, length=2, pad=1.5)
    ax.tick_params(which="minor", length=0)
    ax.grid(which="minor", color="0.75", linewidth=0.5, zorder=1)
    ax.set_xlim(0.5, nx + 0.5)
    ax.set_ylim(0.5, ny + 0.5)
    ax.set_aspect("equal")
    ax.set_xlabel("x", fontsize=tick_fs + 1, labelpad=1)
    ax.set_ylabel("y", fontsize=tick_fs + 1, labelpad=1)
    return mesh


# Where the final-state label sits relative to the end star, cycled over UAVs (points, ha, va).
_LABEL_OFFSETS = (
    ((7, 7), "left", "bottom"),
    ((7, -7), "left", "top"),
    ((-7, 7), "right", "bottom"),
    ((-7, -7), "right", "top"),
)


def time_ramp(colour: Sequence[float], n: int, lightest: float = 0.35) -> np.ndarray:
    """``n`` RGBA colours along time: a light tint of ``colour`` first, ``colour`` itself last.

    The tint mixes with white (not transparency), so overlapping paths do not darken each other.

    Args:
        colour: An RGB or RGBA colour.
        n: How many colours (one per slot or segment).
        lightest: Share of ``colour`` in the first entry (0: white, 1: no ramp).

    Returns:
        ``[n, 4]`` float RGBA in [0, 1], opaque.
    """
    rgb = np.asarray(colour, dtype=np.float64)[:3]
    strength = np.linspace(lightest, 1.0, n) if n > 1 else np.ones(max(n, 0))
    out = np.ones((max(n, 0), 4))
    out[:, :3] = 1.0 - strength[:, None] * (1.0 - rgb)
    return out


def _arrow_slots(traj_u: np.ndarray, max_arrows: int = 10) -> list[int]:
    """Slots ``t`` whose move ``t -> t + 1`` of one UAV's ``traj_u`` ``[T+1, 2]`` gets an arrow.

    About ``max_arrows`` moves evenly spread over the test, the first and the last move always
    among them; a move already marked (same cells, same direction: a UAV oscillating between two
    cells) and a hover are skipped, so arrows do not pile up where the UAV stays.
    """
    n_moves = traj_u.shape[0] - 1
    if n_moves < 1:
        return []
    step = max(1, math.ceil(n_moves / max_arrows))
    wanted = sorted({*range(0, n_moves, step), n_moves - 1})
    seen: set[tuple[int, ...]] = set()
    slots = []
    for t in wanted:
        a, b = traj_u[t], traj_u[t + 1]
        key = (*a.tolist(), *b.tolist())
        if np.array_equal(a, b) or key in seen:
            continue
        seen.add(key)
        slots.append(t)
    return slots


def _draw_paths(ax: Axes, traj: np.ndarray, ny: int, cell_in: float) -> None:
    """Draw every UAV's path of ``traj`` ``[T+1, N, 2]`` on ``ax``, with start, end and label.

    Each path is a ``LineCollection`` of its ``T`` moves and a scatter of its ``T + 1`` cells,
    both coloured along time (light at slot 0, full at slot T, ``time_ramp``), with arrowheads
    (``ax.annotate`` with ``gid="direction"``) on moves spread over the test.
    """
    n = traj.shape[1]
    steps = traj.shape[0]
    cell_pt = cell_in * 72.0
    # A small diagonal shift per UAV keeps paths that share cells apart (axis-aligned moves).
    shifts = (np.arange(n) - (n - 1) / 2) * (0.36 / max(n - 1, 1)) if n > 1 else np.zeros(1)
    finals = state_number(torch.as_tensor(traj[-1]), ny).tolist()
    width = max(1.0, cell_pt * 0.08)
    for u in range(n):
        colour = _colour(u)
        x = traj[:, u, 0] + shifts[u]
        y = traj[:, u, 1] + shifts[u]
        points = np.stack([x, y], axis=-1)  # [T+1, 2]
        ramp = time_ramp(colour, steps)
        if steps > 1:
            segments = np.stack([points[:-1], points[1:]], axis=1)  # [T, 2, 2]
            ax.add_collection(
                LineCollection(
                    segments,
                    colors=ramp[1:],
                    linewidths=width,
                    capstyle="round",
                    label=f"UAV {u + 1}",
                    zorder=3,
                ),
                autolim=False,
            )
        ax.scatter(
            x,
            y,
            s=max(2.5, cell_pt * 0.22) ** 2,
            c=ramp,
            edgecolors="none",
            zorder=3.5,
            label=f"UAV {u + 1} cells",
        )
        for t in _arrow_slots(traj[:, u]):
            # The head sits past the middle of the move, clear of both cells' dots.
            a, b = points[t], points[t + 1]
            ax.annotate(
                "",
                xy=a + 0.78 * (b - a),
                xytext=a + 0.5 * (b - a),
                arrowprops={
                    # A dark edge keeps the light early heads visible on the grey clusters.
                    "arrowstyle": "-|>,head_length=0.6,head_width=0.35",
                    "fc": ramp[t + 1],
                    "ec": "0.15",
                    "lw": 0.6,
                    "mutation_scale": max(8.0, cell_pt * 0.55),
                    "shrinkA": 0,
                    "shrinkB": 0,
                },
                gid="direction",
                zorder=4,
            )
        ax.plot(
            x[0],
            y[0],
            "s",
            color=ramp[0],
            markeredgecolor="black",
            markersize=max(5.0, cell_pt * 0.5),
            zorder=4.5,
        )
        ax.plot(
            x[-1],
            y[-1],
            "*",
            color=colour,
            markeredgecolor="black",
            markersize=max(8.0, cell_pt * 0.85),
            zorder=5,
        )
        offset, ha, va = _LABEL_OFFSETS[u % len(_LABEL_OFFSETS)]
        ax.annotate(
            f"s={finals[u]}",
            xy=(x[-1], y[-1]),
            xytext=offset,
            textcoords="offset points",
            ha=ha,
            va=va,
            fontsize=float(np.clip(cell_pt * 0.3, 6.5, 9.0)),
            color=colour,
            fontweight="bold",
            bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": colour, "alpha": 0.85},
            zorder=6,
        )


def plot_trajectories(
    scenario: ScenarioConfig,
    trajectories: Mapping[str, np.ndarray],
    path: Path | str | None = None,
    title: str | None = None,
    *,
    formats: Iterable[str] | None = None,
) -> Figure:
    """The followed path of every UAV after learning (the paper's Fig. 1 and Fig. 4).

    One panel per method on the ``Nx x Ny`` grid, cells shaded by their user presence
    probability. Each UAV's path has its own colour and a dot per visited cell, both ramping
    from a light tint at slot 0 to the full colour at the last slot, so that time reads along
    the path; arrowheads on moves spread over the test show the direction of flight. Its start
    is a square (in the lightest tint), its end a star (in the full colour) labelled with the
    paper's state number ``s = (x - 1) * Ny + y`` (e.g. ``s=45`` for cell (5, 5) on the 20x10
    grid). Paths are shifted slightly per UAV so that shared cells stay readable. The figure
    grows with the grid and the number of methods.

    Args:
        scenario: The scenario; its grid, ``n_uavs`` and ``probability_map()`` are used.
        trajectories: Method name to an integer array ``[T+1, N, 2]`` of 1-based ``(x, y)``
            cells, slot 0 being the start; ``N`` must equal ``scenario.n_uavs``.
        path: Where to save the figure; nothing is saved when None.
        title: Figure title (each panel is titled with its method name).
        formats: Formats to write beside ``path`` (``save_figure``); None: a PNG at ``path``.

    Returns:
        The figure: ``len(trajectories)`` grid axes followed by one colorbar axes. On a grid
        axes, UAV ``u``'s path is the ``LineCollection`` labelled ``"UAV u"`` (``T`` segments)
        and its cells the scatter labelled ``"UAV u cells"`` (``T + 1`` points, shifted by less
        than a quarter cell); direction arrows are the annotations with ``gid="direction"``.

    Raises:
        ValueError: If ``trajectories`` is empty, or a trajectory is not ``[T+1, N, 2]`` with
            ``N = scenario.n_uavs``, holds non-integer cells or leaves the grid.
    """
    _require_methods(trajectories, "trajectories")
    checked = {m: _check_trajectory(t, m, scenario) for m, t in trajectories.items()}
    nx, ny, n = scenario.grid.nx, scenario.grid.ny, scenario.n_uavs
    pmap = scenario.probability_map().detach().cpu().numpy()
    nrows, ncols, cell_in = _trajectory_layout(nx, ny, len(checked))
    tick_fs = float(np.clip(cell_in * 19.0, 5.0, 8.5))
    legend_in = 0.45 * math.ceil((n + 3) / 6) + 0.2
    fig = Figure(
        figsize=(ncols * nx * cell_in + 1.6, nrows * (ny * cell_in + 0.75) + legend_in + 0.4),
        layout="constrained",
    )
    # A light greyscale, so the UAV colours stay the strongest thing on the plot.
    cmap = ListedColormap(matplotlib.colormaps["Greys"](np.linspace(0.0, 0.42, 256)))
    axes = fig.subplots(nrows, ncols, squeeze=False).ravel()
    for ax in axes[len(checked) :]:
        fig.delaxes(ax)
    axes = axes[: len(checked)]
    mesh = None
    for ax, (method, traj) in zip(axes, checked.items(), strict=True):
        mesh = _draw_grid(ax, pmap, cmap, tick_fs)
        _draw_paths(ax, traj, ny, cell_in)
        ax.set_title(
            _fit_title(
                method, f"(T = {traj.shape[0] - 1} slots)", nx * cell_in + 0.3, tick_fs + 2.5
            ),
            fontsize=tick_fs + 2.5,
        )
    cbar = fig.colorbar(mesh, ax=list(axes), shrink=0.9, aspect=25 * nrows, pad=0.01)
    # Moving or time-varying users: the map shown is that of an episode's first slot.
    label = "user presence probability"
    if not scenario.users.is_static:
        label += f" (slot 0; users {scenario.users.model})"
    cbar.set_label(label, fontsize=tick_fs + 1.5)
    cbar.ax.tick_params(labelsize=tick_fs)
    handles = [
        Line2D([], [], color=_colour(u), marker="o", markersize=5, label=f"UAV {u + 1}")
        for u in range(n)
    ]
    handles += [
        Line2D([], [], ls="", marker="s", color="white", mec="black", ms=7, label="start"),
        Line2D(
            [], [], ls="", marker="*", color="white", mec="black", ms=11, label="end (s = state)"
        ),
        Line2D(
            [],
            [],
            color="0.3",
            marker=">",
            markersize=5,
            label="direction (light: early, full: late)",
        ),
    ]
    fig.legend(
        handles=handles,
        loc="outside lower center",
        ncol=min(len(handles), 6),
        fontsize=max(tick_fs + 1.0, 7.5),
        frameon=False,
    )
    if title:
        width_in = fig.get_size_inches()[0]
        fig.suptitle(_fit_title(title, "", width_in, tick_fs + 4), fontsize=tick_fs + 4)
    _save(fig, path, formats)
    return fig


# --------------------------------------------------------------------------------------------
# Fig. 2/5: cumulative reward per episode
# --------------------------------------------------------------------------------------------


def _stack_seeds(
    seeds: Sequence[tuple[np.ndarray, np.ndarray]], method: str
) -> tuple[np.ndarray, np.ndarray]:
    """Episode indices ``[L]`` and returns ``[S, L]`` truncated to the shortest seed."""
    if len(seeds) == 0:
        raise ValueError(f"curves[{method!r}] is empty: give one (episode, return) pair per seed")
    xs, ys = [], []
    for k, pair in enumerate(seeds):
        if len(pair) != 2:
            raise ValueError(f"curves[{method!r}][{k}] must be an (episode_index, return) pair")
        x = _as_1d(pair[0], f"curves[{method!r}][{k}] episode index")
        y = _as_1d(pair[1], f"curves[{method!r}][{k}] return")
        if x.shape != y.shape:
            raise ValueError(
                f"curves[{method!r}][{k}] has {x.size} episode indices but {y.size} returns"
            )
        xs.append(x)
        ys.append(y)
    length = min(y.size for y in ys)
    return xs[0][:length], np.stack([y[:length] for y in ys])


def plot_episode_returns(
    curves: Mapping[str, Sequence[tuple[np.ndarray, np.ndarray]]],
    path: Path | str | None = None,
    title: str | None = None,
    smooth: int = 1,
    band: Band = "minmax",
    *,
    formats: Iterable[str] | None = None,
) -> Figure:
    """Cumulative reward of each training episode (the paper's Fig. 2 and Fig. 5).

    For each method, the mean over seeds against the episode, with a shaded band over seeds.
    Seeds of different lengths are truncated to the shortest; the episode axis is the first
    seed's. Each seed is smoothed before the mean and band are taken.

    Args:
        curves: Method name to a list over seeds of ``(episode_index [E], return [E])``.
        path: Where to save the figure; nothing is saved when None.
        title: Axes title.
        smooth: Trailing moving-average window in episodes (1: no smoothing).
        band: ``"minmax"`` (min to max over seeds) or ``"std"`` (mean ± 1 std over seeds).
        formats: Formats to write beside ``path`` (``save_figure``); None: a PNG at ``path``.

    Returns:
        The figure, one axes with one mean line per method (in ``curves`` order).

    Raises:
        ValueError: On an empty input, a seed whose arrays differ in length or are not 1-D, a
            ``smooth`` below 1 or an unknown ``band``.
    """
    _require_methods(curves, "curves")
    if smooth < 1:
        raise ValueError(f"smooth must be a window of at least 1 episode, got {smooth}")
    _band_limits(np.zeros((1, 1)), band)  # validate early
    fig = Figure(figsize=(8.0, 4.5), layout="constrained")
    ax = fig.subplots()
    for i, (method, seeds) in enumerate(curves.items()):
        x, ys = _stack_seeds(seeds, method)
        _mean_and_band(ax, x, _moving_average(ys, smooth), method, _colour(i), band, 1.4)
    handles, _ = ax.get_legend_handles_labels()
    if any(len(s) > 1 for s in curves.values()):
        handles.append(Patch(color="0.5", alpha=0.3, label=f"shaded: {_BAND_LABEL[band]}"))
    legend_title = f"moving average over {smooth} episodes" if smooth > 1 else None
    ax.legend(handles=handles, title=legend_title, fontsize=8.5, title_fontsize=8.5)
    ax.set_xlabel("episode")
    ax.set_ylabel("cumulative reward per episode")
    ax.grid(alpha=0.3)
    ax.xaxis.set_major_formatter(EngFormatter(sep=""))
    if title:
        ax.set_title(title)
    _save(fig, path, formats)
    return fig


# --------------------------------------------------------------------------------------------
# Fig. 3/6: instantaneous sum-rate of each time slot
# --------------------------------------------------------------------------------------------


def _styled_line(
    ax: Axes, y: np.ndarray, i: int, n_methods: int, label: str | None
) -> tuple[Line2D, np.ndarray]:
    """Plot ``y`` ``[T]`` against slots 1..T in the ``i``-th distinguishable style."""
    ls, marker = _STYLES[i % len(_STYLES)]
    t = np.arange(1, y.size + 1)
    every = max(1, y.size // 12)
    (line,) = ax.plot(
        t,
        y,
        linestyle=ls,
        marker=marker,
        markevery=(int(i * every / max(n_methods, 1)) % every, every),
        markersize=5.5,
        markerfacecolor="none" if i % 2 else _colour(i),
        color=_colour(i),
        # Earlier methods are wider and lower, so identical curves still show every style.
        linewidth=max(1.0, 2.8 - 0.45 * i),
        zorder=3 + i,
        label=label,
    )
    return line, t


def plot_slot_rewards(
    results: Mapping[str, Mapping[str, np.ndarray]],
    path: Path | str | None = None,
    title: str | None = None,
    *,
    formats: Iterable[str] | None = None,
) -> Figure:
    """Instantaneous sum-rate of each time slot of the test (the paper's Fig. 3 and Fig. 6).

    Two panels sharing the y axis: the expected sum-rate per slot over many common user draws
    (with a ±1.96 standard-error band where given) and one realization. Each method has its own
    colour, line style and markers (staggered), earlier methods drawn wider and below, so that
    methods with identical curves (e.g. optimization and an oracle) remain distinguishable.

    Args:
        results: Method name to a dict with ``"expected"`` ``[T]`` (expected sum-rate per slot),
            optionally ``"std_error"`` ``[T]`` (its standard error) and ``"realization"``
            ``[T]`` (the sum-rate of one user realization). ``T`` may differ between methods.
        path: Where to save the figure; nothing is saved when None.
        title: Figure title.
        formats: Formats to write beside ``path`` (``save_figure``); None: a PNG at ``path``.

    Returns:
        The figure with two axes: expected (left) and one realization (right), one line per
        method each (the right one only for methods that give ``"realization"``).

    Raises:
        ValueError: On an empty input, a method without ``"expected"``, or arrays that are not
            1-D or whose ``std_error``/``realization`` length differs from ``expected``'s.
    """
    _require_methods(results, "results")
    parsed: dict[str, dict[str, np.ndarray]] = {}
    for method, res in results.items():
        if "expected" not in res:
            raise ValueError(f"results[{method!r}] has no 'expected' array (keys: {list(res)})")
        entry = {"expected": _as_1d(res["expected"], f"results[{method!r}]['expected']")}
        for key in ("std_error", "realization"):
            if res.get(key) is not None:
                entry[key] = _as_1d(res[key], f"results[{method!r}][{key!r}]")
                if entry[key].size != entry["expected"].size:
                    raise ValueError(
                        f"results[{method!r}][{key!r}] has {entry[key].size} slots but "
                        f"'expected' has {entry['expected'].size}"
                    )
        parsed[method] = entry
    fig = Figure(figsize=(12.0, 4.8), layout="constrained")
    ax_exp, ax_real = fig.subplots(1, 2, sharey=True)
    n = len(parsed)
    for i, (method, entry) in enumerate(parsed.items()):
        line, t = _styled_line(ax_exp, entry["expected"], i, n, method)
        if "std_error" in entry:
            half = 1.96 * entry["std_error"]
            ax_exp.fill_between(
                t,
                entry["expected"] - half,
                entry["expected"] + half,
                color=line.get_color(),
                alpha=0.15,
                linewidth=0,
                zorder=2,
            )
        if "realization" in entry:
            _styled_line(ax_real, entry["realization"], i, n, method)
    if not any("realization" in e for e in parsed.values()):
        ax_real.text(
            0.5,
            0.5,
            "no realization given",
            ha="center",
            va="center",
            transform=ax_real.transAxes,
            color="0.4",
        )
    ax_exp.set_title("expected over user draws")
    ax_real.set_title("one realization")
    for ax in (ax_exp, ax_real):
        ax.set_xlabel("time slot")
        ax.grid(alpha=0.3)
        ax.xaxis.get_major_locator().set_params(integer=True)
    ax_exp.set_ylabel("sum-rate (bit/s/Hz)")
    ax_real.tick_params(labelleft=True)
    handles, _ = ax_exp.get_legend_handles_labels()
    if any("std_error" in e for e in parsed.values()):
        handles.append(Patch(color="0.5", alpha=0.3, label="shaded: ±1.96 s.e. (95% CI)"))
    fig.legend(
        handles=handles, loc="outside lower center", ncol=min(len(handles), 5), frameon=False
    )
    if title:
        fig.suptitle(title)
    _save(fig, path, formats)
    return fig


# --------------------------------------------------------------------------------------------
# Learner comparison: a test metric against env steps and wall time
# --------------------------------------------------------------------------------------------


def _interp_seeds(
    seeds: Sequence[Mapping[str, np.ndarray]], method: str, key: str, n_points: int = 200
) -> tuple[np.ndarray, np.ndarray]:
    """Seeds' ``value`` interpolated onto a common grid of ``key``: ``[G]`` and ``[S, G]``.

    The grid spans the range that all seeds cover (from the latest first point to the earliest
    last point), so the mean and band never extrapolate.
    """
    xs, vs = [], []
    for k, seed in enumerate(seeds):
        for need in (key, "value"):
            if need not in seed:
                raise ValueError(f"curves[{method!r}][{k}] has no {need!r} (keys: {list(seed)})")
        x = _as_1d(seed[key], f"curves[{method!r}][{k}][{key!r}]")
        v = _as_1d(seed["value"], f"curves[{method!r}][{k}]['value']")
        if x.shape != v.shape:
            raise ValueError(
                f"curves[{method!r}][{k}] has {x.size} {key!r} points but {v.size} values"
            )
        if np.any(np.diff(x) < 0):
            raise ValueError(f"curves[{method!r}][{k}][{key!r}] must be non-decreasing")
        xs.append(x)
        vs.append(v)
    if len(xs) == 1:
        return xs[0], vs[0][None]
    lo, hi = max(x[0] for x in xs), min(x[-1] for x in xs)
    if lo > hi:
        raise ValueError(
            f"curves[{method!r}] seeds share no common {key!r} range (latest start {lo:g} is "
            f"after earliest end {hi:g})"
        )
    grid = np.linspace(lo, hi, n_points) if hi > lo else np.array([lo])
    return grid, np.stack([np.interp(grid, x, v) for x, v in zip(xs, vs, strict=True)])


def plot_learning_curves(
    curves: Mapping[str, Sequence[Mapping[str, np.ndarray]]],
    path: Path | str | None = None,
    title: str | None = None,
    reference: Mapping[str, float] | None = None,
    band: Band = "minmax",
    ylabel: str = "test sum-rate (bit/s/Hz)",
    *,
    formats: Iterable[str] | None = None,
) -> Figure:
    """A test metric of several learners against env steps and against wall time.

    Two panels sharing the y axis. For each method, every seed is linearly interpolated onto a
    common grid over the range all its seeds cover, and the mean over seeds is drawn with a
    shaded band (a single seed is drawn as is). Reference values (e.g. an oracle's sum-rate)
    are horizontal grey lines on both panels.

    Args:
        curves: Method name to a list over seeds of dicts with ``"frames"`` ``[K]`` (env steps,
            non-decreasing), ``"wall_time"`` ``[K]`` (seconds, non-decreasing) and ``"value"``
            ``[K]`` (e.g. the test-scenario steady-state sum-rate). ``K`` may differ by seed.
        path: Where to save the figure; nothing is saved when None.
        title: Figure title.
        reference: Label to value of horizontal reference lines, e.g.
            ``{"oracle_static": 48.54}``.
        band: ``"minmax"`` (min to max over seeds) or ``"std"`` (mean ± 1 std over seeds).
        ylabel: Label of the value axis.
        formats: Formats to write beside ``path`` (``save_figure``); None: a PNG at ``path``.

    Returns:
        The figure with two axes, value vs env steps (left) and vs wall time (right), each with
        one mean line per method followed by one line per reference.

    Raises:
        ValueError: On an empty input or seed list, missing keys, mismatched lengths,
            decreasing ``frames``/``wall_time``, seeds with no common range or an unknown
            ``band``.
    """
    _require_methods(curves, "curves")
    _band_limits(np.zeros((1, 1)), band)
    fig = Figure(figsize=(12.0, 4.8), layout="constrained")
    ax_f, ax_w = fig.subplots(1, 2, sharey=True)
    panels = ((ax_f, "frames", "env steps"), (ax_w, "wall_time", "wall time (s)"))
    multi_seed = False
    for i, (method, seeds) in enumerate(curves.items()):
        if len(seeds) == 0:
            raise ValueError(f"curves[{method!r}] is empty: give one dict per seed")
        multi_seed |= len(seeds) > 1
        for ax, key, _ in panels:
            grid, vs = _interp_seeds(seeds, method, key)
            _mean_and_band(ax, grid, vs, method, _colour(i), band, 1.6)
    ref_styles = ("--", ":", "-.", (0, (5, 1, 1, 1, 1, 1)))
    for j, (name, value) in enumerate((reference or {}).items()):
        for ax, _, _ in panels:
            ax.axhline(
                float(value),
                color="0.35",
                linestyle=ref_styles[j % len(ref_styles)],
                linewidth=1.2,
                label=f"{name} = {float(value):.4g}",
                zorder=1,
            )
    for ax, _, xlabel in panels:
        ax.set_xlabel(xlabel)
        ax.grid(alpha=0.3)
        ax.xaxis.set_major_formatter(EngFormatter(sep=""))
    ax_f.set_ylabel(ylabel)
    ax_w.tick_params(labelleft=True)
    ax_f.set_title("against env steps")
    ax_w.set_title("against wall time")
    handles, _ = ax_f.get_legend_handles_labels()
    if multi_seed:
        handles.append(Patch(color="0.5", alpha=0.3, label=f"shaded: {_BAND_LABEL[band]}"))
    fig.legend(
        handles=handles, loc="outside lower center", ncol=min(len(handles), 4), frameon=False
    )
    if title:
        fig.suptitle(title)
    _save(fig, path, formats)
    return fig
