"""Flat JSON arrays of numbers or of plain strings read straight from the body's bytes.

A fast path of :mod:`.json` that builds no Python object per value: the array's bytes are
checked against the JSON grammar with vectorised numpy (numbers: ``-?(0|[1-9][0-9]*)(\\.[0-9]+)?
([eE][+-]?[0-9]+)?``; strings: ``"..."`` without escapes or control characters, valid UTF-8),
whitespace allowed only around the commas and brackets, then converted (numbers with
``numpy.fromstring``, correctly rounded; strings as Arrow strings), in blocks of about
``_BLOCK_BYTES`` so that the temporaries of the checks stay small whatever the array's size.
Anything else (escapes, ``true``/``null``, nesting, numbers beyond float64, a malformed array)
returns ``None`` and the standard decoder reads the array, so every error message is the
decoder's.
"""

from __future__ import annotations

import numpy as np
import pyarrow as pa
from numpy.typing import NDArray

_WS = np.zeros(256, dtype=bool)
_WS[[0x20, 0x09, 0x0A, 0x0D]] = True
_NUMBER_CHARS = np.zeros(256, dtype=bool)
_NUMBER_CHARS[list(b"0123456789+-.eE,")] = True
_COMMA, _MINUS, _PLUS, _DOT, _QUOTE = (ord(c) for c in ',-+."')


def _span(body: bytes, start: int) -> tuple[NDArray[np.uint8], int] | None:
    """The bytes between ``[`` at ``start`` and the first ``]`` after it, and the offset just
    past that ``]``."""
    end = body.find(b"]", start)
    if end < 0:
        return None
    return np.frombuffer(body, dtype=np.uint8, count=end - start - 1, offset=start + 1), end + 1


def _strip(u: NDArray[np.uint8]) -> NDArray[np.uint8] | None:
    """``u`` without whitespace, or None when whitespace separates two parts of one value."""
    ws = _WS[u]
    if not ws.any():
        return u
    keep = np.flatnonzero(~ws)
    core = u[keep]
    gap = np.diff(keep) > 1
    if gap.any():
        left, right = core[:-1][gap], core[1:][gap]
        if not ((left == _COMMA) | (right == _COMMA)).all():
            return None
    return core


def _numbers_valid(c: NDArray[np.uint8]) -> bool:
    """Whether ``c`` (no whitespace, non-empty) is comma-separated JSON numbers."""
    if not _NUMBER_CHARS[c].all():
        return False
    digit = (c >= 48) & (c <= 57)
    prev = np.concatenate(([_COMMA], c[:-1]))
    prev2 = np.concatenate(([_COMMA, _COMMA], c[:-2]))[: len(c)]
    nxt = np.concatenate((c[1:], [_COMMA]))
    pdig = np.concatenate(([False], digit[:-1]))
    ndig = np.concatenate((digit[1:], [False]))
    is_e = (c == 101) | (c == 69)
    p_e = (prev == 101) | (prev == 69)
    ok = digit.copy()
    ok |= (c == _COMMA) & pdig & (ndig | (nxt == _MINUS))
    ok |= (c == _MINUS) & ((prev == _COMMA) | p_e) & ndig
    ok |= (c == _PLUS) & p_e & ndig
    ok |= (c == _DOT) & pdig & ndig
    ok |= is_e & pdig & (ndig | (nxt == _PLUS) | (nxt == _MINUS))
    if not ok.all():
        return False
    int_start = digit & ((prev == _COMMA) | ((prev == _MINUS) & (prev2 == _COMMA)))
    if (int_start & (c == 48) & ndig).any():  # a leading zero
        return False
    ids = np.cumsum(c == _COMMA, dtype=np.int32)
    k = int(ids[-1]) + 1
    dots, exps = np.flatnonzero(c == _DOT), np.flatnonzero(is_e)
    if np.bincount(ids[dots], minlength=k).max(initial=0) > 1:
        return False
    if np.bincount(ids[exps], minlength=k).max(initial=0) > 1:
        return False
    dot_at = np.full(k, -1, dtype=np.int64)
    dot_at[ids[dots]] = dots
    e_at = np.full(k, np.iinfo(np.int64).max, dtype=np.int64)
    e_at[ids[exps]] = exps
    return not bool((dot_at > e_at).any())


#: Numbers are checked and converted in blocks of about this many bytes (split at commas), so
#: the check's temporaries stay small whatever the array's size.
_BLOCK_BYTES = 1 << 18


def _number_block(u: NDArray[np.uint8]) -> NDArray[np.float64] | None:
    """The numbers of one block (between two separating commas), or None."""
    core = _strip(u)
    if core is None or core.size == 0 or not _numbers_valid(core):
        return None
    values = np.fromstring(core.tobytes(), dtype=np.float64, sep=",")
    if values.size != int(np.count_nonzero(core == _COMMA)) + 1 or not np.isfinite(values).all():
        return None  # beyond float64: the decoder's value and message
    negative_zeros = np.flatnonzero((values == 0) & np.signbit(values))
    if negative_zeros.size:
        # "-0" is the integer 0 (+0.0) to the decoder, "-0.0" (or "-0e0") is -0.0
        commas = np.flatnonzero(core == _COMMA)
        starts = np.concatenate(([0], commas + 1))
        ends = np.concatenate((commas, [core.size]))
        for i in negative_zeros:
            if ends[i] - starts[i] == 2:  # the token is exactly "-0"
                values[i] = 0.0
    return values


def read_numbers(body: bytes, start: int) -> tuple[NDArray[np.float64], int] | None:
    """The array of numbers at ``body[start] == '['`` as float64 and the offset past it, or
    None (module docstring)."""
    found = _span(body, start)
    if found is None:
        return None
    span, end = found
    blank = _strip(span[:64]) if span.size <= 64 else None
    if blank is not None and blank.size == 0:
        return np.empty(0, dtype=np.float64), end
    out = np.empty(body.count(b",", start + 1, end - 1) + 1, dtype=np.float64)
    lo, filled, stop = start + 1, 0, end - 1
    while lo <= stop:
        cut = body.find(b",", min(lo + _BLOCK_BYTES, stop), stop)
        hi = stop if cut < 0 else cut
        block = np.frombuffer(body, dtype=np.uint8, count=hi - lo, offset=lo)
        values = _number_block(block)
        if values is None or filled + values.size > out.size:
            return None
        out[filled : filled + values.size] = values
        filled += values.size
        lo = hi + 1
    return (out, end) if filled == out.size else None


def read_strings(body: bytes, start: int) -> tuple[pa.ChunkedArray, int] | None:
    """The array of strings at ``body[start] == '['`` as Arrow strings (one chunk per block of
    about ``_BLOCK_BYTES``, cut after a closing quote) and the offset past it, or None (module
    docstring)."""
    found = _span(body, start)
    if found is None:
        return None
    span, end = found
    lo, stop = start + 1, end - 1
    if body.find(b"\\", lo, stop) >= 0:
        return None
    if body.find(b'"', lo, stop) < 0:
        blank = _strip(span)
        if blank is not None and blank.size == 0:
            return pa.chunked_array([pa.array([], pa.string())]), end
        return None
    chunks: list[pa.StringArray] = []
    while lo < stop:
        hi = _after_closing_quote(body, lo, stop)
        if hi is None:
            return None
        block = np.frombuffer(body, dtype=np.uint8, count=hi - lo, offset=lo)
        strings = _string_block(block, first=not chunks)
        if strings is None:
            return None
        chunks.append(strings)
        lo = hi
    return pa.chunked_array(chunks, pa.string()), end


def _after_closing_quote(body: bytes, lo: int, stop: int) -> int | None:
    """The end of a block starting at ``lo``: just past the first closing quote at least
    ``_BLOCK_BYTES`` on (quotes alternate: no string holds one without an escape), or ``stop``
    (the array's ``]``) when there is none; None for an unclosed string."""
    q = body.find(b'"', min(lo + _BLOCK_BYTES, stop), stop)
    if q < 0:
        return stop
    if body.count(b'"', lo, q + 1) % 2:  # an opening quote: the block ends at its closing one
        q = body.find(b'"', q + 1, stop)
        if q < 0:
            return None
    nxt = body.find(b'"', q + 1, stop)
    return q + 1 if nxt >= 0 else stop


def _string_block(span: NDArray[np.uint8], first: bool) -> pa.StringArray | None:
    """The strings of one block: ``"..."`` values separated by commas (the blocks after the
    first start with the comma before their first string; the last block may end with blanks),
    or None."""
    quotes = np.flatnonzero(span == _QUOTE)
    if quotes.size == 0 or quotes.size % 2:
        return None
    opens, closes = quotes[0::2], quotes[1::2]
    inside = np.zeros(span.size + 1, dtype=np.int8)
    inside[opens + 1] += 1
    inside[closes] -= 1
    in_str = np.cumsum(inside[:-1], dtype=np.int8).astype(bool)
    outside = ~in_str
    outside[quotes] = False
    separators = _strip(span[outside])
    if separators is None or not bool(np.all(separators == _COMMA)):
        return None
    if separators.size != opens.size - (1 if first else 0):
        return None
    if (span[in_str] < 0x20).any():  # control characters must be escaped in JSON
        return None
    # the first and last non-blank bytes: a quote (or, after the first block, the comma
    # before it) and a quote: nothing before or after the strings
    rest = _strip(span)
    if rest is None or rest[0] != (_QUOTE if first else _COMMA) or rest[-1] != _QUOTE:
        return None
    lengths = (closes - opens - 1).astype(np.int64)
    offsets = np.concatenate(([0], np.cumsum(lengths))).astype(np.int32)
    data = span[in_str]
    arr = pa.StringArray.from_buffers(
        len(lengths), pa.py_buffer(offsets), pa.py_buffer(data.tobytes())
    )
    try:
        arr.validate(full=True)
    except pa.ArrowInvalid:
        return None  # not UTF-8: the decoder's message
    return arr
