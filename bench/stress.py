"""Honesty under hard conditions: every method on simulated data that breaks one assumption.

    python bench/stress.py [--step 15]

Each case changes one thing of the default simulated day (685 km sun-synchronous orbit, 10 nT
noise, 25 nT ring current, 0.02 deg jitter, 1 % torquer samples): heavy noise, a magnetic
storm (100 nT ring current), short arcs (6 h, 3 h), 30 % gaps, 20 % torquer samples, an
eccentric orbit, 0.5 deg attitude jitter, 60 s cadence, a 350 km orbit, a bias drifting by
(100, -80, 50) nT/day over 48 h. Each runs on EP, SP and mixed schedules with orbit_geometry
(zero, igrf), twostep (bias only and full), attitude_ls (bias only and per mode). A valid axis
whose error exceeds 3 sigma + 30 nT is printed as DISHONEST; the last line counts them and the
valid axes (an estimator that declares nothing valid is honest but useless).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from calib_core import (
    EstimationConfig,
    SimulationSpec,
    estimate,
    iso_to_unix,
    schedule_for,
    simulate,
    true_bias_at,
)

CASES: list[tuple[str, dict[str, Any]]] = [
    ("noise 50 nT", {"noise_nT": 50.0}),
    ("storm 100 nT", {"external_nT": 100.0}),
    ("6 h arc", {"hours": 6.0}),
    ("3 h arc", {"hours": 3.0}),
    ("30 % gaps", {"gap_fraction": 0.3}),
    ("20 % torquer", {"mtq_fraction": 0.2}),
    ("e = 0.02", {"eccentricity": 0.02, "altitude_km": 700.0}),
    ("jitter 0.5 deg", {"jitter_deg": 0.5}),
    ("60 s cadence", {"step_s": 60.0}),
    ("350 km", {"altitude_km": 350.0, "inclination_deg": 97.0}),
    ("drift 48 h", {"drift_nT_per_day": (100.0, -80.0, 50.0), "hours": 48.0}),
]
RUNS: list[tuple[str, str, dict[str, Any]]] = [
    ("orbit_geometry", "zero", {"orbit_geometry": {"reference_mean": "zero"}}),
    ("orbit_geometry", "igrf", {"orbit_geometry": {"reference_mean": "igrf"}}),
    ("twostep", "bias", {}),
    ("twostep", "full", {"twostep": {"full": True}}),
    ("attitude_ls", "bias", {}),
    ("attitude_ls", "per-mode", {"per_mode": True}),
]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--step", type=float, default=15.0, help="sample step, s (default 15)")
    args = ap.parse_args()
    rng = np.random.default_rng(3)
    bad = total = valid = 0
    print(f"{'case':16s} {'modes':6s} {'method':15s} {'variant':8s} valid  error_nT / sigma_nT")
    for ci, (label, case) in enumerate(CASES):
        for modes in ("earth", "sun", "mixed"):
            kw: dict[str, Any] = {
                "start_unix": iso_to_unix("2027-05-01T00:00:00Z") + ci * 3 * 86400.0,
                "hours": 24.0,
                "step_s": args.step,
                "bias_nT": tuple(rng.uniform(-2000.0, 2000.0, 3)),
                "schedule": schedule_for(modes, 5.0, 3.0),
                "seed": ci,
            }
            kw.update(case)
            sim = simulate(SimulationSpec(**kw))
            for method, variant, est in RUNS:
                cfg = EstimationConfig.from_dict({"estimation": est})
                res = estimate(sim.telemetry, [sim.tle], cfg, method=method)
                err = res.bias_nT - true_bias_at(sim.truth, res.epoch_unix)
                ok = [
                    abs(err[k]) <= 3 * res.sigma_nT[k] + 30.0 for k in range(3) if res.valid_axes[k]
                ]
                total += 1
                bad += not all(ok)
                valid += int(np.count_nonzero(res.valid_axes))
                cells = " ".join(
                    f"{e:7.1f}/{s:<7.1f}" if v else f"{'-':>7s}/{'-':<7s}"
                    for e, s, v in zip(err, res.sigma_nT, res.valid_axes, strict=True)
                )
                print(
                    f"{label:16s} {modes:6s} {method:15s} {variant:8s} "
                    f"{''.join('x' if v else '.' for v in res.valid_axes)}    {cells}"
                    f"{'   <-- DISHONEST' if not all(ok) else ''}",
                    flush=True,
                )
    print(
        f"runs: {total}; valid axes: {valid} of {3 * total}; "
        f"dishonest (a valid axis beyond 3 sigma + 30 nT): {bad}"
    )


if __name__ == "__main__":
    main()
