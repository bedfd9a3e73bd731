"""What every config section is built of: ``Count``, ``Probability`` and the base ``Section``.

Torch-free, like ``deepnoma.config.learners``: the programs' ``--help`` reads the learners'
sections without importing torch.
"""

from __future__ import annotations

import math
from typing import Annotated, Any

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field

__all__ = ["Count", "Probability", "Section"]


def _whole_number(value: Any) -> Any:
    """A float that is a whole number as an int (``2e7`` -> 20000000); anything else unchanged."""
    if not isinstance(value, float):
        return value  # the strict int check refuses strings and bools
    if not math.isfinite(value) or not value.is_integer():
        raise ValueError(
            f"{value!r} is not a whole number: give an integer (20000000 and 2e7 both work)"
        )
    if abs(value) >= 2**53:
        # From 2^53 on a float no longer holds every integer: 2^53 + 1 reads as 2^53, so what
        # was written may not be what arrived.
        raise ValueError(f"{value!r} is too large to be exact as a float: write all its digits")
    return int(value)


Count = Annotated[int, BeforeValidator(_whole_number)]
"""An integer count, size or seed; also accepts a float that is a whole number (``2e7``)."""
Probability = Annotated[float, Field(ge=0.0, le=1.0, allow_inf_nan=False)]


class Section(BaseModel):
    """A config section: unknown keys refused, no type coercion, immutable, finite floats."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False)
