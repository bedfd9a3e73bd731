"""Small helpers shared by several test modules (not a test module itself)."""

from pathlib import Path

import numpy as np


def walk(start, target, n_slots):
    """A [n_slots+1, 2] path: x first, then y, towards target, then oscillate left/right."""
    cells = [tuple(start)]
    x, y = start
    for _ in range(n_slots):
        if x != target[0]:
            x += 1 if target[0] > x else -1
        elif y != target[1]:
            y += 1 if target[1] > y else -1
        else:
            x += 1 if (x, y) == tuple(target) else -1
        cells.append((x, y))
    return np.array(cells, dtype=np.int64)


def paths(starts, targets, n_slots):
    """[n_slots+1, N, 2] for one start and target per UAV."""
    return np.stack([walk(s, t, n_slots) for s, t in zip(starts, targets, strict=True)], axis=1)


def snapshot(folder: Path) -> dict[str, bytes]:
    """Every file below ``folder`` (its lock aside) by relative path: to show nothing changed."""
    return {
        str(p.relative_to(folder)): p.read_bytes()
        for p in sorted(folder.rglob("*"))
        if p.is_file() and p.name != ".lock"
    }


def tb_scalars(run: Path) -> dict[str, list[tuple[int, float]]]:
    """Every scalar of a run's TensorBoard events as (step, value), as TensorBoard shows them.

    The ``perf/`` throughput tags are left out: wall-clock, not part of the result.
    """
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(run / "tb"), size_guidance={"scalars": 0})
    acc.Reload()
    return {
        tag: [(e.step, e.value) for e in acc.Scalars(tag)]
        for tag in acc.Tags()["scalars"]
        if not tag.startswith("perf/")
    }


def _hidden_tick_labels(fig) -> set[int]:
    """Ids of tick labels outside their axis' view: kept by matplotlib but never drawn."""
    hidden = set()
    for ax in fig.axes:
        for axis in (ax.xaxis, ax.yaxis):
            lo, hi = sorted(axis.get_view_interval())
            span = hi - lo
            for tick in axis.get_major_ticks() + axis.get_minor_ticks():
                if not lo - 1e-9 * span <= tick.get_loc() <= hi + 1e-9 * span:
                    hidden |= {id(tick.label1), id(tick.label2)}
    return hidden


def print_problems(fig, width_in: float, min_pt: float = 8.0) -> list[str]:
    """What keeps a figure from print: its width, small or clipped text, titles, lone entries.

    The figure is drawn first (tick labels exist only then). Returns one line per problem.
    """
    import math
    import re

    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.text import Text

    problems = []
    if not math.isclose(fig.get_figwidth(), width_in):
        problems.append(f"{fig.get_figwidth()} in wide, not {width_in}")
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    renderer = canvas.get_renderer()
    frame = fig.bbox
    hidden = _hidden_tick_labels(fig)
    for text in fig.findobj(Text):
        if not text.get_visible() or not text.get_text().strip() or id(text) in hidden:
            continue
        if text.get_fontsize() < min_pt:
            problems.append(f"{text.get_text()!r} at {text.get_fontsize()} pt")
        box = text.get_window_extent(renderer)
        if box.x0 < frame.x0 - 1 or box.x1 > frame.x1 + 1 or box.y0 < frame.y0 - 1:
            problems.append(f"{text.get_text()!r} sticks out of the figure")
    if fig._suptitle is not None and fig._suptitle.get_text():
        problems.append(f"a figure title {fig._suptitle.get_text()!r}")
    for ax in fig.axes:
        if ax.get_title() or ax.get_title(loc="right"):
            problems.append(f"an axes title {ax.get_title()!r}")
        left = ax.get_title(loc="left")
        if left and not re.fullmatch(r"\([a-z]\)( .+)?", left):
            problems.append(f"a left title {left!r} that is no panel label")
    for legend in fig.legends:
        n, ncol = len(legend.get_texts()), legend._ncols
        if ncol > 1 and n > ncol and n % ncol == 1:
            problems.append(f"a legend of {n} entries in {ncol} columns leaves one alone")
    return problems


def pdf_fonts(pdf: bytes) -> dict[str, object]:
    """The font types and text sizes of a PDF written by matplotlib.

    Returns:
        ``{"type3": bool, "truetype": bool, "sizes": [pt, ...], "width_pt": float}``: whether
        a Type 3 font is in its font dictionary, whether a TrueType (Type 42: ``/TrueType`` or
        ``/CIDFontType2``, embedded as ``/FontFile2``) one is, every size of a ``Tf``
        operator in its (deflated) content streams and the width of its page.
    """
    import re
    import zlib

    sizes = []
    for stream in re.findall(rb"stream\r?\n(.*?)\r?\nendstream", pdf, flags=re.S):
        try:
            data = zlib.decompress(stream)
        except zlib.error:
            data = stream
        sizes += [float(v) for v in re.findall(rb"/F\d+ ([0-9.]+) Tf", data)]
    (box,) = set(re.findall(rb"/MediaBox \[\s*([0-9. ]+?)\s*\]", pdf))
    return {
        "type3": b"/Subtype /Type3" in pdf,
        "truetype": (b"/CIDFontType2" in pdf or b"/Subtype /TrueType" in pdf)
        and b"/FontFile2" in pdf,
        "sizes": sizes,
        "width_pt": float(box.split()[2]),
    }
