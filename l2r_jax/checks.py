"""A check shared by the settings dataclasses (algorithms' and training's): floats are finite."""

from __future__ import annotations

import dataclasses
import math


def check_finite_floats(config, prefix: str = "") -> None:
    """Raise ValueError naming (``prefix`` + name) the first float field of the dataclass ``config``
    that is NaN or infinite."""
    for field in dataclasses.fields(config):
        value = getattr(config, field.name)
        if isinstance(value, float) and not math.isfinite(value):
            raise ValueError(f"{prefix}{field.name} must be finite, got {value!r}")
