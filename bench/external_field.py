"""Accuracy of twostep and attitude_ls with and without the co-estimated ring-current field.

    python bench/external_field.py [--scenarios ep_day,sp_day,...] [--methods twostep,...]

Simulated scenarios (685 km SSO, 10 s cadence, bias (1000, -800, 600) nT, 10 nT noise, 25 nT
unmodelled external field: a uniform ring current of -25 nT along the dipole axis plus a 40 %
local-time part, 0.02 deg jitter, 1 % torquer samples). For each estimate: the error of each
axis against the truth (per mode with per_mode; for the drifting bias against the mean true
bias over the samples used, which a constant estimate estimates), the reported sigma, the
validity, the largest |error| / sigma over the valid axes, and q with its sigma.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from calib_core import (
    EstimateResult,
    EstimationConfig,
    ScheduleBlock,
    Simulation,
    SimulationSpec,
    estimate,
    iso_to_unix,
    schedule_for,
    simulate,
)

START = iso_to_unix("2026-03-20T00:00:00Z")
BIAS = (1000.0, -800.0, 600.0)

#: name -> (simulation keywords, estimation keywords, hours kept from the start or None)
SCENARIOS: dict[str, tuple[dict[str, Any], dict[str, Any], float | None]] = {
    "ep_day": ({"schedule": schedule_for("earth")}, {}, None),
    "sp_day": ({"schedule": schedule_for("sun")}, {}, None),
    "mixed_long": ({"schedule": schedule_for("mixed", 6.0, 2.0)}, {}, None),
    "mixed_short": (
        {"schedule": [ScheduleBlock("earth", 50 / 60), ScheduleBlock("sun", 50 / 60)]},
        {},
        None,
    ),
    "per_mode": (
        {
            "schedule": schedule_for("mixed", 12.0, 12.0),
            "bias_by_mode_nT": {"sun": (1150.0, -650.0, 750.0)},
        },
        {"per_mode": True},
        None,
    ),
    "scale_full": (
        {"schedule": schedule_for("earth"), "scale": (0.01, -0.005, 0.008)},
        {"full": True},
        None,
    ),
    "drift_48h": (
        {
            "schedule": schedule_for("earth"),
            "hours": 48.0,
            "drift_nT_per_day": (60.0, -40.0, 30.0),
        },
        {},
        None,
    ),
    "ep_10h": ({"schedule": schedule_for("earth")}, {}, 10.0),
    "sp_10h": ({"schedule": schedule_for("sun")}, {}, 10.0),
    "ep_10min": ({"schedule": schedule_for("earth")}, {}, 10.0 / 60.0),
}


def _simulate(name: str, cache: dict[str, Simulation]) -> Simulation:
    sim_kw = SCENARIOS[name][0]
    key = repr(sorted(sim_kw.items()))
    if key not in cache:
        kw: dict[str, Any] = {"start_unix": START, "hours": 24.0, "step_s": 10.0, "bias_nT": BIAS}
        kw.update(sim_kw)
        cache[key] = simulate(SimulationSpec(**kw))
    return cache[key]


def _rows(res: EstimateResult, sim: Simulation, n: int) -> list[tuple[str, Any, np.ndarray]]:
    """(label, estimate-like, truth) per reported bias."""
    tm = sim.telemetry.select(slice(0, n))
    bias = sim.bias_true_nT[:n]
    used = ~tm.mtq if tm.mtq is not None else np.ones(len(tm), dtype=bool)
    if res.per_mode:
        return [(m, mb, bias[used & (tm.mode == m)].mean(axis=0)) for m, mb in res.per_mode.items()]
    return [("", res, bias[used].mean(axis=0))]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--scenarios", default=",".join(SCENARIOS))
    ap.add_argument("--methods", default="twostep,attitude_ls")
    args = ap.parse_args()
    cache: dict[str, Simulation] = {}
    print(
        f"{'scenario':12s} {'method':11s} {'term':4s} {'mode':5s} "
        f"{'error x, y, z (nT)':>22s}  {'sigma x, y, z (nT)':>22s}  "
        "valid  max|e|/s  q +- sigma (nT)"
    )
    for name in [s for s in args.scenarios.split(",") if s]:
        sim = _simulate(name, cache)
        hours = SCENARIOS[name][2]
        n = len(sim.telemetry) if hours is None else round(hours * 360)
        tm = sim.telemetry.select(slice(0, n))
        for method in [m for m in args.methods.split(",") if m]:
            for term in ("none", "ring_current"):
                est = dict(SCENARIOS[name][1])
                per_mode = bool(est.pop("per_mode", False))
                est["external_field"] = term
                cfg = EstimationConfig.from_dict(
                    {
                        "mount": sim.truth["mount"],
                        "estimation": {"per_mode": per_mode, method: est},
                    }
                )
                res = estimate(tm, [sim.tle], cfg, method)
                q = res.diagnostics.get("external_field_nT")
                q_txt = f"{q['q']:7.1f} +- {q['sigma']:5.1f}" if q else "-"
                for label, mb, truth in _rows(res, sim, n):
                    err = np.asarray(mb.bias_nT) - truth
                    sig = np.asarray(mb.sigma_nT)
                    valid = np.asarray(mb.valid_axes)
                    ratio = np.abs(err) / sig
                    worst = f"{np.max(ratio[valid]):8.2f}" if valid.any() else "       -"
                    e = ", ".join(f"{v:6.1f}" for v in err)
                    s = ", ".join(f"{v:6.1f}" for v in sig)
                    flags = "".join("y" if v else "n" for v in valid)
                    short = "ring" if term == "ring_current" else "none"
                    print(
                        f"{name:12s} {method:11s} {short:4s} {label[:5]:5s} {e:>22s}  {s:>22s}  "
                        f"{flags:5s} {worst}  {q_txt}"
                    )


if __name__ == "__main__":
    main()
