"""Time and peak memory of each estimator on one day of 10 Hz data (864,000 samples).

    python bench/estimate.py [--hours 24] [--rate 10] [--methods orbit_geometry,twostep,...]
                             [--reference-mean zero|igrf] [--full] [--per-mode]
                             [--model] [--poly-degree 0|1|2|3|auto] [--all-rounds K]
                             [--clock wall|cpu]

Each method runs on a fresh copy of the telemetry (geometry not shared), so the time includes
the ephemeris (SGP4 from the TLE), frames, Sun and IGRF-14. ``first_s`` is the first run on the
full day in the process (it pays for first touches of the large arrays and the IGRF thread
pool); ``repeat_s`` the best of the next two, as a worker process that has run a job before.
The peak memory is measured in a further run under ``tracemalloc`` (numpy reports its
buffers to it): the peak of Python and numpy allocations during the estimate, above what
the input telemetry already holds.
The companion estimators (twostep, attitude_ls) work on 5 s block means (0.2 Hz) and, for a
bias-only fit, also run the fit with D as a model check, so their time includes both fits.
``--model``: the full sensor model, simulated and estimated: a 40 nT/day drift, a temperature
term (5 nT/K over +-12 K) and a battery-current term (20 nT/A over +-2 A), D (~1 %) and a 0.3 s
time shift; estimated with regressors ``temperature`` and ``hk_battery_A``, ``full: true``,
``attitude_ls.time_shift: true`` and ``--poly-degree`` (default ``auto`` with ``--model``).
Targets: orbit_geometry <= 1 s and <= 500 MB; the companion estimators <= 3 s each (attitude_ls
with the full model included).

``--all-rounds K`` then times ``estimate_all`` (method ``all``: one shared geometry) side by
side with each single method, K rounds, and prints per round the ratio of ``all`` to the
slowest single method of that round, min / median / max. Target <= 1.5. ``all`` runs the
methods one after the other (the default, ``threads=1``); ``all_threads`` side by side in
threads (``threads=None``: the thread budget, ``calib_core.set_igrf_threads``); the two must
give identical results.

``--clock cpu`` times with the process's CPU time (all threads) instead of the wall clock: on a
shared machine the wall clock mostly measures the other processes.
"""

from __future__ import annotations

import argparse
import dataclasses
import gc
import sys
import time
import tracemalloc
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from calib_core import (
    EstimationConfig,
    SimulationSpec,
    estimate,
    estimate_all,
    iso_to_unix,
    schedule_for,
    simulate,
)

#: the simulated terms of ``--model``
_MODEL_SPEC: dict[str, object] = {
    "drift_nT_per_day": (40.0, -40.0, 40.0),
    "temperature_amplitude_K": 12.0,
    "temperature_coeff_nT_per_K": (5.0, -5.0, 5.0),
    "battery_current_amplitude_A": 2.0,
    "battery_coeff_nT_per_A": (20.0, -15.0, 10.0),
    "scale": ((0.01, 0.002, 0.0), (0.002, -0.005, 0.001), (0.0, 0.001, 0.008)),
    "time_shift_s": 0.3,
}


_clock = time.perf_counter


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--hours", type=float, default=24.0)
    ap.add_argument("--rate", type=float, default=10.0, help="sample rate, Hz")
    ap.add_argument("--methods", default="orbit_geometry,twostep,attitude_ls")
    ap.add_argument("--reference-mean", default="zero", choices=["zero", "igrf"])
    ap.add_argument("--full", action="store_true", help="twostep/attitude_ls: estimate D too")
    ap.add_argument("--per-mode", action="store_true", help="one bias per mode (mixed schedule)")
    ap.add_argument("--model", action="store_true", help="the full sensor model (see above)")
    ap.add_argument("--poly-degree", default=None, help="0-3 or auto (--model: auto)")
    ap.add_argument("--all-rounds", type=int, default=3, help="rounds of the 'all' comparison")
    ap.add_argument("--clock", default="wall", choices=["wall", "cpu"])
    args = ap.parse_args()
    global _clock
    _clock = time.process_time if args.clock == "cpu" else time.perf_counter
    model = _MODEL_SPEC if args.model else {}
    degree: object = args.poly_degree or ("auto" if args.model else 0)
    if degree != "auto":
        degree = int(str(degree))

    t0 = time.perf_counter()
    sim = simulate(
        SimulationSpec(
            start_unix=iso_to_unix("2026-03-20T00:00:00Z"),
            hours=args.hours,
            step_s=1.0 / args.rate,
            schedule=schedule_for("mixed" if args.per_mode else "earth"),
            **model,
        )
    )
    tm_full = sim.telemetry
    # as uploaded by most operators: no ephemeris columns (SGP4 from the TLE is part of the
    # cost), quaternions kept for attitude_ls
    tm = dataclasses.replace(tm_full, r_km=None, v_km_s=None)
    print(f"simulated {len(tm):,} samples in {time.perf_counter() - t0:.1f} s")
    cfg = EstimationConfig.from_dict(
        {
            "estimation": {
                "per_mode": args.per_mode,
                "poly_degree": degree,
                "regressors": ["temperature", "hk_battery_A"] if args.model else [],
                "orbit_geometry": {"reference_mean": args.reference_mean},
                "twostep": {"full": args.full or args.model},
                "attitude_ls": {"full": args.full or args.model, "time_shift": args.model},
            }
        }
    )
    print(
        f"{'method':16s} {'first_s':>8s} {'repeat_s':>9s} {'peak_MB':>8s}  "
        f"valid_axes          bias_nT"
    )
    for method in [m for m in args.methods.split(",") if m]:
        try:
            # warm-up on a small slice (imports, caches), then the timed runs
            estimate(tm.select(slice(0, 20_000)), [sim.tle], cfg, method=method)
        except Exception as exc:  # report and go on with the other methods
            print(f"{method:16s} failed: {exc}")
            continue
        times = []
        for _ in range(3):
            gc.collect()
            t1 = _clock()
            res = estimate(dataclasses.replace(tm), [sim.tle], cfg, method=method)
            times.append(_clock() - t1)
        gc.collect()
        tracemalloc.start()
        estimate(dataclasses.replace(tm), [sim.tle], cfg, method=method)
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        bias = np.array2string(res.bias_nT, precision=1, suppress_small=True)
        print(
            f"{method:16s} {times[0]:8.3f} {min(times[1:]):9.3f} {peak / 1e6:8.1f}  "
            f"{res.valid_axes.tolist()!s:19s} {bias}"
        )
        if args.model:
            ts = res.time_shift_s
            deg = res.poly.degree if res.poly is not None else None
            print(
                f"{'':16s} degree {deg}; K temperature "
                f"{(res.regressors or {}).get('temperature', {}).get('coefficients')}; "
                f"dt {None if ts is None else round(ts['value'], 3)}"
            )
    methods = [m for m in args.methods.split(",") if m]
    if args.all_rounds > 0:
        _compare_all(tm, sim.tle, cfg, methods, args.all_rounds)


def _compare_all(tm: Any, tle: Any, cfg: EstimationConfig, methods: list[str], k: int) -> None:
    """``estimate_all`` against the slowest single method, timed side by side per round: with
    its methods one after the other (the default) and side by side in threads (``threads=None``:
    one per core)."""
    ratios: dict[str, list[float]] = {"all": [], "all_threads": []}
    rounds: list[dict[str, float]] = []
    all_times: dict[str, list[float]] = {"all": [], "all_threads": []}
    same = True
    for i in range(k):
        single = {}
        for method in methods:
            gc.collect()
            t1 = _clock()
            estimate(dataclasses.replace(tm), [tle], cfg, method=method)
            single[method] = _clock() - t1
        slowest = max(single, key=lambda m: single[m])
        out = {}
        for name, threads in (("all", 1), ("all_threads", None)):
            gc.collect()
            t1 = _clock()
            out[name] = estimate_all(dataclasses.replace(tm), [tle], cfg, threads=threads)
            all_times[name].append(_clock() - t1)
            ratios[name].append(all_times[name][-1] / single[slowest])
        same &= out["all"].to_dict() == out["all_threads"].to_dict()
        rounds.append(single)
        each = ", ".join(f"{m} {s:.3f} s" for m, s in single.items())
        print(
            f"round {i + 1}: all {all_times['all'][-1]:.3f} s, all_threads "
            f"{all_times['all_threads'][-1]:.3f} s; {each}; all / {slowest} "
            f"{ratios['all'][-1]:.2f}, all_threads / {slowest} {ratios['all_threads'][-1]:.2f}"
        )
    for name, r in ratios.items():
        r.sort()
        print(
            f"RATIO {name} / slowest single method: min {r[0]:.2f} median "
            f"{r[len(r) // 2]:.2f} max {r[-1]:.2f} (target <= 1.5)"
        )
    print(f"all (threads=1) and all_threads (threads=None) results identical: {same}")
    series = [*((m, [r[m] for r in rounds]) for m in methods), *all_times.items()]
    for name, vals in series:
        v = sorted(vals)
        print(f"{name:16s} s min {v[0]:.3f} median {v[len(v) // 2]:.3f} max {v[-1]:.3f}")


if __name__ == "__main__":
    main()
