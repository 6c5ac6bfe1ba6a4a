"""Pass checks shared by every format: structure (columns, lengths, row count) and values.

Values (the module docstring of the package, step 3) are checked over whole columns at once;
the smallest failing row over all rules is reported, ties going to the earlier rule.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
from numpy.typing import NDArray

from calib_core import (
    ALL_COLUMNS,
    EPHEMERIS_COLUMNS,
    ONBOARD_COLUMNS,
    QUATERNION_COLUMNS,
    REQUIRED_COLUMNS,
    Telemetry,
    unix_to_iso,
)

from .allocation import release
from .errors import CellError, PassTooLarge, PassValidationError, show
from .times import T_MAX_UNIX, T_MIN_UNIX

#: housekeeping columns (docs/telemetry.md): ``hk_<name>``, float, units in the name
HK_NAME = re.compile(r"hk_[A-Za-z0-9_]+", re.ASCII)


def is_known_column(name: str) -> bool:
    """A column of the upload format: one of ALL_COLUMNS or a housekeeping ``hk_<name>``."""
    return name in ALL_COLUMNS or HK_NAME.fullmatch(name) is not None


#: Longest accepted ``mode`` label (characters).
MAX_MODE_LABEL = 64
B_COLUMNS = ("bx", "by", "bz")


class Options:
    """The limits of one parse: sensor range (nT), quaternion norm tolerance, the row limit and
    the most bytes a compressed or encoded column may decode to (the upload byte limit).
    ``on_decoded``: called with the declared decoded size of a compressed body (NPZ, Parquet)
    once it passed the limit and before anything is decompressed (it may raise to refuse)."""

    def __init__(
        self,
        sensor_range_nT: float,
        quaternion_tolerance: float,
        max_samples: int,
        max_decoded_bytes: int = 512 << 20,
        on_decoded: Callable[[int], None] | None = None,
    ):
        self.sensor_range_nT = float(sensor_range_nT)
        self.quaternion_tolerance = float(quaternion_tolerance)
        self.max_samples = int(max_samples)
        self.max_decoded_bytes = int(max_decoded_bytes)
        self.on_decoded = on_decoded

    def decoded(self, nbytes: int) -> None:
        """Report the declared decoded size of a compressed body (see ``on_decoded``)."""
        if self.on_decoded is not None:
            self.on_decoded(nbytes)


def check_columns(names: Sequence[str], line: int | None) -> None:
    """Duplicate, unknown, missing and partial-group columns (docs/telemetry.md, "Columns")."""
    seen: set[str] = set()
    dups = [n for n in names if n in seen or seen.add(n)]  # type: ignore[func-returns-value]
    if dups:
        raise PassValidationError(
            f"duplicate column {', '.join(repr(d) for d in dict.fromkeys(dups))}",
            line=line,
            column=",".join(dict.fromkeys(dups)),
        )
    unknown = [n for n in names if not is_known_column(n)]
    if unknown:
        s = "s" if len(unknown) > 1 else ""
        raise PassValidationError(
            f"unknown column{s} {', '.join(repr(u) for u in unknown)} "
            f"(allowed: {', '.join(ALL_COLUMNS)})",
            line=line,
            column=",".join(unknown),
        )
    missing = [c for c in REQUIRED_COLUMNS if c not in seen]
    if missing:
        s = "s" if len(missing) > 1 else ""
        raise PassValidationError(
            f"missing required column{s} {', '.join(repr(m) for m in missing)}",
            line=line,
            column=",".join(missing),
        )
    for group, what in (
        (QUATERNION_COLUMNS, "quaternion"),
        (EPHEMERIS_COLUMNS, "ephemeris"),
        (ONBOARD_COLUMNS, "onboard bias"),
    ):
        present = [c for c in group if c in seen]
        if present and len(present) != len(group):
            absent = [c for c in group if c not in seen]
            raise PassValidationError(
                f"{what} columns must be given all {len(group)} or none: missing "
                f"{', '.join(repr(a) for a in absent)} (present: {', '.join(present)})",
                line=line,
                column=",".join(absent),
            )


def check_count(n: int, opts: Options, line: int | None = None) -> None:
    if n > opts.max_samples:
        raise PassTooLarge(n, opts.max_samples)
    if n == 0:
        raise PassValidationError("the pass has no data rows", line=line)


def check_lengths(lengths: dict[str, int]) -> int:
    n = lengths["time"]
    for name, ln in lengths.items():
        if ln != n:
            raise PassValidationError(
                f"column {name!r} has {ln} values but 'time' has {n}",
                row=min(ln, n) + 1,
                column=name,
            )
    return n


class Mode:
    """``mode`` as a dictionary: labels and one code per row."""

    def __init__(self, labels: Sequence[str], codes: NDArray[np.integer[Any]]):
        self.labels = list(labels)
        # the narrowest dtype that holds every code (a byte a row for up to 256 labels)
        self.codes = np.asarray(codes, dtype=np.uint8 if len(self.labels) <= 256 else np.int32)

    @staticmethod
    def from_arrow(arr: pa.Array | pa.ChunkedArray) -> Mode:
        chunks = arr.chunks if isinstance(arr, pa.ChunkedArray) else [arr]
        labels: dict[str, int] = {}
        parts: list[NDArray[np.int32]] = []
        for ch in chunks:
            if not pa.types.is_dictionary(ch.type):
                ch = pc.dictionary_encode(ch)
            local = [labels.setdefault(str(v), len(labels)) for v in ch.dictionary.to_pylist()]
            remap = np.asarray(local, dtype=np.int32)
            idx = np.asarray(ch.indices.to_numpy(zero_copy_only=False))
            if remap.size and not np.array_equal(remap, np.arange(remap.size)):
                idx = remap[idx]
            parts.append(idx.astype(np.uint8 if len(labels) <= 256 else np.int32, copy=False))
        codes = np.concatenate(parts) if len(parts) != 1 else parts[0]
        return Mode(list(labels), codes if parts else np.empty(0, np.int32))

    def array(self) -> NDArray[np.str_]:
        width = max((len(s) for s in self.labels), default=1) or 1
        lab = np.array(self.labels, dtype=f"<U{width}")
        return lab[self.codes] if lab.size else np.empty(0, dtype=f"<U{width}")


#: The column groups stored as one (n, k) array: a reader may fill them in place
#: (:func:`stack_for`), so that :func:`stacked` needs no copy.
GROUPS: tuple[tuple[str, ...], ...] = (
    B_COLUMNS,
    tuple(QUATERNION_COLUMNS),
    tuple(EPHEMERIS_COLUMNS[:3]),
    tuple(EPHEMERIS_COLUMNS[3:]),
    tuple(ONBOARD_COLUMNS),
)


def stack_for(name: str, n: int, stacks: dict[tuple[str, ...], NDArray[np.float64]]) -> Any:
    """The column of an (n, k) float64 array of ``stacks`` (allocated once per group) that
    column ``name`` of a group is written to, or None for a column of no group."""
    for group in GROUPS:
        if name in group:
            if group not in stacks:
                stacks[group] = np.empty((n, len(group)), dtype=np.float64)
            return stacks[group][:, group.index(name)]
    return None


def stacked(cols: dict[str, NDArray[np.float64]], names: Sequence[str]) -> NDArray[np.float64]:
    """The columns ``names`` side by side as an (n, k) array: their base without a copy when
    they are the columns, in order, of one C-contiguous float64 array (:func:`stack_for`)."""
    first = cols[names[0]]
    base = first.base
    if (
        isinstance(base, np.ndarray)
        and base.ndim == 2
        and base.dtype == np.float64
        and base.flags.c_contiguous
        and base.shape == (first.shape[0], len(names))
    ):
        addr = base.__array_interface__["data"][0]
        if all(
            cols[c].base is base
            and cols[c].strides == (8 * len(names),)
            and cols[c].shape == first.shape
            and cols[c].__array_interface__["data"][0] == addr + 8 * j
            for j, c in enumerate(names)
        ):
            return base
    return np.column_stack([cols[c] for c in names])


#: Rows a value rule checks at once (bounds the temporaries of the checks to a few MB).
CHECK_ROWS = 1 << 16


def _first_row(n: int, mask_of: Callable[[int, int], NDArray[np.bool_]]) -> int | None:
    """The first row ``i < n`` where ``mask_of(lo, hi)`` (the rule on rows ``lo:hi``) holds,
    checked per block of :data:`CHECK_ROWS` rows."""
    for lo in range(0, n, CHECK_ROWS):
        mask = mask_of(lo, min(n, lo + CHECK_ROWS))
        if mask.any():
            return lo + int(np.argmax(mask))
    return None


def _show_time(t: float) -> str:
    if T_MIN_UNIX <= t < T_MAX_UNIX:
        return f"{unix_to_iso(t, 'microseconds')} ({t!r})"
    return repr(t)


def build(cols: dict[str, NDArray[np.float64]], mode: Mode, opts: Options, n: int) -> Telemetry:
    """Value checks (package docstring, step 3) and the Telemetry. Raises CellError. ``cols``
    is consumed: ``mtq`` is taken out of it once checked (its float64 copy freed early)."""
    with np.errstate(over="ignore", invalid="ignore"):
        found = _Findings()
        _cell_rules(found, cols, mode)
        t = cols["time"]
        found.add(
            3,
            n,
            lambda lo, hi: (t[lo:hi] < T_MIN_UNIX) | (t[lo:hi] >= T_MAX_UNIX),
            "time",
            lambda i: f"time {t[i]!r} is outside 1900-2199 (Unix seconds expected)",
        )
        b = stacked(cols, B_COLUMNS)
        _sensor_range_rule(found, b, opts)
        if n > 1:
            _increasing_rule(found, t)
        q = _quaternion_rule(found, cols, opts)
        found.raise_first()
        r = v = None
        if "x" in cols:
            r = stacked(cols, EPHEMERIS_COLUMNS[:3])
            v = stacked(cols, EPHEMERIS_COLUMNS[3:])
        mtq = (cols.pop("mtq") != 0) if "mtq" in cols else None
        release()
        return Telemetry(
            time_unix=t,
            b_nT=b,
            mode=mode.array(),
            quat_wxyz=q() if q is not None else None,
            r_km=r,
            v_km_s=v,
            mtq=mtq,
            temperature_C=cols.get("temperature"),
            hk={k: c for k, c in cols.items() if HK_NAME.fullmatch(k)},
            onboard_bias_nT=(stacked(cols, ONBOARD_COLUMNS) if "ob_x" in cols else None),
        )


def _sensor_range_rule(found: _Findings, b: NDArray[np.float64], opts: Options) -> None:
    """|B| within the sensor range (rule 4), per block of rows."""

    def norms(lo: int, hi: int) -> NDArray[np.float64]:
        return np.asarray(np.sqrt(np.einsum("ij,ij->i", b[lo:hi], b[lo:hi])), np.float64)

    found.add(
        4,
        len(b),
        lambda lo, hi: norms(lo, hi) > opts.sensor_range_nT,
        ",".join(B_COLUMNS),
        lambda i: (
            f"|B| = {norms(i, i + 1)[0]:.3f} nT exceeds the sensor range of "
            f"{opts.sensor_range_nT:g} nT"
        ),
    )


class _Findings:
    """The first failing row of each rule; :meth:`raise_first` raises the smallest row."""

    def __init__(self) -> None:
        self.found: list[tuple[int, int, str, Callable[[], str]]] = []

    def add(
        self,
        rule: int,
        n: int,
        mask_of: Callable[[int, int], NDArray[np.bool_]],
        column: str,
        msg: Callable[[int], str],
    ) -> None:
        """Rule ``rule`` over ``n`` rows: ``mask_of(lo, hi)`` flags the failing rows of
        ``lo:hi``; ``msg(i)`` is the message of the first failing row ``i``."""
        i = _first_row(n, mask_of)
        if i is not None:
            self.found.append((i, rule, column, lambda: msg(i)))

    def raise_first(self) -> None:
        if self.found:
            i, _, column, msg = min(self.found, key=lambda f: (f[0], f[1]))
            raise CellError(i, column, msg())


def _finite_mask(a: NDArray[np.float64]) -> Callable[[int, int], NDArray[np.bool_]]:
    return lambda lo, hi: ~np.isfinite(a[lo:hi])


def _nonfinite(a: NDArray[np.float64]) -> Callable[[int], str]:
    return lambda i: "NaN is not allowed" if np.isnan(a[i]) else "infinite value"


def _cell_rules(found: _Findings, cols: dict[str, NDArray[np.float64]], mode: Mode) -> None:
    """NaN/inf anywhere, ``mtq`` not 0/1, bad mode labels (rules 0-2)."""
    for name in (*ALL_COLUMNS, *sorted(k for k in cols if HK_NAME.fullmatch(k))):
        if name in cols:
            a = cols[name]
            found.add(0, len(a), _finite_mask(a), name, _nonfinite(a))
    if "mtq" in cols:
        m = cols["mtq"]
        found.add(
            1,
            len(m),
            lambda lo, hi: (m[lo:hi] != 0) & (m[lo:hi] != 1),
            "mtq",
            lambda i: f"mtq must be 0 or 1, got {m[i]:g}",
        )
    bad_labels = {}
    for code, lab in enumerate(mode.labels):
        if lab == "":
            bad_labels[code] = "empty mode label"
        elif lab != lab.strip():
            bad_labels[code] = f"mode label {show(lab)} has leading or trailing whitespace"
        elif len(lab) > MAX_MODE_LABEL:
            bad_labels[code] = f"mode label longer than {MAX_MODE_LABEL} characters"
    if bad_labels:
        codes, bad = mode.codes, list(bad_labels)
        found.add(
            2,
            len(codes),
            lambda lo, hi: np.isin(codes[lo:hi], bad),
            "mode",
            lambda i: bad_labels[int(codes[i])],
        )


def _increasing_rule(found: _Findings, t: NDArray[np.float64]) -> None:
    """Times strictly increasing (rule 5); a duplicate or an earlier time names the later row."""

    def nonincr(lo: int, hi: int) -> NDArray[np.bool_]:
        if lo == 0:
            return np.concatenate([[False], np.diff(t[:hi]) <= 0])
        return np.diff(t[lo - 1 : hi]) <= 0

    def time_msg(i: int) -> str:
        what = "duplicates" if t[i] == t[i - 1] else "is earlier than"
        return (
            f"time {_show_time(t[i])} {what} the previous row's {_show_time(t[i - 1])}: "
            "times must be strictly increasing"
        )

    found.add(5, len(t), nonincr, "time", time_msg)


def _quaternion_rule(
    found: _Findings, cols: dict[str, NDArray[np.float64]], opts: Options
) -> Callable[[], NDArray[np.float64]] | None:
    """Quaternion norm within the tolerance (rule 6); returns the normalisation to run once
    every rule has passed (None without quaternion columns)."""
    if "qw" not in cols:
        return None
    q = stacked(cols, QUATERNION_COLUMNS)
    qn = np.sqrt(np.einsum("ij,ij->i", q, q))
    found.add(
        6,
        len(qn),
        lambda lo, hi: np.abs(qn[lo:hi] - 1.0) > opts.quaternion_tolerance,
        ",".join(QUATERNION_COLUMNS),
        lambda i: (
            f"quaternion norm {qn[i]:.6g} differs from 1 by more than {opts.quaternion_tolerance:g}"
        ),
    )

    def normalised() -> NDArray[np.float64]:
        # leave rows whose norm is already 1 to rounding (4 ulp) bit-identical, so that
        # writing and parsing a unit quaternion again is exact
        off = np.abs(qn - 1.0) > 4 * np.finfo(np.float64).eps
        q[off] = q[off] / qn[off, None]
        return q

    return normalised


def first_cell_error(converters: Sequence[Callable[[], None]], threads: int = 1) -> None:
    """Run column converters (in up to ``threads`` threads, each converter on its own
    column); raise the row-major first CellError among them."""

    def attempt(j: int) -> tuple[int, int, CellError] | None:
        try:
            converters[j]()
        except CellError as e:
            return (e.index, j, e.with_traceback(None))  # frames hold columns
        return None

    if threads > 1 and len(converters) > 1:
        with ThreadPoolExecutor(threads, thread_name_prefix="magbias-columns") as pool:
            outcomes = list(pool.map(attempt, range(len(converters))))
    else:
        outcomes = [attempt(j) for j in range(len(converters))]
    errors = [e for e in outcomes if e is not None]
    if errors:
        raise min(errors, key=lambda e: (e[0], e[1]))[2]
