"""Argument checks shared by every layer: one wording for "``name`` must be ..., got ...".

Hand-written on purpose: the checks are a dozen scalar range tests whose messages name the
argument, its allowed range and the value given, in one line. A validated-config library
(pydantic v2, msgspec) was considered; it would add a compiled dependency and a multi-line
error format to every env constructor for checks this module does in 60 lines.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np


def number(
    name: str,
    value: Any,
    *,
    low: float = -math.inf,
    high: float = math.inf,
    low_open: bool = False,
    high_open: bool = False,
    integer: bool = False,
) -> float | int:
    """``value`` as a float (an int with ``integer=True``) if it is a finite number in the range
    (``low_open``, ``high_open``: that end excluded), else ``ValueError`` naming ``name``, the
    allowed range and the value."""
    kind = "an integer" if integer else "a number"
    ok_type = isinstance(value, (int, np.integer)) if integer else isinstance(value, (int, float, np.number))
    if (
        isinstance(value, (bool, np.bool_))
        or not ok_type
        or isinstance(value, complex | np.complexfloating)
        or not math.isfinite(value)
    ):
        raise ValueError(f"{name} must be {kind}, got {value!r}")
    if value < low or value > high or (low_open and value == low) or (high_open and value == high):
        raise ValueError(
            f"{name} must be in {'(' if low_open else '['}{low}, {high}{')' if high_open else ']'}, got {value!r}"
        )
    return int(value) if integer else float(value)


def dataclass_numbers(obj: object, *, positive: Iterable[str] = (), nonnegative: Iterable[str] = ()) -> None:
    """Coerce the named fields of a (frozen) dataclass to float, checking their sign; the error
    names ``Class.field``. Meant for ``__post_init__``."""
    cls = type(obj).__name__
    for names, kind in ((positive, "positive"), (nonnegative, "non-negative")):
        for field in names:
            value = getattr(obj, field)
            if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
                raise ValueError(f"{cls}.{field} must be a number, got {value!r}")
            if not math.isfinite(value) or (value <= 0.0 if kind == "positive" else value < 0.0):
                raise ValueError(f"{cls}.{field} must be a {kind} finite number, got {value!r}")
            object.__setattr__(obj, field, float(value))


def known_keys(where: str, table: Mapping[str, Any], allowed: Iterable[str]) -> None:
    """``ValueError`` naming ``where`` and listing the allowed keys if ``table`` has any other."""
    allowed = set(allowed)
    unknown = sorted(set(table) - allowed)
    if unknown:
        raise ValueError(f"{where}: unknown keys {unknown}; allowed: {', '.join(sorted(allowed))}")
