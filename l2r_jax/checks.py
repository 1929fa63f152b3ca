"""Checks shared by the settings dataclasses (the algorithms' and training's): every numeric field
has a stated range, floats are finite, layer sizes are positive."""

from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Mapping, Sequence

_INTERVAL = re.compile(r"([\[(])\s*(-inf|[-+0-9.e_]+)\s*,\s*(inf|[-+0-9.e_]+)\s*([\])])")


def interval(text: str) -> tuple[float, float, bool, bool]:
    """(low, high, low included, high included) of an interval written as "(0, 1]" or "[1, inf)"."""
    match = _INTERVAL.fullmatch(text)
    if match is None:
        raise ValueError(f"not an interval: {text!r}")
    opening, low, high, closing = match.groups()
    return float(low), float(high), opening == "[", closing == "]"


def inside(value: float, text: str) -> bool:
    """Whether ``value`` lies in the interval ``text`` ("(0, 1]", ...)."""
    low, high, low_in, high_in = interval(text)
    return (low < value or (low_in and value == low)) and (value < high or (high_in and value == high))


def check_ranges(config, ranges: Mapping[str, str], prefix: str = "") -> None:
    """Raise ValueError naming (``prefix`` + name) the first field of the dataclass ``config``
    outside its interval in ``ranges`` (name -> "(0, 1]", "[1, inf)", ...): a number, an int where
    the field is an int (a bool is neither), each entry of a tuple field; None passes (an optional
    setting left unset)."""
    types = {f.name: str(f.type) for f in dataclasses.fields(config)}
    for name, text in ranges.items():
        value = getattr(config, name)
        if value is None:
            continue
        integer = types[name].startswith(("int", "tuple[int"))
        many = isinstance(value, Sequence)
        for v in value if many else (value,):
            kind = int if integer else (int, float)
            if isinstance(v, bool) or not isinstance(v, kind) or not inside(v, text):
                what = "an int" if integer else "a number"
                entries = " (each entry)" if many else ""
                raise ValueError(f"{prefix}{name}{entries} must be {what} in {text}, got {value!r}")


def check_finite_floats(config, prefix: str = "") -> None:
    """Raise ValueError naming (``prefix`` + name) the first float field of the dataclass ``config``
    that is NaN or infinite."""
    for field in dataclasses.fields(config):
        value = getattr(config, field.name)
        if isinstance(value, float) and not math.isfinite(value):
            raise ValueError(f"{prefix}{field.name} must be finite, got {value!r}")


def check_layer_sizes(config, names: tuple[str, ...], prefix: str = "") -> None:
    """Raise ValueError naming the first of ``names`` (hidden layer widths) that is empty or holds a
    size below 1."""
    for name in names:
        sizes = getattr(config, name)
        if not sizes or any(type(s) is not int or s < 1 for s in sizes):
            raise ValueError(f"{prefix}{name} must be a non-empty list of positive sizes, got {sizes}")
