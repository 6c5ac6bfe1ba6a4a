"""Honesty sweep of the full sensor model: seeded runs mixing every term, checked against truth.

    python bench/model_sweep.py [--runs 100] [--seed 1] [--methods attitude_ls,twostep]

Each run draws (seeded) 1-3 days at 20 s of an EP, SP or mixed schedule with a linear and a
quadratic drift, a temperature coefficient (+-12 K orbital cycle), a battery-current
coefficient (+-2 A), a symmetric scale matrix D and a time-tag shift dt, with 10 % gaps, and
estimates with the full model: ``poly_degree: "auto"``, regressors ``temperature`` and
``hk_battery_A``, ``full: true`` and, for ``attitude_ls``, ``time_shift: true``
(``--methods orbit_geometry``: its defaults with the same regressors and ``"auto"``). Per valid
parameter it checks honesty, |error| <= 3 sigma + floor (docs/methods.md, "The full sensor
model": bias at the epoch, every K coefficient, dt), prints each run and the count of dishonest
runs per parameter, and the largest excess |error| - 3 sigma seen: the floor the sweep itself
needs (a floor is justified by this figure, not set by judgment).
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass, field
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

START = iso_to_unix("2026-03-20T00:00:00Z")
#: honesty floors per parameter (docs/methods.md): bias nT, K nT per unit, dt s
FLOORS = {"bias": 5.0, "K": 0.0, "dt": 0.0}
SCHEDULES = ("earth", "sun", "mixed")


@dataclass
class Draw:
    """One run's truth and configuration."""

    seed: int
    days: int
    schedule: str
    spec: SimulationSpec
    k_true: dict[str, np.ndarray]


@dataclass
class Summary:
    runs: int = 0
    checked: dict[str, int] = field(default_factory=lambda: {"bias": 0, "K": 0, "dt": 0})
    dishonest: dict[str, int] = field(default_factory=lambda: {"bias": 0, "K": 0, "dt": 0})
    #: largest |error| - 3 sigma per parameter (what a floor must cover)
    excess: dict[str, float] = field(
        default_factory=lambda: {"bias": -np.inf, "K": -np.inf, "dt": -np.inf}
    )
    lines: list[str] = field(default_factory=list)
    #: per run: days, method, number of valid bias axes, dt valid
    detail: list[dict[str, Any]] = field(default_factory=list)


def draw(seed: int, max_days: int = 3) -> Draw:
    """The seeded truth of one run (1 to ``max_days`` days)."""
    rng = np.random.default_rng(seed)
    days = int(rng.integers(1, 4))
    days = min(days, max_days)
    schedule = SCHEDULES[int(rng.integers(0, 3))]
    k_t = rng.uniform(-6.0, 6.0, 3)
    k_bat = rng.uniform(-25.0, 25.0, 3)
    diag = rng.uniform(-0.01, 0.01, 3)
    off = rng.uniform(-0.003, 0.003, 3)
    d = np.diag(diag)
    d[0, 1] = d[1, 0] = off[0]
    d[0, 2] = d[2, 0] = off[1]
    d[1, 2] = d[2, 1] = off[2]
    spec = SimulationSpec(
        start_unix=START,
        hours=24.0 * days,
        step_s=20.0,
        bias_nT=tuple(rng.uniform(-2000.0, 2000.0, 3)),
        drift_nT_per_day=tuple(rng.uniform(-40.0, 40.0, 3)),
        drift2_nT_per_day2=tuple(rng.uniform(-5.0, 5.0, 3)),
        temperature_amplitude_K=12.0,
        temperature_coeff_nT_per_K=tuple(k_t),
        battery_current_amplitude_A=2.0,
        battery_coeff_nT_per_A=tuple(k_bat),
        scale=d,
        time_shift_s=float(rng.uniform(-0.5, 0.5)),
        gap_fraction=0.1,
        schedule=schedule_for(schedule, ep_hours=6.0, sp_hours=6.0),
        seed=seed,
    )
    return Draw(seed, days, schedule, spec, {"temperature": k_t, "hk_battery_A": k_bat})


def config_for(method: str) -> EstimationConfig:
    own: dict[str, Any] = {} if method == "orbit_geometry" else {"full": True}
    if method == "attitude_ls":
        own["time_shift"] = True
    return EstimationConfig.from_dict(
        {
            "estimation": {
                "poly_degree": "auto",
                "regressors": ["temperature", "hk_battery_A"],
                method: own,
            }
        }
    )


def _check(s: Summary, what: str, err: np.ndarray, sigma: np.ndarray, floor: float) -> bool:
    """Count one parameter's valid entries; True if all are honest."""
    if err.size == 0:
        return True
    excess = np.abs(err) - 3.0 * sigma
    s.checked[what] += 1
    s.excess[what] = max(s.excess[what], float(np.max(excess)))
    return bool(np.all(excess <= floor))


def run_one(d: Draw, method: str, s: Summary, floors: dict[str, float]) -> None:
    """Simulate, estimate, check; appends the run's line to ``s``."""
    sim = simulate(d.spec)
    r = estimate(sim.telemetry, [sim.tle], config_for(method), method=method)
    regs = r.regressors or {}
    # the truth at the estimate's h_ref: the simulated terms are zero at T = 20 degC, I = 0 A
    at_ref = sum(
        (float(regs[n]["reference"]) - float(sim.truth["regressors"][n]["reference"])) * k
        for n, k in d.k_true.items()
    )
    err_b = r.bias_nT - (true_bias_at(sim.truth, r.epoch_unix) + at_ref)
    v = np.asarray(r.valid_axes, dtype=bool)
    bad = []
    if not _check(s, "bias", err_b[v], r.sigma_nT[v], floors["bias"]):
        bad.append("bias")
    k_err, k_sig = [], []
    for n, k in d.k_true.items():
        valid = np.asarray(regs[n]["valid"], dtype=bool)
        k_err.append((np.asarray(regs[n]["coefficients"]) - k)[valid])
        k_sig.append(np.asarray(regs[n]["sigma"])[valid])
    if not _check(s, "K", np.concatenate(k_err), np.concatenate(k_sig), floors["K"]):
        bad.append("K")
    ts = r.time_shift_s
    dt_err = np.zeros(0)
    if ts is not None and ts["valid"]:
        dt_err = np.array([ts["value"] - d.spec.time_shift_s])
        if not _check(s, "dt", dt_err, np.array([ts["sigma"]]), floors["dt"]):
            bad.append("dt")
    for what in bad:
        s.dishonest[what] += 1
    s.runs += 1
    s.detail.append(
        {
            "days": d.days,
            "method": method,
            "valid_axes": int(v.sum()),
            "dt_valid": bool(dt_err.size),
        }
    )
    degree = r.poly.degree if r.poly is not None else None
    s.lines.append(
        f"seed {d.seed:4d} {method:11s} {d.days}d {d.schedule:5s} deg {degree} "
        f"valid {''.join('xyz'[i] if v[i] else '-' for i in range(3))} "
        f"err {np.array2string(err_b, precision=1)} sig {np.array2string(r.sigma_nT, precision=1)} "
        f"dt {'-' if not dt_err.size else f'{dt_err[0]:+.3f}'} "
        + ("DISHONEST " + ",".join(bad) if bad else "ok")
    )


def sweep(
    runs: int,
    seed: int,
    methods: tuple[str, ...],
    floors: dict[str, float] | None = None,
    max_days: int = 3,
) -> Summary:
    s = Summary()
    fl = {**FLOORS, **(floors or {})}
    for k in range(runs):
        d = draw(seed + k, max_days)
        run_one(d, methods[k % len(methods)], s, fl)
    return s


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=100)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--methods", default="attitude_ls,twostep")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    s = sweep(args.runs, args.seed, tuple(args.methods.split(",")))
    for line in s.lines:
        print(line)
    print(f"{s.runs} runs in {time.perf_counter() - t0:.0f} s; floors {FLOORS}")
    for what in ("bias", "K", "dt"):
        print(
            f"{what}: {s.dishonest[what]} dishonest of {s.checked[what]} runs with a valid "
            f"{what}; largest |error| - 3 sigma {s.excess[what]:.4g}"
        )
    return 0 if not any(s.dishonest.values()) else 1


if __name__ == "__main__":
    raise SystemExit(main())
