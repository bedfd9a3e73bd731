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
