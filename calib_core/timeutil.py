"""Time conventions.

All times inside calib_core are float64 **Unix seconds, UTC** (POSIX: leap seconds are not
counted, so a day is always 86,400 s). UT1 is taken equal to UTC (|UT1 - UTC| < 0.9 s, i.e.
< 0.004 deg of Earth rotation), which is far below the accuracy the estimators need.
"""

from __future__ import annotations

import datetime as _dt
import math
import re

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._arrays import FloatArray
from .constants import DAYS_PER_JULIAN_CENTURY, JD_J2000, JD_UNIX_EPOCH, SECONDS_PER_DAY

_UNIX_EPOCH_NS = np.datetime64("1970-01-01T00:00:00", "ns")


def unix_to_jd(t_unix: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Split Julian date (UTC) of Unix times as (whole part ending in .5, fraction of day).

    The split keeps full precision for SGP4 (`sgp4_array(jd, fr)`).
    """
    t = np.asarray(t_unix, dtype=np.float64)
    days = np.floor(t / SECONDS_PER_DAY)
    jd = JD_UNIX_EPOCH + days
    fr = (t - days * SECONDS_PER_DAY) / SECONDS_PER_DAY
    return jd, fr


def julian_centuries_j2000(t_unix: ArrayLike) -> FloatArray:
    """Julian centuries since J2000.0 (UTC used for TT/UT1)."""
    jd, fr = unix_to_jd(t_unix)
    return ((jd - JD_J2000) + fr) / DAYS_PER_JULIAN_CENTURY


def decimal_year(t_unix: ArrayLike) -> FloatArray:
    """Decimal year (calendar-exact: fraction of the actual year length) of Unix times."""
    t = np.asarray(t_unix, dtype=np.float64)
    dt64 = (t * 1e9).astype("int64").astype("datetime64[ns]")
    year = dt64.astype("datetime64[Y]")
    start = year.astype("datetime64[ns]")
    end = (year + 1).astype("datetime64[ns]")
    frac = (dt64 - start).astype(np.float64) / (end - start).astype(np.float64)
    out: NDArray[np.float64] = year.astype(np.int64).astype(np.float64) + 1970.0 + frac
    return out


def iso_to_unix(text: str) -> float:
    """Parse one ISO 8601 UTC time (``2026-03-20T00:00:00.000Z``) to Unix seconds."""
    s = text.strip()
    if s.endswith(("Z", "z")):
        s = s[:-1] + "+00:00"
    d = _dt.datetime.fromisoformat(s)
    if d.tzinfo is None:
        d = d.replace(tzinfo=_dt.UTC)
    return d.timestamp()


#: The one accepted time range (Unix seconds): 1900-01-01T00:00:00Z <= t < 2200-01-01T00:00:00Z.
TIME_MIN_UNIX_S = -2_208_988_800.0
TIME_MAX_UNIX_S = 7_258_118_400.0
_NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?")


def parse_time(value: str | float) -> float:
    """A time given as ISO 8601 (UTC if no offset) or Unix seconds (a number, or a string
    holding one), as Unix seconds within [TIME_MIN_UNIX_S, TIME_MAX_UNIX_S).

    Raises ValueError saying why: empty, surrounding whitespace, neither form, not finite, or
    out of range. A bool is not a time.
    """
    if isinstance(value, bool) or not isinstance(value, (str, int, float)):
        raise ValueError(f"{value!r} is not a time (ISO 8601 or Unix seconds)")
    if isinstance(value, str):
        if value == "":
            raise ValueError("empty; give ISO 8601 or Unix seconds")
        if value != value.strip():
            raise ValueError(f"{value!r} has leading or trailing whitespace")
        if _NUMBER.fullmatch(value):
            t = float(value)
        else:
            try:
                t = iso_to_unix(value)
            except (ValueError, OverflowError):
                raise ValueError(f"{value!r} is neither ISO 8601 nor Unix seconds") from None
    else:
        try:
            t = float(value)
        except OverflowError:
            t = math.inf
    if not math.isfinite(t):
        raise ValueError(f"{value!r} is not finite")
    if not TIME_MIN_UNIX_S <= t < TIME_MAX_UNIX_S:
        raise ValueError(
            f"{value!r} is outside the accepted range [1900-01-01T00:00:00Z, 2200-01-01T00:00:00Z)"
        )
    return t


def unix_to_iso(t_unix: float, timespec: str = "milliseconds") -> str:
    """Format Unix seconds as ISO 8601 UTC with a ``Z`` suffix."""
    d = _dt.datetime.fromtimestamp(float(t_unix), tz=_dt.UTC)
    return d.isoformat(timespec=timespec).replace("+00:00", "Z")


def unix_to_iso_array(t_unix: ArrayLike) -> NDArray[np.str_]:
    """Vectorised ISO 8601 (millisecond, ``Z``) formatting of Unix seconds."""
    t = np.asarray(t_unix, dtype=np.float64)
    ms = np.round(t * 1000.0).astype("int64").astype("datetime64[ms]")
    return np.char.add(np.datetime_as_string(ms, unit="ms"), "Z")
