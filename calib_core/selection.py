"""Quiet-time selection: drop magnetically disturbed samples before any estimation.

Rules (``estimation.selection``; each is off while its threshold is null):

- ``kp_max``: keep samples whose Kp is <= kp_max. Kp is a 3-hourly index: the value stamped t
  holds on [t, t + 3 h).
- ``dst_abs_max_nT``: keep samples with |Dst| <= the threshold. Dst is hourly: the value stamped
  t (start of the hour) holds on [t, t + 1 h).
- ``ddst_dt_max_nT_per_h``: keep samples with |dDst/dt| <= the threshold, where dDst/dt of an
  hour is its Dst minus that of the previous hour (nT/h); defined only where both hours exist.
- ``exclude_abs_mlat_above_deg``: drop samples whose |dipole latitude| exceeds the threshold.
  Dipole latitude: the geocentric angle between the position and the IGRF-14 dipole equator
  (axis from the degree-1 Gauss coefficients, :func:`calib_core.igrf.dipole_axis_ecef`), not
  quasi-dipole (QD/AACGM) latitude.

A sample that an index does not cover (no value stamped for its interval), or whose position is
unknown for the latitude rule, is kept by that rule and the rule is reported as not applied
there: ``applied`` is false and ``not_applied`` lists the spans. Nothing is silently dropped or
silently kept. ``samples_removed`` counts the samples each rule removes on its own (a sample
removed by two rules counts in both).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from ._arrays import BoolArray, FloatArray
from .config import SelectionConfig
from .frames import ecef_to_teme
from .igrf import dipole_axis_ecef
from .timeutil import unix_to_iso

#: the interval each index value holds for (s), from its time stamp on
INDEX_STEP_S: dict[str, float] = {"kp": 3 * 3600.0, "dst": 3600.0}
INDEX_KINDS: tuple[str, ...] = tuple(INDEX_STEP_S)
#: admissible index values (Kp 0-9 in thirds; Dst in nT, beyond any recorded storm)
INDEX_RANGE: dict[str, tuple[float, float]] = {"kp": (0.0, 9.0), "dst": (-2000.0, 500.0)}
#: at most this many spans are listed per rule and kind (the count says how many there were)
MAX_SPANS = 200
#: removed samples further apart than this (s) start a new listed span
SPAN_GAP_S = 600.0
LATITUDE_KIND = "dipole (IGRF-14 degree-1 axis, geocentric)"


@dataclass(frozen=True)
class IndexSeries:
    """One geomagnetic index: values stamped at the start of the interval they hold for."""

    kind: str
    time_unix: FloatArray
    value: FloatArray

    @staticmethod
    def of(kind: str, time_unix: ArrayLike, value: ArrayLike) -> IndexSeries:
        """Build a series (sorted by time; duplicate stamps keep the last value)."""
        if kind not in INDEX_STEP_S:
            raise ValueError(f"index kind must be one of {list(INDEX_KINDS)}, got {kind!r}")
        t = np.asarray(time_unix, dtype=np.float64).reshape(-1)
        v = np.asarray(value, dtype=np.float64).reshape(-1)
        if t.shape != v.shape:
            raise ValueError("index times and values differ in length")
        order = np.argsort(t, kind="stable")
        t, v = t[order], v[order]
        last = np.ones(t.size, dtype=bool)
        last[:-1] = t[1:] != t[:-1]
        return IndexSeries(kind=kind, time_unix=t[last], value=v[last])

    @property
    def step_s(self) -> float:
        return INDEX_STEP_S[self.kind]

    def at(self, t_unix: FloatArray) -> tuple[FloatArray, BoolArray]:
        """The value holding at each time (NaN where uncovered) and the covered mask."""
        return _step_lookup(self.time_unix, self.value, self.step_s, t_unix)

    def rate_per_h_at(self, t_unix: FloatArray) -> tuple[FloatArray, BoolArray]:
        """dDst/dt (per hour) holding at each time: the hour's value minus the previous hour's."""
        prev_ok = np.zeros(self.time_unix.size, dtype=bool)
        prev_ok[1:] = np.abs(np.diff(self.time_unix) - self.step_s) < 1e-6
        rate = np.full(self.time_unix.size, np.nan)
        rate[1:] = np.diff(self.value) * (3600.0 / self.step_s)
        rate[~prev_ok] = np.nan
        vals, covered = _step_lookup(self.time_unix, rate, self.step_s, t_unix)
        covered &= np.isfinite(vals)
        return vals, covered


@dataclass(frozen=True)
class GeomagneticIndices:
    """The index series available to an estimate (either may be absent)."""

    kp: IndexSeries | None = None
    dst: IndexSeries | None = None


@dataclass(frozen=True)
class Selection:
    """The keep-mask (N,) and the report ``{rule: {samples_removed, applied, ...}}``."""

    keep: BoolArray
    report: dict[str, Any] | None


def _step_lookup(
    times: FloatArray, values: FloatArray, step_s: float, t_unix: FloatArray
) -> tuple[FloatArray, BoolArray]:
    out = np.full(t_unix.shape, np.nan)
    if times.size == 0:
        return out, np.zeros(t_unix.shape, dtype=bool)
    i = np.searchsorted(times, t_unix, side="right") - 1
    ic = np.clip(i, 0, None)
    covered = (i >= 0) & (t_unix < times[ic] + step_s) & np.isfinite(values[ic])
    out[covered] = values[ic[covered]]
    return out, np.asarray(covered, dtype=bool)


def dipole_latitude_deg(r_teme_km: FloatArray, t_unix: FloatArray) -> FloatArray:
    """Geocentric dipole (geomagnetic) latitude (deg) of TEME positions at times t."""
    axis_teme = ecef_to_teme(dipole_axis_ecef(t_unix).reshape(-1, 3), t_unix)
    r = np.asarray(r_teme_km, dtype=np.float64)
    sin_lat = np.einsum("ij,ij->i", r, axis_teme) / np.linalg.norm(r, axis=1)
    return np.asarray(np.degrees(np.arcsin(np.clip(sin_lat, -1.0, 1.0))), dtype=np.float64)


def spans(t_unix: FloatArray, mask: BoolArray, gap_s: float = SPAN_GAP_S) -> dict[str, Any]:
    """The runs of ``mask`` samples (time-sorted ``t_unix``): a new span starts after a
    masked-out sample or a gap > ``gap_s``. ``{"count", "spans": [{from, to, samples}]}``
    (at most ``MAX_SPANS`` listed)."""
    idx = np.flatnonzero(mask)
    if idx.size == 0:
        return {"count": 0, "spans": []}
    brk = (np.diff(idx) > 1) | (np.diff(t_unix[idx]) > gap_s)
    starts = np.concatenate([[0], np.flatnonzero(brk) + 1])
    ends = np.concatenate([starts[1:], [idx.size]])
    listed = [
        {
            "from": unix_to_iso(float(t_unix[idx[a]])),
            "to": unix_to_iso(float(t_unix[idx[b - 1]])),
            "samples": int(b - a),
        }
        for a, b in zip(starts[:MAX_SPANS], ends[:MAX_SPANS], strict=True)
    ]
    return {"count": int(starts.size), "spans": listed}


def _rule_report(
    t_unix: FloatArray, removed: BoolArray, covered: BoolArray, threshold: float, **extra: Any
) -> dict[str, Any]:
    uncovered = ~covered
    gaps = spans(t_unix, uncovered)
    removed_spans = spans(t_unix, removed)
    return {
        "samples_removed": int(np.count_nonzero(removed)),
        "applied": not bool(np.any(uncovered)),
        "threshold": float(threshold),
        "samples_not_covered": int(np.count_nonzero(uncovered)),
        "not_applied": gaps["spans"],
        "removed_spans": removed_spans["spans"],
        "removed_span_count": removed_spans["count"],
        **extra,
    }


def select_quiet(
    t_unix: ArrayLike,
    r_teme_km: ArrayLike | None,
    config: SelectionConfig,
    indices: GeomagneticIndices | None = None,
    position_ok: ArrayLike | None = None,
) -> Selection:
    """Apply the configured rules to samples at times ``t_unix`` (time-sorted Unix s) and TEME
    positions ``r_teme_km`` (N, 3; needed only for the latitude rule, NaN rows = unknown).

    Returns the keep-mask (True: quiet by every applied rule) and the report; the report is None
    when no rule is configured.
    """
    t = np.asarray(t_unix, dtype=np.float64).reshape(-1)
    keep = np.ones(t.size, dtype=bool)
    if not config.active:
        return Selection(keep=keep, report=None)
    idx = indices or GeomagneticIndices()
    report: dict[str, Any] = {}
    none = np.zeros(t.size, dtype=bool)

    def rule(name: str, covered: BoolArray, bad: BoolArray, thr: float, **extra: Any) -> None:
        removed = covered & bad
        keep[removed] = False
        report[name] = _rule_report(t, removed, covered, thr, **extra)

    if config.kp_max is not None:
        v, cov = idx.kp.at(t) if idx.kp is not None else (np.full(t.size, np.nan), none)
        rule("kp_max", cov, v > config.kp_max + 1e-9, config.kp_max, index="kp")
    if config.dst_abs_max_nT is not None:
        v, cov = idx.dst.at(t) if idx.dst is not None else (np.full(t.size, np.nan), none)
        rule(
            "dst_abs_max_nT",
            cov,
            np.abs(v) > config.dst_abs_max_nT,
            config.dst_abs_max_nT,
            index="dst",
        )
    if config.ddst_dt_max_nT_per_h is not None:
        v, cov = (
            idx.dst.rate_per_h_at(t) if idx.dst is not None else (np.full(t.size, np.nan), none)
        )
        rule(
            "ddst_dt_max_nT_per_h",
            cov,
            np.abs(v) > config.ddst_dt_max_nT_per_h,
            config.ddst_dt_max_nT_per_h,
            index="dst",
            definition="Dst of the hour minus Dst of the previous hour",
        )
    if config.exclude_abs_mlat_above_deg is not None:
        lat, cov = _latitudes(t, r_teme_km, position_ok)
        rule(
            "exclude_abs_mlat_above_deg",
            cov,
            np.abs(lat) > config.exclude_abs_mlat_above_deg,
            config.exclude_abs_mlat_above_deg,
            latitude=LATITUDE_KIND,
        )
    return Selection(keep=keep, report=report)


def _latitudes(
    t: FloatArray, r_teme_km: ArrayLike | None, position_ok: ArrayLike | None
) -> tuple[FloatArray, BoolArray]:
    lat = np.full(t.size, np.nan)
    if r_teme_km is None:
        return lat, np.zeros(t.size, dtype=bool)
    r = np.asarray(r_teme_km, dtype=np.float64).reshape(-1, 3)
    ok = np.isfinite(r).all(axis=1) & (np.linalg.norm(np.nan_to_num(r), axis=1) > 0)
    if position_ok is not None:
        ok &= np.asarray(position_ok, dtype=bool)
    if np.any(ok):
        lat[ok] = dipole_latitude_deg(r[ok], t[ok])
    return lat, np.asarray(ok, dtype=bool)
