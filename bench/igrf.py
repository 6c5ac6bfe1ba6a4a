"""Throughput of the IGRF-14 synthesis (calib_core.igrf) next to ppigrf, and their difference.

    python bench/igrf.py [--repeat 3] [--ppigrf-max 10000]

For N = 10^4, 10^5, 10^6 random points (altitude 0-2000 km, whole sphere), each point with its
own time, the script times igrf_spherical (times in one day, 0.1 s apart, as telemetry is;
and times shuffled over 1990-2029), igrf_ecef and igrf_teme: best of --repeat runs, wall
clock, all three components. ppigrf.igrf_gc runs on the first min(N, --ppigrf-max) points with
one date (its fastest use: it evaluates every date at every point). The maximum difference is
taken on those common points, with ppigrf's date chosen so that both interpolate the
coefficients to the same epoch (ppigrf interpolates in elapsed time, calib_core in
calendar-exact decimal year). Threads: calib_core uses every core; the figure depends on what
else the machine runs (load average printed).
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
import sys
import time
import warnings
from collections.abc import Callable
from functools import partial
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from calib_core import igrf_ecef, igrf_spherical, igrf_teme, iso_to_unix


def _best(fn: Callable[[], object], repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def _row(n: int, rng: np.random.Generator, repeat: int, ppigrf_max: int) -> str:
    """One line of the table for N = n points."""
    import ppigrf

    t_day = iso_to_unix("2026-03-20T00:00:00Z")
    # ppigrf's instant with the same interpolation fraction as 2026-03-20 in decimal years
    frac = (2026.0 + 78.0 / 365.0 - 2025.0) / 5.0
    pp_date = dt.datetime(2025, 1, 1) + frac * (dt.datetime(2030, 1, 1) - dt.datetime(2025, 1, 1))
    r = 6371.2 + rng.uniform(0.0, 2000.0, n)
    colat = np.arccos(rng.uniform(-1.0, 1.0, n))
    lon = rng.uniform(-np.pi, np.pi, n)
    t_seq = t_day + 0.1 * np.arange(n)
    t_mix = rng.uniform(iso_to_unix("1990-01-01T00:00:00Z"), iso_to_unix("2030-01-01T00:00:00Z"), n)
    xyz = np.stack(
        [r * np.sin(colat) * np.cos(lon), r * np.sin(colat) * np.sin(lon), r * np.cos(colat)],
        axis=1,
    )
    rates = [
        n / _best(fn, repeat)
        for fn in (
            partial(igrf_spherical, r, colat, lon, t_seq),
            partial(igrf_spherical, r, colat, lon, t_mix),
            partial(igrf_ecef, xyz, t_seq),
            partial(igrf_teme, xyz, t_seq),
        )
    ]
    m = min(n, ppigrf_max)
    t0 = time.perf_counter()
    ref = ppigrf.igrf_gc(r[:m], np.degrees(colat[:m]), np.degrees(lon[:m]), pp_date)
    pp_rate = m / (time.perf_counter() - t0)
    ours = igrf_spherical(r[:m], colat[:m], lon[:m], t_day)
    diff = max(float(np.max(np.abs(a - b[0]))) for a, b in zip(ours, ref, strict=True))
    return (
        f"{n:>9} {rates[0]:>11.3g} {rates[1]:>12.3g} {rates[2]:>11.3g} {rates[3]:>11.3g}"
        f" {pp_rate:>11.3g} {m:>9} {diff:>14.2e}"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--ppigrf-max", type=int, default=10_000)
    args = ap.parse_args()
    warnings.filterwarnings("ignore", category=DeprecationWarning)
    rng = np.random.default_rng(1)
    igrf_ecef(np.array([7000.0, 0.0, 0.0]), iso_to_unix("2026-03-20T00:00:00Z"))  # warm-up
    print(f"cores {os.cpu_count()}, load average {os.getloadavg()[0]:.2f}")
    print(
        f"{'N':>9} {'spherical':>11} {'sph shuffled':>12} {'ecef':>11} {'teme':>11}"
        f" {'ppigrf':>11} {'ppigrf N':>9} {'max |diff| nT':>14}"
    )
    for n in (10**4, 10**5, 10**6):
        print(_row(n, rng, args.repeat, args.ppigrf_max), flush=True)
    print("points/s, wall clock, all three components")


if __name__ == "__main__":
    main()
