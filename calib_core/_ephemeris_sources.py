"""Where each sample's position comes from, in order of preference:

1. the pass's own ``x, y, z, vx, vy, vz`` columns (TEME), where all six are finite;
2. else an OEM covering the sample (the first of the given OEMs that does: the service passes
   them newest upload first), interpolated as the OEM declares;
3. else SGP4 from the TLE/OMM element set nearest in epoch.

A sample none of them serves has no ephemeris (``ok`` False, NaN states).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from ._arrays import BoolArray, FloatArray
from ._oem_model import Oem
from .ephemeris import nearest_element_set, propagate
from .telemetry import Telemetry
from .timeutil import unix_to_iso
from .tle import Tle

IntArray = NDArray[np.intp]

TELEMETRY_SOURCE = "telemetry"


def ephemeris_states(
    tm: Telemetry, tles: Sequence[Tle], oems: Sequence[Oem]
) -> tuple[FloatArray, FloatArray, BoolArray, IntArray, list[str]]:
    """TEME r (N, 3) km, v (N, 3) km/s, ok (N,), and per sample the index of its source in
    the returned labels (−1: none)."""
    t = tm.time_unix
    n = t.size
    r = np.full((n, 3), np.nan)
    v = np.full((n, 3), np.nan)
    src = np.full(n, -1, dtype=np.intp)
    labels: list[str] = [TELEMETRY_SOURCE]
    if tm.r_km is not None and tm.v_km_s is not None:
        has = np.isfinite(tm.r_km).all(axis=1) & np.isfinite(tm.v_km_s).all(axis=1)
        r[has], v[has] = tm.r_km[has], tm.v_km_s[has]
        src[has] = 0
    for oem in oems:
        todo = np.flatnonzero(src < 0)
        if todo.size == 0:
            break
        ro, vo, ok = oem.state_teme(t[todo])
        got = todo[ok]
        r[got], v[got] = ro[ok], vo[ok]
        src[got] = len(labels)
        labels.append(oem.source)
    todo = np.flatnonzero(src < 0)
    if todo.size and tles:
        rt, vt, ok = propagate(tles, t[todo])
        which = nearest_element_set(tles, t[todo])
        base = len(labels)
        labels.extend(e.label for e in tles)
        if todo.size == n and bool(np.all(ok)):  # every sample from the TLEs: no scatter
            r, v = np.asarray(rt, dtype=np.float64), np.asarray(vt, dtype=np.float64)
            src = base + np.asarray(which, dtype=np.intp)
        else:
            got = todo[ok]
            r[got], v[got] = rt[ok], vt[ok]
            src[got] = base + which[ok]
    return r, v, np.asarray(src >= 0), src, labels


def source_spans(t_unix: FloatArray, src: IntArray, labels: Sequence[str]) -> list[dict[str, str]]:
    """``[{from, to, source}]``: runs of consecutive samples served by one source (first and
    last sample times, ISO UTC); samples without an ephemeris are left out."""
    keep = np.flatnonzero(src >= 0)
    if keep.size == 0:
        return []
    s = src[keep]
    cuts = np.flatnonzero(np.diff(s)) + 1
    starts = np.r_[0, cuts]
    ends = np.r_[cuts, s.size] - 1
    return [
        {
            "from": unix_to_iso(float(t_unix[keep[a]])),
            "to": unix_to_iso(float(t_unix[keep[b]])),
            "source": labels[int(s[a])],
        }
        for a, b in zip(starts, ends, strict=True)
    ]
