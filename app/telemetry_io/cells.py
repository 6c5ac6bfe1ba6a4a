"""Text cells: the number syntax, the first empty cell and the first cell Arrow cannot cast."""

from __future__ import annotations

import re

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
from numpy.typing import NDArray

from .errors import CellError, show

NUMBER_RE = re.compile(r"[+-]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][+-]?[0-9]+)?")
ISO_RE = re.compile(
    r"([0-9]{4})-([0-9]{2})-([0-9]{2})[Tt ]([0-9]{2}):([0-9]{2}):([0-9]{2})"
    r"(?:\.([0-9]+))?(Z|z|[+-][0-9]{2}(?::?[0-9]{2})?)?",
    re.ASCII,
)


def first_cast_failure(arr: pa.Array, typ: pa.DataType) -> int:
    """Index of the first element of ``arr`` that Arrow cannot cast to ``typ`` (bisection)."""
    lo, hi = 0, len(arr)
    while hi - lo > 1:
        mid = (lo + hi) // 2
        try:
            pc.cast(arr.slice(lo, mid - lo), typ)
        except (pa.ArrowInvalid, pa.ArrowNotImplementedError):
            hi = mid
        else:
            lo = mid
    return lo


def not_a_number(text: str) -> str:
    """The message for a cell that is not a number (naming surrounding whitespace)."""
    if text != text.strip() and NUMBER_RE.fullmatch(text.strip()):
        return f"{show(text)} is not a number: surrounding whitespace is not allowed"
    return f"{show(text)} is not a number"


def first_empty(arr: pa.Array) -> int | None:
    empty = np.asarray(pc.equal(pc.binary_length(arr), 0).to_numpy(zero_copy_only=False))
    if empty.any():
        return int(np.argmax(empty))
    return None


def strings_to_float(arr: pa.Array, column: str) -> NDArray[np.float64]:
    """Arrow's float64 parser (the same as the CSV fast path) on a string array."""
    i = first_empty(arr)
    if i is not None:
        raise CellError(i, column, "empty cell")
    try:
        out = pc.cast(arr, pa.float64())
    except (pa.ArrowInvalid, pa.ArrowNotImplementedError):
        i = first_cast_failure(arr, pa.float64())
        raise CellError(i, column, not_a_number(arr[i].as_py())) from None
    return np.asarray(out.to_numpy(zero_copy_only=False), dtype=np.float64)
