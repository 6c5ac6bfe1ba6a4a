"""Timing of calib_core.ephemeris.propagate against raw SGP4 for one day at 10 Hz.

Run: .venv/bin/python bench/bench_ephemeris.py
Prints the first-call and best-of-N wall times (s) of ``Satrec.sgp4_array`` and of
``propagate`` for 864,000 samples, and the largest interpolation error over that day.
"""

from __future__ import annotations

import time

import numpy as np

from calib_core import iso_to_unix, make_tle, propagate, sun_synchronous_inclination_deg
from calib_core.sun import sun_unit_teme
from calib_core.timeutil import unix_to_jd

REPEATS = 7


def timed(fn, *args):  # type: ignore[no-untyped-def]
    times = []
    out = None
    for _ in range(REPEATS):
        start = time.perf_counter()
        out = fn(*args)
        times.append(time.perf_counter() - start)
    return out, times


def main() -> None:
    epoch = iso_to_unix("2026-03-20T00:00:00Z")
    tle = make_tle(
        epoch_unix=epoch,
        altitude_km=685.0,
        inclination_deg=sun_synchronous_inclination_deg(685.0),
        raan_deg=100.0,
    )
    t = epoch + np.arange(864_000) * 0.1
    jd, fr = unix_to_jd(t)
    (_, r0, v0), raw = timed(tle.satrec.sgp4_array, jd, fr)
    (r, v, ok), ours = timed(propagate, [tle], t)
    _, sun = timed(sun_unit_teme, t)
    print(f"samples: {t.size} (1 day at 10 Hz, 685 km SSO)")
    print(f"sgp4_array:    first {raw[0]:.3f} s, best {min(raw):.3f} s")
    print(f"propagate:     first {ours[0]:.3f} s, best {min(ours):.3f} s")
    print(f"sun_unit_teme: first {sun[0]:.3f} s, best {min(sun):.3f} s")
    dr_m = np.max(np.linalg.norm(r - r0, axis=1)) * 1e3
    dv_mm_s = np.max(np.linalg.norm(v - v0, axis=1)) * 1e6
    print(f"interpolation error: {dr_m:.4f} m, {dv_mm_s:.5f} mm/s; all ok: {bool(ok.all())}")


if __name__ == "__main__":
    main()
