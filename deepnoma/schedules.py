"""Schedules as pure functions of the env steps collected so far (so a resumed run matches)."""

from __future__ import annotations

from deepnoma.config.schema import EpsilonSchedule

__all__ = ["epsilon_at"]


def epsilon_at(schedule: EpsilonSchedule, frames: int) -> float:
    """Exploration rate after ``frames`` env steps.

    Linear: ``start + (end - start) * min(1, frames / decay_frames)``. Exponential: geometric
    interpolation between ``start`` and ``end`` over the same span. Constant ``end`` afterwards.
    """
    frac = min(1.0, max(0, frames) / schedule.decay_frames)
    if schedule.kind == "linear":
        return schedule.start + (schedule.end - schedule.start) * frac
    if schedule.start == 0:
        return 0.0
    return schedule.start * (schedule.end / schedule.start) ** frac
