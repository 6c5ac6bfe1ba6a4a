"""Honesty sweep: every method on many simulated orbits and schedules, checked against truth.

    python bench/sweep.py [--hours 24] [--step 15]

For 8 orbits (400-1200 km, inclinations 5-98 deg, several local times) x EP / SP / mixed
schedules x two sensors (ideal; and one with scale errors of up to 0.6 % and mounted ~1 deg
off the mounting it is configured with), runs orbit_geometry (reference_mean zero and igrf),
twostep and attitude_ls and prints, per run, the valid axes, the true error and the reported
sigma. A valid axis whose error exceeds 3 sigma + 30 nT (method.md §4 with the documented
model-error floor) is marked DISHONEST; the last line counts them.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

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

ORBITS = [
    {"altitude_km": 400, "inclination_deg": 51.6},
    {"altitude_km": 550, "inclination_deg": 53.0},
    {"altitude_km": 800, "inclination_deg": None},
    {"altitude_km": 500, "inclination_deg": 28.5},
    {"altitude_km": 600, "inclination_deg": 97.8, "ltan_hours": 6.0},
    {"altitude_km": 700, "inclination_deg": None, "ltan_hours": 13.5},
    {"altitude_km": 500, "inclination_deg": 5.0},
    {"altitude_km": 1200, "inclination_deg": 70.0},
]
RUNS = [
    ("orbit_geometry", "zero"),
    ("orbit_geometry", "igrf"),
    ("twostep", "-"),
    ("attitude_ls", "-"),
]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--hours", type=float, default=24.0)
    ap.add_argument("--step", type=float, default=15.0, help="sample step, s")
    args = ap.parse_args()
    rng = np.random.default_rng(5)
    bad = total = 0
    print(
        f"{'alt_km':>6s} {'inc':>5s} {'modes':6s} {'sensor':6s} {'method':15s} {'ref':4s} "
        "valid  error_nT / sigma_nT"
    )
    for i, orbit in enumerate(ORBITS):
        for modes, sensor in [(m, s) for m in ("earth", "sun", "mixed") for s in ("ideal", "real")]:
            bias = tuple(rng.uniform(-2000.0, 2000.0, 3))
            extra: dict[str, object] = {}
            if sensor == "real":
                extra["scale"] = tuple(rng.uniform(-0.006, 0.006, 3))
                # mounted ~1 deg off the identity mounting the estimators are configured with
                extra["mount"] = Rotation.from_rotvec(
                    rng.normal(0.0, 0.6, 3), degrees=True
                ).as_matrix()
            sim = simulate(
                SimulationSpec(
                    start_unix=iso_to_unix("2026-06-01T00:00:00Z") + i * 7 * 86400.0,
                    hours=args.hours,
                    step_s=args.step,
                    bias_nT=bias,
                    schedule=schedule_for(modes, 5.0, 3.0),
                    seed=i,
                    **orbit,  # type: ignore[arg-type]
                    **extra,  # type: ignore[arg-type]
                )
            )
            for method, ref in RUNS:
                og = {"reference_mean": ref} if ref != "-" else {}
                cfg = EstimationConfig.from_dict({"estimation": {"orbit_geometry": og}})
                res = estimate(sim.telemetry, [sim.tle], cfg, method=method)
                err = res.bias_nT - true_bias_at(sim.truth, res.epoch_unix)
                honest = all(
                    abs(err[k]) <= 3 * res.sigma_nT[k] + 30.0 for k in range(3) if res.valid_axes[k]
                )
                total += 1
                bad += not honest
                cells = " ".join(
                    f"{e:7.1f}/{s:<7.1f}" if v else f"{'-':>7s}/{'-':<7s}"
                    for e, s, v in zip(err, res.sigma_nT, res.valid_axes, strict=True)
                )
                inc = orbit["inclination_deg"] or "SSO"
                print(
                    f"{orbit['altitude_km']:6.0f} {inc!s:>5s} {modes:6s} {sensor:6s} "
                    f"{method:15s} {ref:4s} "
                    f"{''.join('x' if v else '.' for v in res.valid_axes)}    {cells}"
                    f"{'   <-- DISHONEST' if not honest else ''}"
                )
    print(f"runs: {total}; dishonest (a valid axis beyond 3 sigma + 30 nT): {bad}")


if __name__ == "__main__":
    main()
