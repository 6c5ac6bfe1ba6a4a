"""Columnar JSON passes: one object of columns, ``{"time": [...], "bx": [...], ...}``.

The object is read one column at a time (the key, then that column's array: from the bytes by
:mod:`.json_arrays` when it is a flat array of numbers or of unescaped strings in an ASCII
body, else with the standard ``json`` decoder), and each array is converted to numpy before
the next is decoded, so the Python objects of only one column are alive at once. Before a
numeric column is decoded its commas are counted: an array of more values than the row limit
answers 413 without being built. Nesting deeper than the interpreter's recursion limit
(``[[[[...``) is an invalid pass, not a crash. A syntax error anywhere is reported first, then
the structure, then cells.
"""

from __future__ import annotations

import json
import re
from json.decoder import scanstring  # type: ignore[attr-defined]
from typing import Any

import numpy as np
import pyarrow as pa
from numpy.typing import NDArray

from calib_core import Telemetry

from .checks import Mode, Options, check_columns, check_count, check_lengths, is_known_column
from .columns import ColumnSource, convert_columns
from .errors import CellError, PassTooLarge, PassValidationError, show
from .json_arrays import read_numbers, read_strings
from .times import parse_time_chunks, parse_time_strings

_WS = re.compile(r"[ \t\n\r]*")
_DECODER = json.JSONDecoder()


def _json_kind(v: object) -> str:
    t = type(v)
    if t is float or t is int:
        return "number"
    if t is str:
        return "string"
    if v is None:
        return "null"
    return "other"


def _json_floats(values: list[Any], column: str, allow_bool: bool = False) -> NDArray[np.float64]:
    types = set(map(type, values))
    allowed = {int, float, bool} if allow_bool else {int, float}
    if types <= allowed:
        try:
            return np.array(values, dtype=np.float64)
        except OverflowError:
            for i, v in enumerate(values):
                if type(v) is int and abs(v) > 1.7e308:
                    raise CellError(i, column, f"{show(v)} is out of float64 range") from None
            raise
    for i, v in enumerate(values):
        if type(v) not in allowed:
            if v is None:
                raise CellError(i, column, "empty cell (null)")
            what = "0 or 1" if allow_bool else "a number"
            raise CellError(i, column, f"{show(v)} is not {what}")
    raise AssertionError("unreachable")  # pragma: no cover


def _json_times(values: list[Any]) -> NDArray[np.float64]:
    types = set(map(type, values))
    first = _json_kind(values[0])
    if types <= {int, float}:
        return _json_floats(values, "time")
    if types == {str}:
        return parse_time_strings(pa.array(values, pa.string()))[0]
    for i, v in enumerate(values):
        k = _json_kind(v)
        if k == "null":
            raise CellError(i, "time", "empty cell (null)")
        if k == "other" or first not in ("number", "string"):
            bad = i if k == "other" else 0
            raise CellError(bad, "time", f"{show(values[bad])} is not a time")
        if k != first:
            raise CellError(
                i,
                "time",
                f"{show(v)} is {'Unix seconds' if k == 'number' else 'an ISO 8601 time'} but "
                f"row 1 is {'Unix seconds' if first == 'number' else 'an ISO 8601 time'} "
                "(mixed formats)",
            )
    raise AssertionError("unreachable")  # pragma: no cover


def _json_mode(values: list[Any]) -> Mode:
    if set(map(type, values)) <= {str}:
        return Mode.from_arrow(pa.array(values, pa.string()))
    for i, v in enumerate(values):
        if type(v) is not str:
            if v is None:
                raise CellError(i, "mode", "empty cell (null)")
            raise CellError(i, "mode", f"{show(v)} is not a mode label (a string)")
    raise AssertionError("unreachable")  # pragma: no cover


class _Column:
    """One decoded top-level member: its name, array length or other JSON type, and (for a
    known column) the converted values or the cell error they raised."""

    def __init__(self, name: str, value: Any) -> None:
        self.name = name
        self.length = len(value) if isinstance(value, list) else None
        self.type_name = type(value).__name__
        self.values: NDArray[np.float64] | Mode | None = None
        self.error: CellError | None = None

    @classmethod
    def of(cls, name: str, length: int) -> _Column:
        """A column array of ``length`` values (read without the decoder)."""
        col = cls(name, None)
        col.length, col.type_name = length, "list"
        return col


def _convert(name: str, values: list[Any]) -> NDArray[np.float64] | Mode:
    if name == "time":
        return _json_times(values) if values else np.empty(0, np.float64)
    if name == "mode":
        return _json_mode(values)
    return _json_floats(values, name, allow_bool=name == "mtq")


def _screen_length(doc: _Doc, idx: int, opts: Options) -> None:
    """413 when the flat array at ``idx`` (no strings, no nesting before its first ``]``)
    holds more values than the row limit, counted by its commas before it is decoded."""
    buf, t = doc.buf, doc.tokens
    if not buf.startswith(t["["], idx):
        return
    end = buf.find(t["]"], idx)
    commas = buf.count(t[","], idx, end) if end > 0 else 0
    if commas >= opts.max_samples and max(buf.find(t[c], idx + 1, end) for c in '"[{') < 0:
        raise PassTooLarge(commas + 1, opts.max_samples)


def _fast_member(
    body: bytes | None, idx: int, key: str, seen: list[_Column]
) -> tuple[_Column, int] | None:
    """A known column read by :mod:`.json_arrays` (``body``: the ASCII body, whose offsets are
    those of the text), and the offset past it; None when the decoder must read it."""
    if body is None or not body.startswith(b"[", idx):
        return None
    if not is_known_column(key) or any(c.name == key for c in seen):
        return None
    first = body[idx + 1 : idx + 64].lstrip(b" \t\r\n")[:1]
    if (first == b'"' and key in ("time", "mode")) or (first == b"]" and key == "mode"):
        strings = read_strings(body, idx)
        if strings is None:
            return None
        col = _Column.of(key, len(strings[0]))
        try:
            if key == "mode":
                col.values = Mode.from_arrow(strings[0])
            else:
                col.values = parse_time_chunks(strings[0]) if len(strings[0]) else None
        except CellError as e:
            col.error = e.with_traceback(None)  # its frames would keep the values alive
        return (col, strings[1]) if col.values is not None or col.error is not None else None
    if first == b'"' or key == "mode":
        return None
    numbers = read_numbers(body, idx)
    if numbers is None:
        return None
    col = _Column.of(key, len(numbers[0]))
    col.values = numbers[0]
    return col, numbers[1]


_WS_BYTES = re.compile(rb"[ \t\n\r]*")
#: a key the decoder must read: an escape or a control character before its closing quote
_KEY_SPECIAL = re.compile(rb'[\x00-\x1f\\"]')


class _Doc:
    """The body as :func:`_members` reads it: an ASCII (UTF-8) body as its bytes, decoded to
    text only when the standard decoder or an error message needs it (offsets are the same);
    any other body as its decoded text."""

    def __init__(self, body: bytes) -> None:
        self.body = body
        self.ascii = body.isascii() and json.detect_encoding(body) == "utf-8"
        self._text: str | None = None if self.ascii else _decode_text(body)
        self.buf: Any = body if self.ascii else self._text
        self.ws: re.Pattern[Any] = _WS_BYTES if self.ascii else _WS
        self.tokens: dict[str, Any] = {c: c.encode() if self.ascii else c for c in '{}[]":,'}

    @property
    def text(self) -> str:
        if self._text is None:
            self._text = _decode_text(self.body)
        return self._text

    def error(self, msg: str, idx: int) -> json.JSONDecodeError:
        return json.JSONDecodeError(msg, self.text, idx)

    def key(self, idx: int) -> tuple[str, int]:
        """The string starting just after the quote at ``idx - 1``, and the offset past it."""
        if self.ascii:
            m = _KEY_SPECIAL.search(self.body, idx)
            if m is not None and m.group() == b'"':
                return self.body[idx : m.start()].decode("ascii"), m.end()
        key, end = scanstring(self.text, idx)
        return key, end

    def skip_ws(self, i: int) -> int:
        m = self.ws.match(self.buf, i)
        assert m is not None  # the pattern matches the empty string
        return m.end()


def _members(doc: _Doc, opts: Options) -> list[_Column]:
    """The top-level members of the object in ``doc``, each column converted as it is read
    (an ASCII body's arrays by :func:`_fast_member` where they can). Raises
    json.JSONDecodeError with the standard decoder's messages."""
    buf, t = doc.buf, doc.tokens
    idx = doc.skip_ws(0)
    if not buf.startswith(t["{"], idx):
        raise _NotAnObjectError()
    out: list[_Column] = []
    idx = doc.skip_ws(idx + 1)
    if buf.startswith(t["}"], idx):
        idx += 1
    else:
        while True:
            if not buf.startswith(t['"'], idx):
                raise doc.error("Expecting property name enclosed in double quotes", idx)
            key, idx = doc.key(idx + 1)
            idx = doc.skip_ws(idx)
            if not buf.startswith(t[":"], idx):
                raise doc.error("Expecting ':' delimiter", idx)
            idx = doc.skip_ws(idx + 1)
            _screen_length(doc, idx, opts)
            fast = _fast_member(doc.body if doc.ascii else None, idx, key, out)
            if fast is not None:
                out.append(fast[0])
                idx = fast[1]
            else:
                value, idx = _DECODER.raw_decode(doc.text, idx)
                out.append(_read_member(key, value, out))
                del value
            idx = doc.skip_ws(idx)
            if buf.startswith(t[","], idx):
                idx = doc.skip_ws(idx + 1)
                continue
            if not buf.startswith(t["}"], idx):
                raise doc.error("Expecting ',' delimiter", idx)
            idx += 1
            break
    idx = doc.skip_ws(idx)
    if idx != len(buf):
        raise doc.error("Extra data", idx)
    return out


def _read_member(key: str, value: Any, seen: list[_Column]) -> _Column:
    col = _Column(key, value)
    known = is_known_column(key) and all(c.name != key for c in seen)
    if known and isinstance(value, list):
        try:
            col.values = _convert(key, value)
        except CellError as e:
            col.error = e.with_traceback(None)  # its frames would keep the values alive
    return col


class _NotAnObjectError(Exception):
    pass


class _Converted(ColumnSource):
    def __init__(self, columns: dict[str, _Column]) -> None:
        self.columns = columns

    def _get(self, name: str) -> Any:
        """A column's values, once: dropped here, so that a copy into its group frees them."""
        col = self.columns[name]
        if col.error is not None:
            raise col.error
        values, col.values = col.values, None
        return values

    def time(self) -> NDArray[np.float64]:
        out: NDArray[np.float64] = self._get("time")
        return out

    def mode(self) -> Mode:
        out: Mode = self._get("mode")
        return out

    def number(self, name: str) -> NDArray[np.float64]:
        out: NDArray[np.float64] = self._get(name)
        return out


def _decode_text(body: bytes) -> str:
    try:
        return body.decode(json.detect_encoding(body), "surrogatepass")
    except UnicodeDecodeError:
        raise PassValidationError("the JSON body is not valid UTF-8") from None


def parse_json(body: bytes, opts: Options) -> Telemetry:
    """A columnar JSON pass (package docstring for the rules)."""
    doc = _Doc(body)
    try:
        members = _members(doc, opts)
    except json.JSONDecodeError as e:
        raise PassValidationError(
            f"not valid JSON: {e.msg} (JSON line {e.lineno}, column {e.colno})"
        ) from None
    except RecursionError:
        raise PassValidationError(
            "not valid JSON: nested too deeply (a pass holds arrays of numbers and strings)"
        ) from None
    except _NotAnObjectError:
        raise PassValidationError(
            'a JSON pass is one object of columns: {"time": [...], "bx": [...], ...}'
        ) from None
    del doc
    names = [c.name for c in members]
    for j, c in enumerate(members):
        if c.name in names[:j]:
            raise PassValidationError(f"duplicate column {c.name!r}", column=c.name)
    check_columns(names, line=None)
    for c in members:
        if c.length is None:
            raise PassValidationError(
                f"column {c.name!r} must be a JSON array, got {c.type_name}", column=c.name
            )
    n = check_lengths({c.name: c.length or 0 for c in members})
    check_count(n, opts)
    return convert_columns(names, _Converted({c.name: c for c in members}), opts, n)
