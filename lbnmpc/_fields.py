"""Typed reads of the fields of a JSON document, each error naming the field.

A design file is data from anywhere; every value read from it goes through one of these,
so a wrong type, a wrong shape or a non-finite number is one line that says where
(``tightening.offsets_x: expected shape (8, 8), got (3,)``), never a traceback from deep
inside numpy.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray


class FieldError(ValueError):
    """A field of a document with the wrong type, shape or value."""


def _what(v: Any) -> str:
    text = repr(v)
    return text if len(text) <= 60 else text[:57] + "..."


def read_int(v: Any, field: str, low: int | None = None, high: int | None = None) -> int:
    """An integer (not a bool, not a float) in ``[low, high]``."""
    if isinstance(v, bool) or not isinstance(v, int):
        raise FieldError(f"{field}: expected an integer, got {_what(v)}")
    if (low is not None and v < low) or (high is not None and v > high):
        raise FieldError(f"{field}: {v} is outside [{low}, {high}]")
    return v


def read_number(v: Any, field: str, *, finite: bool = True, positive: bool = False) -> float:
    """A float (a JSON number; a bool is refused)."""
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise FieldError(f"{field}: expected a number, got {_what(v)}")
    x = float(v)
    if finite and not math.isfinite(x):
        raise FieldError(f"{field}: expected a finite number, got {x}")
    if positive and not x > 0:
        raise FieldError(f"{field}: expected a number > 0, got {x}")
    return x


def read_string(v: Any, field: str, choices: tuple[str, ...] | None = None) -> str:
    """A string, optionally one of ``choices``."""
    if not isinstance(v, str):
        raise FieldError(f"{field}: expected a string, got {_what(v)}")
    if choices is not None and v not in choices:
        raise FieldError(f"{field}: expected one of {list(choices)}, got {v!r}")
    return v


def read_strings(v: Any, field: str, n: int | None = None) -> tuple[str, ...]:
    """A list of strings (of length ``n`` when given)."""
    if not isinstance(v, list) or not all(isinstance(s, str) for s in v):
        raise FieldError(f"{field}: expected a list of strings, got {_what(v)}")
    if n is not None and len(v) != n:
        raise FieldError(f"{field}: expected {n} entries, got {len(v)}")
    return tuple(v)


def read_mapping(v: Any, field: str) -> dict[str, Any]:
    """A JSON object."""
    if not isinstance(v, dict):
        raise FieldError(f"{field}: expected a JSON object, got {_what(v)}")
    return v


def read_array(v: Any, field: str, shape: tuple[int | None, ...], *, finite: bool = True
          ) -> NDArray[np.float64]:
    """A float array of ``shape`` (None: any length along that axis) from nested lists.

    A ragged list, a string or a bool inside, a wrong shape or (``finite``) a NaN or an
    infinity is refused.
    """
    try:
        # dtype=object keeps the JSON values as they are (a float array would turn "1.5"
        # and True into numbers); a ragged list stays a list element and is caught below.
        o = np.array(v, dtype=object)
    except ValueError:
        raise FieldError(f"{field}: ragged nested lists (rows of different lengths)") \
            from None
    if o.size == 0 and o.ndim < len(shape) and isinstance(v, list):
        o = o.reshape(tuple(0 if s is None else s for s in shape))
    kinds = set(map(type, o.ravel().tolist()))
    if o.ndim != len(shape) or not kinds <= {int, float}:
        raise FieldError(f"{field}: expected {len(shape)}-dimensional nested lists of "
                         f"numbers, got {_what(v)}")
    try:
        a = o.astype(float)
    except OverflowError:
        raise FieldError(f"{field}: a number too large for a float") from None
    if a.ndim != len(shape) or any(s is not None and s != n for s, n in zip(shape, a.shape,
                                                                           strict=True)):
        want = tuple("*" if s is None else s for s in shape)
        raise FieldError(f"{field}: expected shape {want}, got {a.shape}")
    if finite and not np.all(np.isfinite(a)):
        raise FieldError(f"{field}: contains NaN or infinity")
    return a
