"""The model of a CCSDS Orbit Ephemeris Message (OEM 2.0, CCSDS 502.0-B-2), evaluated in TEME.

An OEM holds segments, each a metadata block and a table of states (epoch, x, y, z in km,
vx, vy, vz in km/s, optionally accelerations). Accepted here: CENTER_NAME EARTH; REF_FRAME
EME2000, GCRF, TEME or ITRF (converted to TEME by :mod:`calib_core._oem_frames`, with erfa);
TIME_SYSTEM UTC, TAI, TT or GPS; INTERPOLATION LAGRANGE or HERMITE with its
INTERPOLATION_DEGREE (default Lagrange of degree 7, :mod:`calib_core._oem_interp`).
Covariance blocks are skipped. A segment serves the times within its USEABLE_START_TIME ..
USEABLE_STOP_TIME (else START_TIME .. STOP_TIME) that its states bracket; where segments
overlap, the later one in the file is used.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._arrays import BoolArray, FloatArray
from ._oem_frames import OEM_FRAMES, OEM_TIME_SYSTEMS, from_utc_unix, to_teme
from ._oem_interp import INTERPOLATIONS, interpolate, window_points

IntArray = NDArray[np.intp]

_EPOCH_RE = re.compile(
    r"^(\d{4})-(?:(\d{2})-(\d{2})|(\d{3}))T(\d{2}):(\d{2}):(\d{2}(?:\.\d*)?)Z?$", re.IGNORECASE
)
_UNIX0 = np.datetime64("1970-01-01T00:00:00", "ns")
_DEFAULT_INTERPOLATION = ("LAGRANGE", 7)


class OemError(ValueError):
    """A malformed or unsupported OEM; ``line`` (KVN, 1-based) and ``field`` say where."""

    def __init__(self, message: str, *, line: int | None = None, field: str | None = None):
        where = f"line {line}: " if line is not None else ""
        super().__init__(f"OEM {where}{message}")
        self.line = line
        self.field = field


@dataclass(frozen=True)
class OemSegment:
    """One segment: metadata and the states as given (frame and time system of the file,
    epochs as Unix seconds UTC)."""

    object_name: str
    object_id: str
    ref_frame: str
    time_system: str
    start_unix: float
    stop_unix: float
    t_unix: FloatArray
    r_km: FloatArray
    v_km_s: FloatArray
    center_name: str = "EARTH"
    useable_start_unix: float | None = None
    useable_stop_unix: float | None = None
    interpolation: str = _DEFAULT_INTERPOLATION[0]
    interpolation_degree: int = _DEFAULT_INTERPOLATION[1]
    a_km_s2: FloatArray | None = None

    @property
    def use_from_unix(self) -> float:
        u = self.useable_start_unix
        return max(self.start_unix if u is None else u, float(self.t_unix[0]))

    @property
    def use_to_unix(self) -> float:
        u = self.useable_stop_unix
        return min(self.stop_unix if u is None else u, float(self.t_unix[-1]))

    @cached_property
    def _teme(self) -> tuple[FloatArray, FloatArray]:
        return to_teme(self.ref_frame, self.t_unix, self.r_km, self.v_km_s)

    def covers(self, t_unix: FloatArray) -> BoolArray:
        return np.asarray((t_unix >= self.use_from_unix) & (t_unix <= self.use_to_unix))

    def state_teme(self, t_unix: FloatArray) -> tuple[FloatArray, FloatArray]:
        """TEME r (km), v (km/s) at times inside the segment (no coverage check)."""
        r, v = self._teme
        return interpolate(self.interpolation, self.interpolation_degree, self.t_unix, r, v, t_unix)


@dataclass(frozen=True)
class Oem:
    """An ephemeris message. ``source`` labels it in ``ephemeris_sources`` (e.g. ``oem:12``)."""

    segments: tuple[OemSegment, ...]
    originator: str = "magbias"
    creation_date: str = ""
    version: str = "2.0"
    source: str = "oem"
    comments: tuple[str, ...] = field(default=(), compare=False)

    @property
    def start_unix(self) -> float:
        return min(s.use_from_unix for s in self.segments)

    @property
    def end_unix(self) -> float:
        return max(s.use_to_unix for s in self.segments)

    @property
    def frame(self) -> str:
        """The reference frame, or the frames joined by ',' when segments differ."""
        frames = list(dict.fromkeys(s.ref_frame for s in self.segments))
        return ",".join(frames)

    def segment_index(self, t_unix: ArrayLike) -> IntArray:
        """(N,) the segment serving each time (the last covering one), −1 where none does."""
        t = np.atleast_1d(np.asarray(t_unix, dtype=np.float64))
        out = np.full(t.size, -1, dtype=np.intp)
        for i, seg in enumerate(self.segments):
            out[seg.covers(t)] = i
        return out

    def covers(self, t_unix: ArrayLike) -> BoolArray:
        return np.asarray(self.segment_index(t_unix) >= 0)

    def state_teme(self, t_unix: ArrayLike) -> tuple[FloatArray, FloatArray, BoolArray]:
        """TEME r (N, 3) km, v (N, 3) km/s and ``ok`` (N,) (False, NaN states: not covered)."""
        t = np.atleast_1d(np.asarray(t_unix, dtype=np.float64))
        seg = self.segment_index(t)
        r = np.full((t.size, 3), np.nan)
        v = np.full((t.size, 3), np.nan)
        for i in np.unique(seg[seg >= 0]):
            sel = seg == i
            r[sel], v[sel] = self.segments[int(i)].state_teme(t[sel])
        return r, v, np.asarray(seg >= 0)


# --------------------------------------------------------------------------- epochs


def _epoch_strings_to_unix(values: Sequence[str]) -> FloatArray:
    """Unix-like seconds of CCSDS epochs (calendar or day-of-year form) in their own scale;
    raises BadEpochError with the index of the first bad one."""
    iso: list[str] = []
    for i, raw in enumerate(values):
        m = _EPOCH_RE.match(raw.strip())
        if m is None:
            raise BadEpochError(i, raw)
        y, mo, d, doy, hh, mi, ss = m.groups()
        if doy is not None:
            day = np.datetime64(f"{y}-01-01") + np.timedelta64(int(doy) - 1, "D")
            if int(doy) < 1 or str(day)[:4] != y:
                raise BadEpochError(i, raw)
            iso.append(f"{day}T{hh}:{mi}:{ss}")
        else:
            iso.append(f"{y}-{mo}-{d}T{hh}:{mi}:{ss}")
    try:
        dt64 = np.array(iso, dtype="datetime64[ns]")
    except ValueError:
        for i, s in enumerate(iso):
            try:
                np.datetime64(s, "ns")
            except ValueError:
                raise BadEpochError(i, values[i]) from None
        raise
    out: FloatArray = (dt64 - _UNIX0).astype(np.int64) / 1e9
    return out


class BadEpochError(ValueError):
    def __init__(self, index: int, value: str) -> None:
        super().__init__(f"{value!r} is not a CCSDS epoch (YYYY-MM-DDThh:mm:ss[.f], YYYY-DDDT...)")
        self.index = index


def format_epoch(t_utc_unix: FloatArray, time_system: str) -> list[str]:
    """Epochs as ``YYYY-MM-DDThh:mm:ss.ffffff`` in ``time_system`` (microseconds)."""
    t = from_utc_unix(t_utc_unix, time_system)
    us = np.round(t * 1e6).astype(np.int64).astype("datetime64[us]")
    return [str(x) for x in us]


# --------------------------------------------------------------------------- checks


def metadata_problem(
    center_name: str, ref_frame: str, time_system: str, interpolation: str, degree: int
) -> tuple[str, str] | None:
    """(keyword, message) of the first unsupported metadata value, or None."""
    if center_name.upper() != "EARTH":
        return "CENTER_NAME", f"CENTER_NAME {center_name!r}: only EARTH is supported"
    if ref_frame not in OEM_FRAMES:
        return "REF_FRAME", f"REF_FRAME {ref_frame!r}: use one of {', '.join(OEM_FRAMES)}"
    if time_system not in OEM_TIME_SYSTEMS:
        systems = ", ".join(OEM_TIME_SYSTEMS)
        return "TIME_SYSTEM", f"TIME_SYSTEM {time_system!r}: use one of {systems}"
    if interpolation not in INTERPOLATIONS:
        return "INTERPOLATION", f"INTERPOLATION {interpolation!r}: use LAGRANGE or HERMITE"
    if not 1 <= degree <= 15:
        return "INTERPOLATION_DEGREE", f"INTERPOLATION_DEGREE {degree}: must lie in 1..15"
    return None


def _check_segment(seg: OemSegment, line: int | None) -> None:
    """The rules of a usable segment (metadata, enough finite states, times)."""
    problem = metadata_problem(
        seg.center_name,
        seg.ref_frame,
        seg.time_system,
        seg.interpolation,
        seg.interpolation_degree,
    )
    if problem is not None:
        raise OemError(problem[1], line=line, field=problem[0])
    n = seg.t_unix.size
    need = window_points(seg.interpolation, seg.interpolation_degree)
    if n < need:
        raise OemError(
            f"the segment has {n} states; {seg.interpolation} of degree "
            f"{seg.interpolation_degree} needs at least {need}",
            line=line,
            field="data",
        )
    if seg.stop_unix < seg.start_unix:
        raise OemError("STOP_TIME precedes START_TIME", line=line, field="STOP_TIME")
    if not (np.isfinite(seg.r_km).all() and np.isfinite(seg.v_km_s).all()):
        raise OemError("states must be finite numbers", line=line, field="data")


def _check_order(t: FloatArray, lines: Sequence[int | None]) -> None:
    bad = np.flatnonzero(np.diff(t) <= 0)
    if bad.size:
        raise OemError(
            "epochs must increase strictly within a segment",
            line=lines[int(bad[0]) + 1],
            field="EPOCH",
        )
