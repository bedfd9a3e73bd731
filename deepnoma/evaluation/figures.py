"""The paper's figures, the learner comparison and the aggregate plots, as pure functions.

* ``plot_trajectories`` — Fig. 1/4: the path each UAV follows in the test scenario after learning.
* ``plot_episode_returns`` — Fig. 2/5: the cumulative reward of each training episode.
* ``plot_slot_rewards`` — Fig. 3/6: the sum-rate of each time slot of the test, with a panel
  zoomed on the steady state.
* ``plot_learning_curves`` — a learner comparison: a test metric against env steps and wall time.
* ``plot_aggregate_intervals``, ``plot_performance_profiles``,
  ``plot_probability_of_improvement`` — the aggregate statistics over seeds
  (``deepnoma.stats``; Agarwal et al. 2021).

Every figure is made for print: ``width`` is ``"single"`` (an IEEE column, 3.5 in),
``"double"`` (the page, 7.16 in) or a width in inches (``figure_width``), every text is at least
``FONT_PT`` (8 pt) at that size, a figure carries no title (its caption belongs in the text
beside it: the report writes one next to each file), panels are lettered (a), (b), ... and
legends are laid out in balanced rows that never leave one entry alone on the last. Shaded
bands are confidence intervals, and each legend entry shows its line over its band's colour.

Every function builds a fresh ``matplotlib.figure.Figure`` (pyplot is never imported, so nothing
is registered in pyplot's global state and no GUI backend is needed), saves it when a ``path`` is
given (a PNG by default; ``formats=("png", "pdf", "svg")`` writes each format beside it, see
``save_figure``; PDFs embed TrueType (Type 42) fonts, as IEEE's checker asks, not Type 3), and
returns it, e.g. for ``SummaryWriter.add_figure``. Cells are 1-based ``(x, y)`` and annotated
with the paper's state number ``s = (x - 1) * Ny + y``.

Labels are for people: ``scenario_title`` describes a scenario in words ("Two UAVs, paper
scenario (20x10 grid)", for captions) and ``method_label`` names a method ("Centralized
Q-learning"), falling back to the raw name for methods it does not know (plugin learners).
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, cast

import matplotlib
import numpy as np
import torch
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection
from matplotlib.colors import ListedColormap, to_rgba
from matplotlib.figure import Figure
from matplotlib.legend_handler import HandlerTuple
from matplotlib.lines import Line2D
from matplotlib.patches import Patch
from matplotlib.ticker import EngFormatter, MaxNLocator

from deepnoma import stats
from deepnoma.grid import state_number

if TYPE_CHECKING:
    from matplotlib.artist import Artist
    from matplotlib.axes import Axes
    from matplotlib.collections import QuadMesh
    from matplotlib.legend import Legend
    from matplotlib.typing import ColorType, RcKeyType

    from deepnoma.config.schema import ScenarioConfig

    # A legend handle: an artist, or a (band, line) pair drawn one over the other.
    Handle = Artist | tuple[Artist, ...]

__all__ = [
    "COLUMN_WIDTHS",
    "FIGURE_FORMATS",
    "FONT_PT",
    "METHOD_LABELS",
    "PNG_DPI",
    "figure_width",
    "method_label",
    "paper_style",
    "parse_formats",
    "plot_aggregate_intervals",
    "plot_episode_returns",
    "plot_learning_curves",
    "plot_performance_profiles",
    "plot_probability_of_improvement",
    "plot_slot_rewards",
    "plot_trajectories",
    "save_figure",
    "scenario_title",
    "time_ramp",
]

Band = Literal["ci", "std", "minmax"]
Width = Literal["single", "double"] | float

FONT_PT = 8.0
"""Size of every text of a figure, in points at print size (IEEE's minimum)."""
COLUMN_WIDTHS: dict[str, float] = {"single": 3.5, "double": 7.16}
"""IEEE's column widths in inches: one column and the two-column page."""
PNG_DPI = 300
"""Resolution of the PNGs (IEEE's for colour and greyscale figures)."""
DPI = PNG_DPI  # the name earlier callers used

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
BAND_LABELS: dict[str, str] = {
    "ci": "95% confidence interval over seeds (Student t)",
    "std": "±1 standard deviation over seeds",
    "minmax": "minimum to maximum over seeds",
}
"""What each kind of shaded band shows, in words (for captions)."""
_BAND_ALPHA = 0.22

# tab10 with its grey last, so that the first nine colours stand out from the grey shading.
_PALETTE = (0, 1, 2, 3, 4, 5, 6, 8, 9, 7)


def _colour(i: int) -> tuple[float, float, float, float]:
    """The ``i``-th categorical colour (tab10, grey last, then tab20 beyond ten)."""
    if i < len(_PALETTE):
        return matplotlib.colormaps["tab10"](_PALETTE[i])
    cmap = matplotlib.colormaps["tab20"]
    return cmap(i % cmap.N)


# --------------------------------------------------------------------------------------------
# Print sizes and style
# --------------------------------------------------------------------------------------------

PAPER_RC: dict[RcKeyType, Any] = {
    "font.size": FONT_PT,
    "axes.titlesize": FONT_PT,
    "axes.labelsize": FONT_PT,
    "xtick.labelsize": FONT_PT,
    "ytick.labelsize": FONT_PT,
    "legend.fontsize": FONT_PT,
    "legend.title_fontsize": FONT_PT,
    "figure.titlesize": FONT_PT,
    "figure.labelsize": FONT_PT,
    "axes.linewidth": 0.6,
    "grid.linewidth": 0.4,
    "lines.linewidth": 1.1,
    "lines.markersize": 3.5,
    "xtick.major.width": 0.6,
    "ytick.major.width": 0.6,
    "xtick.major.size": 2.5,
    "ytick.major.size": 2.5,
    "xtick.minor.size": 1.5,
    "ytick.minor.size": 1.5,
    "axes.labelpad": 2.0,
    "axes.titlepad": 3.0,
    "legend.handlelength": 2.2,
    "legend.handletextpad": 0.5,
    "legend.columnspacing": 1.2,
    "legend.borderaxespad": 0.2,
    "legend.frameon": False,
    "figure.constrained_layout.h_pad": 0.02,
    "figure.constrained_layout.w_pad": 0.02,
    "figure.constrained_layout.hspace": 0.04,
    "figure.constrained_layout.wspace": 0.04,
    # TrueType (Type 42) fonts embedded in PDF and PostScript: IEEE refuses Type 3.
    "pdf.fonttype": 42,
    "ps.fonttype": 42,
}
"""The rcParams every figure is drawn and saved with (``paper_style``)."""


@contextlib.contextmanager
def paper_style() -> Iterator[None]:
    """Draw (and save) with ``PAPER_RC``: 8 pt text, thin lines, Type 42 fonts in PDFs."""
    with matplotlib.rc_context(PAPER_RC):
        yield


def figure_width(width: Width) -> float:
    """A figure width in inches: ``"single"`` 3.5, ``"double"`` 7.16, or inches as given.

    Raises:
        ValueError: For another name, or inches outside [2.5, 20].
    """
    if isinstance(width, str):
        if width in COLUMN_WIDTHS:
            return COLUMN_WIDTHS[width]
    elif isinstance(width, (int, float)) and not isinstance(width, bool):
        if math.isfinite(width) and 2.5 <= width <= 20.0:
            return float(width)
    raise ValueError(
        f"width={width!r}: give single (an IEEE column, 3.5 in), double (the page, 7.16 in) or "
        "inches from 2.5 to 20"
    )


def _is_narrow(width_in: float) -> bool:
    """Whether panels are stacked rather than set side by side (one column or less)."""
    return width_in < 5.0


def _new_figure(width_in: float, height_in: float) -> Figure:
    """A constrained-layout figure of exactly ``width_in x height_in`` inches, with Agg."""
    fig = Figure(figsize=(width_in, height_in), layout="constrained")
    FigureCanvasAgg(fig)  # a renderer to measure legends with; savefig picks its own
    return fig


def _finish(fig: Figure) -> Figure:
    """Every axes' tick labels at ``FONT_PT``: ticks made at draw time keep the size."""
    for ax in fig.axes:
        ax.tick_params(which="both", labelsize=FONT_PT)
    return fig


def _panel_letters(axes: Sequence[Axes]) -> None:
    """Letter the panels (a), (b), ... at their top left, when there are several."""
    if len(axes) < 2:
        return
    for k, ax in enumerate(axes):
        ax.set_title(f"({chr(ord('a') + k)})", loc="left", fontsize=FONT_PT)


def _balanced_columns(n: int, fits: Callable[[int], bool]) -> int:
    """Most legend columns that fit (``fits(ncol)``) without one entry alone on a last row.

    Entries fill columns first, so ``n`` entries in ``ncol`` columns leave a single one on
    the last row exactly when there are several rows and ``n % ncol == 1``.
    """
    for ncol in range(n, 1, -1):
        if math.ceil(n / ncol) > 1 and n % ncol == 1:
            continue
        if fits(ncol):
            return ncol
    return 1


def _legend(
    fig: Figure,
    handles: Sequence[Handle],
    labels: Sequence[str] | None = None,
    title: str | None = None,
) -> Legend:
    """A figure legend below the axes in balanced rows as wide as the figure allows.

    Returns:
        The legend; its ``_ncols`` columns are the most that fit the figure's width without a
        lone entry on the last row (see ``_balanced_columns``).
    """
    if labels is None:  # a (band, line) tuple is labelled by its line
        # Artist.get_label is typed object; a label is a str (set_label stores str(label)).
        labels = [str((h[-1] if isinstance(h, tuple) else h).get_label()) for h in handles]
    renderer = fig.canvas.get_renderer()  # type: ignore[attr-defined]
    room = fig.get_figwidth() * fig.dpi * 0.98
    kw: dict[str, Any] = {
        "loc": "outside lower center",
        "title": title,
        "handler_map": {tuple: HandlerTuple(ndivide=1, pad=0.0)},
    }

    # A (band, line) tuple is a handle (HandlerTuple); matplotlib's stubs take artists only.
    def fits(ncol: int) -> bool:
        trial = fig.legend(handles, labels, ncol=ncol, **kw)  # type: ignore[arg-type]
        width = trial.get_window_extent(renderer).width
        trial.remove()
        return width <= room

    ncol = _balanced_columns(len(handles), fits)
    return fig.legend(handles, labels, ncol=ncol, **kw)  # type: ignore[arg-type]


def _band_handle(colour: ColorType, line: Line2D | None = None, label: str = "") -> Handle:
    """A legend handle for a line over its shaded band: the band's colour behind the line."""
    patch = Patch(facecolor=to_rgba(colour, _BAND_ALPHA), edgecolor="none", label=label)
    return patch if line is None else (patch, line)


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
    dpi: float = PNG_DPI,
    **savefig_kwargs: Any,
) -> list[Path]:
    """Write ``fig`` once per format beside ``path`` (parents created), at its own size.

    ``path`` names the file without caring for its figure suffix: ``out/fig1.png`` and
    ``out/fig1`` both give ``out/fig1.png``, ``out/fig1.pdf``, ... for the formats asked.
    PNG is rendered at ``dpi``; PDF and SVG are vector formats (the PNG's ``dpi`` only sets
    the resolution of rasterized parts, of which these figures have none). Files are written
    with ``paper_style``: PDFs embed their fonts as TrueType (Type 42). The page is the
    figure's size (no tight cropping), so a figure made at ``"single"`` width is 3.5 in wide.

    Args:
        fig: The figure.
        path: Where to write; the suffix of each file is its format's.
        formats: Names from ``FIGURE_FORMATS`` (validated by ``parse_formats``).
        dpi: Resolution of the PNG.
        **savefig_kwargs: Passed on to ``Figure.savefig``.

    Returns:
        The paths written, in the order of ``formats``.

    Raises:
        ValueError: For an unknown format (before anything is written).
    """
    fmts = parse_formats(formats)
    paths = _format_paths(Path(path), fmts)
    paths[0].parent.mkdir(parents=True, exist_ok=True)
    with paper_style():
        for fmt, out in zip(fmts, paths, strict=True):
            # A fixed metadata date would make PDFs reproducible, but matplotlib's default
            # (now) is what a reader expects to see; SVGs carry none beyond matplotlib's.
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
        with paper_style():
            fig.savefig(path, dpi=PNG_DPI, format="png")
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


def _band_limits(ys: np.ndarray, band: Band) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper band edges over seeds of ``ys`` ``[S, L]``, each ``[L]``.

    ``"ci"``: the 95% Student-t confidence interval of the mean (``stats.t_interval``);
    ``"std"``: mean ± 1 standard deviation; ``"minmax"``: the range of the seeds.
    """
    if band == "ci":
        mean, width = stats.t_interval(ys, axis=0)  # [L] arrays: ys is 2-D
        centre = np.asarray(mean)
        half = np.zeros_like(centre) if width is None else np.asarray(width)
        return centre - half, centre + half
    if band == "minmax":
        return ys.min(axis=0), ys.max(axis=0)
    if band == "std":
        mean, std = ys.mean(axis=0), ys.std(axis=0)
        return mean - std, mean + std
    raise ValueError(f"band must be 'ci', 'std' or 'minmax', got {band!r}")


def _seeds_text(n: int) -> str:
    return f"{n} seed{'s' if n != 1 else ''}"


def _mean_and_band(
    ax: Axes, x: np.ndarray, ys: np.ndarray, method: str, colour: ColorType, band: Band
) -> Handle:
    """Draw the mean over seeds of ``ys`` ``[S, L]`` against ``x`` ``[L]``, shaded by ``band``.

    Returns:
        The legend handle: the line over its band's colour (the line alone for one seed, which
        gets no band), labelled with the method and its number of seeds.
    """
    n_seeds = ys.shape[0]
    label = f"{method} ({_seeds_text(n_seeds)})"
    (line,) = ax.plot(x, ys.mean(axis=0), color=colour, label=label, zorder=3)
    if n_seeds < 2:
        return line
    lo, hi = _band_limits(ys, band)
    ax.fill_between(x, lo, hi, facecolor=to_rgba(colour, _BAND_ALPHA), edgecolor="none", zorder=2)
    return _band_handle(colour, line, label)


def _tick_step(n: int, cell_pt: float, label_pt: float) -> int:
    """Label every k-th cell (k in 1, 2, 5, 10, ...) so that labels ``label_pt`` wide fit."""
    for step in (1, 2, 5, 10, 20, 50, 100, 200, 500, 1000):
        if step * cell_pt >= label_pt or step >= n:
            return step
    return max(1, n // 5)


def _cell_ticks(n: int, step: int) -> np.ndarray:
    """Tick cells 1..n every ``step``: multiples of ``step``, and cell 1 when far enough."""
    if step == 1:
        return np.arange(1, n + 1)
    ticks = np.arange(step, n + 1, step)
    return np.concatenate([[1], ticks]) if step >= 3 or ticks.size == 0 else ticks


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


def _trajectory_layout(nx: int, ny: int, m: int, width_in: float) -> tuple[int, int, float, float]:
    """Rows, columns, the side of one cell and the figure height (inches) for ``m`` panels.

    Wide grids stack their panels (two per line on a page), tall ones go side by side; a
    panel is at most 4 in tall.
    """
    narrow = _is_narrow(width_in)
    if nx >= ny:
        ncols = 1 if (narrow or m == 1) else 2
    else:
        ncols = min(m, 2 if narrow else 3)
    nrows = math.ceil(m / ncols)
    # Left: tick labels and "y"; right: the colorbar and its label; between panels: ticks.
    room = width_in - 0.42 - 0.62 - (ncols - 1) * 0.32
    cell_in = min(room / (ncols * nx), 4.0 / ny)
    panel_h = ny * cell_in + 0.34 + (0.2 if m > 1 else 0.0)
    return nrows, ncols, cell_in, nrows * panel_h


def _draw_grid(ax: Axes, pmap: np.ndarray, cmap: ListedColormap, cell_pt: float) -> QuadMesh:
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
    # Two-digit labels are about 1.2 em wide, one em tall.
    ax.set_xticks(_cell_ticks(nx, _tick_step(nx, cell_pt, 1.5 * FONT_PT)))
    ax.set_yticks(_cell_ticks(ny, _tick_step(ny, cell_pt, 1.2 * FONT_PT)))
    if cell_pt >= 4.0:  # cell lines only where cells are wide enough to be told apart
        ax.set_xticks(np.arange(nx + 1) + 0.5, minor=True)
        ax.set_yticks(np.arange(ny + 1) + 0.5, minor=True)
        ax.grid(which="minor", color="0.78", linewidth=0.35, zorder=1)
    ax.tick_params(which="major", length=2, pad=1.5)
    ax.tick_params(which="minor", length=0)
    ax.set_xlim(0.5, nx + 0.5)
    ax.set_ylim(0.5, ny + 0.5)
    ax.set_aspect("equal")
    ax.set_xlabel("x", labelpad=1)
    ax.set_ylabel("y", labelpad=1)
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
    (``ax.annotate`` with ``gid="direction"``) on moves spread over the test. Markers scale
    with the cell, within bounds that keep them visible at print size.
    """
    n = traj.shape[1]
    steps = traj.shape[0]
    cell_pt = cell_in * 72.0
    # A small diagonal shift per UAV keeps paths that share cells apart (axis-aligned moves).
    shifts = (np.arange(n) - (n - 1) / 2) * (0.36 / max(n - 1, 1)) if n > 1 else np.zeros(1)
    finals = state_number(torch.as_tensor(traj[-1]), ny).tolist()
    width = float(np.clip(cell_pt * 0.1, 0.8, 2.4))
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
                    segments,  # type: ignore[arg-type]  # an array of segments; typed a sequence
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
            s=float(np.clip(cell_pt * 0.24, 1.6, 6.0)) ** 2,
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
                    "lw": 0.4,
                    "mutation_scale": float(np.clip(cell_pt * 0.6, 4.0, 12.0)),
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
            markeredgewidth=0.5,
            markersize=float(np.clip(cell_pt * 0.5, 3.5, 9.0)),
            zorder=4.5,
        )
        ax.plot(
            x[-1],
            y[-1],
            "*",
            color=colour,
            markeredgecolor="black",
            markeredgewidth=0.5,
            markersize=float(np.clip(cell_pt * 0.85, 6.0, 14.0)),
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
            fontsize=FONT_PT,
            color=colour,
            fontweight="bold",
            bbox={"boxstyle": "round,pad=0.12", "fc": "white", "ec": colour, "lw": 0.5},
            zorder=6,
        )


def plot_trajectories(
    scenario: ScenarioConfig,
    trajectories: Mapping[str, np.ndarray],
    path: Path | str | None = None,
    *,
    width: Width = "double",
    formats: Iterable[str] | None = None,
) -> Figure:
    """The followed path of every UAV after learning (the paper's Fig. 1 and Fig. 4).

    One panel per method on the ``Nx x Ny`` grid, cells shaded by their user presence
    probability. Each UAV's path has its own colour and a dot per visited cell, both ramping
    from a light tint at slot 0 to the full colour at the last slot, so that time reads along
    the path; arrowheads on moves spread over the test show the direction of flight. Its start
    is a square (in the lightest tint), its end a star (in the full colour) labelled with the
    paper's state number ``s = (x - 1) * Ny + y`` (e.g. ``s=45`` for cell (5, 5) on the 20x10
    grid). Paths are shifted slightly per UAV so that shared cells stay readable. The figure is
    ``width`` wide; its height follows the grid.

    Args:
        scenario: The scenario; its grid, ``n_uavs`` and ``probability_map()`` are used.
        trajectories: Method name to an integer array ``[T+1, N, 2]`` of 1-based ``(x, y)``
            cells, slot 0 being the start; ``N`` must equal ``scenario.n_uavs``.
        path: Where to save the figure; nothing is saved when None.
        width: ``"single"``, ``"double"`` or inches (``figure_width``).
        formats: Formats to write beside ``path`` (``save_figure``); None: a PNG at ``path``.

    Returns:
        The figure: ``len(trajectories)`` grid axes followed by one colorbar axes. Several
        panels are labelled at their top left, ``"(a) <method>"``, ...; a single one has no
        label (its caption names it). On a grid
        axes, UAV ``u``'s path is the ``LineCollection`` labelled ``"UAV u"`` (``T`` segments)
        and its cells the scatter labelled ``"UAV u cells"`` (``T + 1`` points, shifted by less
        than a quarter cell); direction arrows are the annotations with ``gid="direction"``.

    Raises:
        ValueError: If ``trajectories`` is empty, or a trajectory is not ``[T+1, N, 2]`` with
            ``N = scenario.n_uavs``, holds non-integer cells or leaves the grid, or for a bad
            ``width``.
    """
    _require_methods(trajectories, "trajectories")
    checked = {m: _check_trajectory(t, m, scenario) for m, t in trajectories.items()}
    width_in = figure_width(width)
    nx, ny, n = scenario.grid.nx, scenario.grid.ny, scenario.n_uavs
    pmap = scenario.probability_map().detach().cpu().numpy()
    nrows, ncols, cell_in, grid_h = _trajectory_layout(nx, ny, len(checked), width_in)
    n_entries = n + 3
    legend_in = 0.17 * math.ceil(n_entries / (6 if width_in >= 5 else 3)) + 0.08
    with paper_style():
        fig = _new_figure(width_in, grid_h + legend_in + 0.08)
        # A light greyscale, so the UAV colours stay the strongest thing on the plot.
        cmap = ListedColormap(matplotlib.colormaps["Greys"](np.linspace(0.0, 0.42, 256)))
        axes = fig.subplots(nrows, ncols, squeeze=False).ravel()
        for ax in axes[len(checked) :]:
            fig.delaxes(ax)
        axes = axes[: len(checked)]
        mesh: QuadMesh | None = None
        for k, (ax, (method, traj)) in enumerate(zip(axes, checked.items(), strict=True)):
            mesh = _draw_grid(ax, pmap, cmap, cell_in * 72.0)
            _draw_paths(ax, traj, ny, cell_in)
            if len(checked) > 1:  # each panel lettered and named; one is named by its caption
                ax.set_title(f"({chr(ord('a') + k)}) {method}", loc="left", fontsize=FONT_PT)
        assert mesh is not None  # _require_methods: at least one panel
        cbar = fig.colorbar(mesh, ax=list(axes), shrink=1.0, aspect=20 * nrows, pad=0.015)
        # Moving or time-varying users: the map shown is that of an episode's first slot.
        cbar.set_label(
            "presence probability" + ("" if scenario.users.is_static else " (slot 0)"),
            labelpad=2,
        )
        cbar.ax.yaxis.set_major_locator(MaxNLocator(3))
        handles = [
            Line2D([], [], color=_colour(u), marker="o", markersize=3.5, label=f"UAV {u + 1}")
            for u in range(n)
        ]
        handles += [
            Line2D([], [], ls="", marker="s", color="white", mec="black", ms=5, label="start"),
            Line2D([], [], ls="", marker="*", color="white", mec="black", ms=8, label="end"),
            Line2D([], [], color="0.3", marker=">", markersize=4, label="direction"),
        ]
        _legend(fig, handles)
        _finish(fig)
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
    smooth: int = 1,
    band: Band = "ci",
    *,
    width: Width = "double",
    formats: Iterable[str] | None = None,
) -> Figure:
    """Cumulative reward of each training episode (the paper's Fig. 2 and Fig. 5).

    For each method, the mean over seeds against the episode, with a shaded band over seeds
    (by default the 95% confidence interval of the mean). Seeds of different lengths are
    truncated to the shortest; the episode axis is the first seed's. Each seed is smoothed
    before the mean and band are taken.

    Args:
        curves: Method name to a list over seeds of ``(episode_index [E], return [E])``.
        path: Where to save the figure; nothing is saved when None.
        smooth: Trailing moving-average window in episodes (1: no smoothing).
        band: ``"ci"`` (95% Student-t interval of the mean over seeds), ``"std"`` (mean ± 1
            std) or ``"minmax"`` (min to max over seeds); see ``BAND_LABELS``.
        width: ``"single"``, ``"double"`` or inches (``figure_width``).
        formats: Formats to write beside ``path`` (``save_figure``); None: a PNG at ``path``.

    Returns:
        The figure, one axes with one mean line per method (in ``curves`` order).

    Raises:
        ValueError: On an empty input, a seed whose arrays differ in length or are not 1-D, a
            ``smooth`` below 1, an unknown ``band`` or a bad ``width``.
    """
    _require_methods(curves, "curves")
    if smooth < 1:
        raise ValueError(f"smooth must be a window of at least 1 episode, got {smooth}")
    _band_limits(np.zeros((1, 1)), band)  # validate early
    width_in = figure_width(width)
    with paper_style():
        fig = _new_figure(width_in, 2.3 if _is_narrow(width_in) else 2.6)
        ax = fig.subplots()
        handles = []
        for i, (method, seeds) in enumerate(curves.items()):
            x, ys = _stack_seeds(seeds, method)
            handles.append(
                _mean_and_band(ax, x, _moving_average(ys, smooth), method, _colour(i), band)
            )
        title = f"moving average over {smooth} episodes" if smooth > 1 else None
        _legend(fig, handles, title=title)
        ax.set_xlabel("episode")
        ax.set_ylabel("cumulative reward")
        ax.grid(alpha=0.3)
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))  # whole episodes
        ax.xaxis.set_major_formatter(EngFormatter(sep=""))
        _finish(fig)
    _save(fig, path, formats)
    return fig


# --------------------------------------------------------------------------------------------
# Fig. 3/6: sum-rate of each time slot
# --------------------------------------------------------------------------------------------


def _styled_line(
    ax: Axes, y: np.ndarray, i: int, n_methods: int, label: str | None, every: int
) -> tuple[Line2D, np.ndarray]:
    """Plot ``y`` ``[T]`` against slots 1..T in the ``i``-th distinguishable style."""
    ls, marker = _STYLES[i % len(_STYLES)]
    t = np.arange(1, y.size + 1)
    (line,) = ax.plot(
        t,
        y,
        linestyle=ls,
        marker=marker,
        markevery=(int(i * every / max(n_methods, 1)) % every, every),
        markersize=3.5,
        markeredgewidth=0.8,
        markerfacecolor="none" if i % 2 else _colour(i),
        color=_colour(i),
        # Earlier methods are wider and lower, so identical curves still show every style.
        linewidth=max(0.7, 2.0 - 0.3 * i),
        zorder=3 + i,
        label=label,
    )
    return line, t


def _zoom_limits(
    parsed: Mapping[str, Mapping[str, np.ndarray]], window: int
) -> tuple[float, float]:
    """The y limits that fit every method's expected curve (and band) over its last ``window``."""
    lows, highs = [], []
    for entry in parsed.values():
        y = entry["expected"][-window:]
        half = 1.96 * entry["std_error"][-window:] if "std_error" in entry else 0.0
        lows.append(float(np.min(y - half)))
        highs.append(float(np.max(y + half)))
    lo, hi = min(lows), max(highs)
    pad = max(0.12 * (hi - lo), 1e-3 * abs(hi), 1e-3)
    return lo - pad, hi + pad


def _parse_slot_results(
    results: Mapping[str, Mapping[str, np.ndarray]],
) -> dict[str, dict[str, np.ndarray]]:
    """``plot_slot_rewards``' input validated: 1-D float arrays of matching lengths."""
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
    return parsed


def plot_slot_rewards(
    results: Mapping[str, Mapping[str, np.ndarray]],
    path: Path | str | None = None,
    *,
    zoom_slots: int | None = None,
    width: Width = "double",
    formats: Iterable[str] | None = None,
) -> Figure:
    """Sum-rate of each time slot of the test (the paper's Fig. 3 and Fig. 6).

    Panels: (a) the expected sum-rate per slot over many common user draws (with a ±1.96
    standard-error band where given); with ``zoom_slots``, (b) the same over the last
    ``zoom_slots`` slots with the y axis fitted to them, so that a small steady-state gap
    between methods shows (the zoomed slots are shaded in (a)); and, where realizations are
    given, one realization. Each method has its own colour, line style and markers
    (staggered), earlier methods drawn wider and below, so that methods with identical curves
    (e.g. optimization and an oracle) remain distinguishable. Side by side on a page, stacked
    at one column.

    Args:
        results: Method name to a dict with ``"expected"`` ``[T]`` (expected sum-rate per slot),
            optionally ``"std_error"`` ``[T]`` (its standard error) and ``"realization"``
            ``[T]`` (the sum-rate of one user realization). ``T`` may differ between methods.
        path: Where to save the figure; nothing is saved when None.
        zoom_slots: Slots of the zoomed steady-state panel (e.g. ``eval.steady_slots``); None:
            no such panel.
        width: ``"single"``, ``"double"`` or inches (``figure_width``).
        formats: Formats to write beside ``path`` (``save_figure``); None: a PNG at ``path``.

    Returns:
        The figure; its axes are, in order, the expected panel, the zoomed one (with
        ``zoom_slots``) and the realization panel (when any method gives ``"realization"``),
        one line per method each.

    Raises:
        ValueError: On an empty input, a method without ``"expected"``, arrays that are not
            1-D or whose ``std_error``/``realization`` length differs from ``expected``'s, a
            ``zoom_slots`` below 1 or a bad ``width``.
    """
    parsed = _parse_slot_results(results)
    if zoom_slots is not None and zoom_slots < 1:
        raise ValueError(f"zoom_slots must be at least 1 slot, got {zoom_slots}")
    width_in = figure_width(width)
    n_slots = max(e["expected"].size for e in parsed.values())
    window = None if zoom_slots is None else min(zoom_slots, n_slots)
    kinds = ["expected", *(["zoom"] if window else [])]
    if any("realization" in e for e in parsed.values()):
        kinds.append("realization")
    narrow = _is_narrow(width_in)
    n = len(parsed)
    legend_in = 0.17 * math.ceil(n / (2 if narrow else 4)) + 0.08
    height = (1.5 * len(kinds) if narrow else 2.3) + legend_in
    with paper_style():
        fig = _new_figure(width_in, height)
        grid = (len(kinds), 1) if narrow else (1, len(kinds))
        axes = list(fig.subplots(*grid, squeeze=False).ravel())
        panel = dict(zip(kinds, axes, strict=True))
        handles = []
        every = max(1, n_slots // 10)
        for i, (method, entry) in enumerate(parsed.items()):
            for kind in ("expected", "zoom"):
                if kind not in panel:
                    continue
                ax = panel[kind]
                zoom_every = max(1, (window or 1) // 6)
                line, t = _styled_line(
                    ax, entry["expected"], i, n, method, zoom_every if kind == "zoom" else every
                )
                handle: Handle = line
                if "std_error" in entry:
                    half = 1.96 * entry["std_error"]
                    ax.fill_between(
                        t,
                        entry["expected"] - half,
                        entry["expected"] + half,
                        facecolor=to_rgba(line.get_color(), _BAND_ALPHA),
                        edgecolor="none",
                        zorder=2,
                    )
                    handle = _band_handle(line.get_color(), line, method)
                if kind == "expected":
                    handles.append(handle)
            if "realization" in entry:
                _styled_line(panel["realization"], entry["realization"], i, n, method, every)
        ylabel = {
            "expected": "sum-rate (bit/s/Hz)",
            "zoom": "steady state (bit/s/Hz)",
            "realization": "one draw (bit/s/Hz)",
        }
        for kind, ax in panel.items():
            ax.set_xlabel("time slot")
            ax.set_ylabel(ylabel[kind])
            ax.grid(alpha=0.3)
            ax.xaxis.set_major_locator(MaxNLocator(nbins=5, integer=True, steps=[1, 2, 5, 10]))
        if window:
            lo_t = n_slots - window + 0.5
            panel["expected"].axvspan(lo_t, n_slots + 0.5, color="0.93", zorder=0, lw=0)
            zoom = panel["zoom"]
            zoom.set_xlim(lo_t, n_slots + 0.5)
            zoom.set_ylim(*_zoom_limits(parsed, window))
        _panel_letters(axes)
        _legend(fig, handles)
        _finish(fig)
    _save(fig, path, formats)
    return fig


# --------------------------------------------------------------------------------------------
# Learner comparison: a test metric against env steps and wall time
# --------------------------------------------------------------------------------------------


def _interp_seeds(
    seeds: Sequence[Mapping[str, np.ndarray]],
    method: str,
    key: str,
    n_points: int = 200,
    log: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """Seeds' ``value`` interpolated onto a common grid of ``key``: ``[G]`` and ``[S, G]``.

    The grid spans the range that all seeds cover (from the latest first point to the earliest
    last point), so the mean and band never extrapolate; with ``log`` it is spaced evenly on a
    log axis.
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
    if hi == lo:
        grid = np.array([lo])
    elif log and lo > 0:
        grid = np.geomspace(lo, hi, n_points)
    else:
        grid = np.linspace(lo, hi, n_points)
    return grid, np.stack([np.interp(grid, x, v) for x, v in zip(xs, vs, strict=True)])


def _wants_log(curves: Mapping[str, Sequence[Mapping[str, np.ndarray]]], key: str) -> bool:
    """A log axis for ``key`` when the learners' spans differ by more than 4x (all positive)."""
    firsts, lasts = [], []
    for seeds in curves.values():
        for seed in seeds:
            x = np.asarray(seed.get(key, []), dtype=np.float64)
            if x.size:
                firsts.append(x[0])
                lasts.append(x[-1])
    if not lasts or min(firsts) <= 0:
        return False
    return max(lasts) / min(lasts) > 4.0


def plot_learning_curves(
    curves: Mapping[str, Sequence[Mapping[str, np.ndarray]]],
    path: Path | str | None = None,
    reference: Mapping[str, float] | None = None,
    band: Band = "ci",
    ylabel: str = "test sum-rate (bit/s/Hz)",
    *,
    xscale: Literal["auto", "linear", "log"] = "auto",
    width: Width = "double",
    formats: Iterable[str] | None = None,
) -> Figure:
    """A test metric of several learners against env steps and against wall time.

    Two panels, (a) against env steps and (b) against wall time: side by side on a page,
    stacked at one column. For each method, every seed is linearly interpolated onto a common
    grid over the range all its seeds cover, and the mean over seeds is drawn with a shaded
    band (by default the 95% confidence interval of the mean; a single seed is drawn as is).
    Learners of very different budgets get a log x axis (``xscale="auto"``), so that short
    runs are not squeezed against the axis. Reference values (e.g. an oracle's sum-rate) are
    horizontal grey lines on both panels.

    Args:
        curves: Method name to a list over seeds of dicts with ``"frames"`` ``[K]`` (env steps,
            non-decreasing), ``"wall_time"`` ``[K]`` (seconds, non-decreasing) and ``"value"``
            ``[K]`` (e.g. the test-scenario steady-state sum-rate). ``K`` may differ by seed.
        path: Where to save the figure; nothing is saved when None.
        reference: Label to value of horizontal reference lines, e.g.
            ``{"oracle_static": 48.54}``.
        band: ``"ci"``, ``"std"`` or ``"minmax"`` (``BAND_LABELS``).
        ylabel: Label of the value axis.
        xscale: ``"log"``, ``"linear"``, or ``"auto"``: log on a panel where the learners'
            last points differ by more than 4x (and every point is positive).
        width: ``"single"``, ``"double"`` or inches (``figure_width``).
        formats: Formats to write beside ``path`` (``save_figure``); None: a PNG at ``path``.

    Returns:
        The figure with two axes, value vs env steps and vs wall time, each with one mean line
        per method followed by one line per reference.

    Raises:
        ValueError: On an empty input or seed list, missing keys, mismatched lengths,
            decreasing ``frames``/``wall_time``, seeds with no common range, an unknown
            ``band`` or ``xscale``, or a bad ``width``.
    """
    _require_methods(curves, "curves")
    _band_limits(np.zeros((1, 1)), band)
    if xscale not in ("auto", "linear", "log"):
        raise ValueError(f"xscale must be 'auto', 'linear' or 'log', got {xscale!r}")
    width_in = figure_width(width)
    narrow = _is_narrow(width_in)
    n_entries = len(curves) + len(reference or {})
    legend_in = 0.17 * math.ceil(n_entries / (1 if narrow else 2)) + 0.08
    with paper_style():
        fig = _new_figure(width_in, (3.0 if narrow else 2.3) + legend_in)
        ax_f, ax_w = fig.subplots(*((2, 1) if narrow else (1, 2)))
        panels = ((ax_f, "frames", "env steps"), (ax_w, "wall_time", "wall time (s)"))
        logs = {
            key: xscale == "log" or (xscale == "auto" and _wants_log(curves, key))
            for _, key, _ in panels
        }
        handles = []
        for i, (method, seeds) in enumerate(curves.items()):
            if len(seeds) == 0:
                raise ValueError(f"curves[{method!r}] is empty: give one dict per seed")
            for ax, key, _ in panels:
                grid, vs = _interp_seeds(seeds, method, key, log=logs[key])
                handle = _mean_and_band(ax, grid, vs, method, _colour(i), band)
                if key == "frames":
                    handles.append(handle)
        ref_styles = ("--", ":", "-.", (0, (5, 1, 1, 1, 1, 1)))
        for j, (name, value) in enumerate((reference or {}).items()):
            for ax, key, _ in panels:
                line = ax.axhline(
                    float(value),
                    color="0.35",
                    linestyle=ref_styles[j % len(ref_styles)],
                    linewidth=0.9,
                    label=f"{name} = {float(value):.4g}",
                    zorder=1,
                )
                if key == "frames":
                    handles.append(line)
        for ax, key, xlabel in panels:
            ax.set_xlabel(xlabel + (" (log scale)" if logs[key] else ""))
            ax.set_ylabel(ylabel)
            ax.grid(alpha=0.3)
            if logs[key]:
                ax.set_xscale("log")
            ax.xaxis.set_major_formatter(EngFormatter(sep=""))
        _panel_letters([ax_f, ax_w])
        _legend(fig, handles)
        _finish(fig)
    _save(fig, path, formats)
    return fig


# --------------------------------------------------------------------------------------------
# Aggregates over seeds (deepnoma.stats; Agarwal et al. 2021)
# --------------------------------------------------------------------------------------------

AGGREGATE_LABELS: dict[str, str] = {
    "iqm": "IQM",
    "median": "median",
    "mean": "mean",
    "optimality_gap": "optimality gap",
}
"""Axis labels of the aggregate metrics (``stats.AGGREGATES``)."""


def _interval(value: object) -> tuple[float, float | None, float | None]:
    """``(point, low, high)`` of an ``stats.Estimate``, a mapping or a 3-sequence."""
    if isinstance(value, stats.Estimate):
        return value.point, value.low, value.high
    if isinstance(value, Mapping):
        return float(value["point"]), value.get("low"), value.get("high")
    point, low, high = cast("Sequence[Any]", value)  # any three values (a tuple, an array)
    return float(point), low, high


def _draw_intervals(
    ax: Axes,
    rows: Sequence[tuple[float, float | None, float | None]],
    colours: Sequence[ColorType],
) -> None:
    """One row per entry (top to bottom): a thick bar over its interval and a tick at its point."""
    for k, ((point, low, high), colour) in enumerate(zip(rows, colours, strict=True)):
        y = len(rows) - 1 - k
        if low is not None and high is not None:
            ax.plot(
                [low, high],
                [y, y],
                color=colour,
                linewidth=5.0,
                alpha=0.45,
                solid_capstyle="butt",
            )
        ax.plot([point], [y], marker="|", markersize=9, markeredgewidth=1.6, color=colour)
    ax.set_ylim(-0.6, len(rows) - 0.4)
    ax.grid(axis="x", alpha=0.3)


def plot_aggregate_intervals(
    estimates: Mapping[str, Mapping[str, object]],
    path: Path | str | None = None,
    *,
    width: Width = "double",
    formats: Iterable[str] | None = None,
) -> Figure:
    """The aggregate metrics of each learner with their confidence intervals (rliable style).

    One panel per metric (IQM, median, mean, optimality gap, the last lower-is-better;
    ``stats.aggregate_estimates``), one row per learner: a tick at the point estimate over a
    bar spanning its 95% stratified bootstrap interval (no bar where the interval is not
    available, e.g. one seed). A row of four on a page, stacked at one column.

    Args:
        estimates: Learner name to metric name (``AGGREGATE_LABELS``) to an ``stats.Estimate``
            (or ``{"point", "low", "high"}`` / ``(point, low, high)``).
        path: Where to save the figure; nothing is saved when None.
        width: ``"single"``, ``"double"`` or inches (``figure_width``).
        formats: Formats to write beside ``path`` (``save_figure``); None: a PNG at ``path``.

    Returns:
        The figure, one axes per metric in ``AGGREGATE_LABELS`` order.

    Raises:
        ValueError: On an empty input, a learner without one of the metrics, or a bad
            ``width``.
    """
    _require_methods(estimates, "estimates")
    for name, metrics in estimates.items():
        missing = [m for m in AGGREGATE_LABELS if m not in metrics]
        if missing:
            raise ValueError(f"estimates[{name!r}] has no {missing[0]!r} (keys: {list(metrics)})")
    width_in = figure_width(width)
    names = list(estimates)
    # A row of four where each panel keeps an inch and a quarter beside the learners' names
    # (about 0.55 em a character), else stacked.
    names_in = max(len(n) for n in names) * 0.55 * FONT_PT / 72.0 + 0.15
    narrow = (width_in - names_in) / 4 < 1.25
    colours = [_colour(i) for i in range(len(names))]
    rows_in = 0.17 * len(names) + 0.42
    with paper_style():
        fig = _new_figure(width_in, rows_in * (4 if narrow else 1) + 0.05)
        axes = list(
            fig.subplots(*((4, 1) if narrow else (1, 4)), sharey=True, squeeze=False).ravel()
        )
        for ax, (metric, label) in zip(axes, AGGREGATE_LABELS.items(), strict=True):
            _draw_intervals(ax, [_interval(estimates[n][metric]) for n in names], colours)
            ax.set_xlabel(label)
            ax.xaxis.set_major_locator(MaxNLocator(4))
            ax.set_yticks(range(len(names)), names[::-1])
        for ax in axes[1:] if not narrow else []:
            ax.tick_params(labelleft=False)
        _panel_letters(axes)
        _finish(fig)
    _save(fig, path, formats)
    return fig


def plot_performance_profiles(
    thresholds: np.ndarray,
    profiles: Mapping[str, Mapping[str, np.ndarray | None]],
    path: Path | str | None = None,
    *,
    xlabel: str = "normalized score τ",
    width: Width = "double",
    formats: Iterable[str] | None = None,
) -> Figure:
    """Performance profiles: the fraction of runs scoring above each threshold, with bands.

    One curve per learner (``stats.score_profile``), shaded by its 95% stratified bootstrap
    interval where one is given; a curve further up and right is better.

    Args:
        thresholds: ``[K]`` normalized-score thresholds.
        profiles: Learner name to ``{"fraction": [K], "low": [K] or None, "high": [K] or
            None}``.
        path: Where to save the figure; nothing is saved when None.
        xlabel: Label of the threshold axis.
        width: ``"single"``, ``"double"`` or inches (``figure_width``).
        formats: Formats to write beside ``path`` (``save_figure``); None: a PNG at ``path``.

    Returns:
        The figure, one axes with one line per learner.

    Raises:
        ValueError: On an empty input, arrays that are not ``[K]``, or a bad ``width``.
    """
    _require_methods(profiles, "profiles")
    taus = _as_1d(thresholds, "thresholds")
    width_in = figure_width(width)
    narrow = _is_narrow(width_in)
    legend_in = 0.17 * math.ceil(len(profiles) / (2 if narrow else 4)) + 0.08
    with paper_style():
        fig = _new_figure(width_in, (2.2 if narrow else 2.4) + legend_in)
        ax = fig.subplots()
        handles = []
        for i, (name, prof) in enumerate(profiles.items()):
            frac = _as_1d(prof["fraction"], f"profiles[{name!r}]['fraction']")
            if frac.shape != taus.shape:
                raise ValueError(
                    f"profiles[{name!r}]['fraction'] has {frac.size} points but thresholds "
                    f"has {taus.size}"
                )
            colour = _colour(i)
            (line,) = ax.plot(taus, frac, color=colour, label=name, zorder=3)
            handle: Handle = line
            if prof.get("low") is not None and prof.get("high") is not None:
                ax.fill_between(
                    taus,
                    _as_1d(prof["low"], f"profiles[{name!r}]['low']"),
                    _as_1d(prof["high"], f"profiles[{name!r}]['high']"),
                    facecolor=to_rgba(colour, _BAND_ALPHA),
                    edgecolor="none",
                    zorder=2,
                )
                handle = _band_handle(colour, line, name)
            handles.append(handle)
        ax.set_xlabel(xlabel)
        ax.set_ylabel("fraction of runs > τ")
        ax.set_ylim(-0.02, 1.02)
        ax.set_xlim(float(taus[0]), float(taus[-1]))
        ax.grid(alpha=0.3)
        _legend(fig, handles)
        _finish(fig)
    _save(fig, path, formats)
    return fig


def plot_probability_of_improvement(
    pairs: Sequence[tuple[str, str, object]],
    path: Path | str | None = None,
    *,
    width: Width = "double",
    formats: Iterable[str] | None = None,
) -> Figure:
    """The probability that a run of X beats a run of Y, for each pair, with its interval.

    One row per pair (``stats.probability_of_improvement``): a tick at ``P(X > Y)`` over a bar
    spanning its 95% stratified bootstrap interval; the dashed line at 0.5 is "neither is
    better".

    Args:
        pairs: ``(X, Y, estimate)`` with an ``stats.Estimate`` (or ``(point, low, high)``).
        path: Where to save the figure; nothing is saved when None.
        width: ``"single"``, ``"double"`` or inches (``figure_width``).
        formats: Formats to write beside ``path`` (``save_figure``); None: a PNG at ``path``.

    Returns:
        The figure, one axes.

    Raises:
        ValueError: For no pairs or a bad ``width``.
    """
    if len(pairs) == 0:
        raise ValueError("pairs must hold at least one (X, Y, estimate)")
    width_in = figure_width(width)
    with paper_style():
        fig = _new_figure(width_in, 0.3 * len(pairs) + 0.5)
        ax = fig.subplots()
        rows = [_interval(est) for _, _, est in pairs]
        _draw_intervals(ax, rows, ["0.25"] * len(rows))
        ax.axvline(0.5, color="0.5", linestyle="--", linewidth=0.8, zorder=1)
        ax.set_yticks(range(len(pairs)), [f"{x}\nvs {y}" for x, y, _ in pairs][::-1])
        ax.set_xlim(0.0, 1.0)
        ax.set_xlabel("P(X > Y)")
        _finish(fig)
    _save(fig, path, formats)
    return fig
