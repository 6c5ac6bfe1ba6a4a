"""Shared simulated scenarios (cached per test session: each costs ~1 s to simulate)."""

from __future__ import annotations

from functools import cache
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from calib_core import (
    ScheduleBlock,
    Simulation,
    SimulationSpec,
    iso_to_unix,
    schedule_for,
    simulate,
)

START = iso_to_unix("2026-03-20T00:00:00Z")
BIAS = (1000.0, -800.0, 600.0)

#: the honesty rule of method.md §4 with the test-suite's documented model-error floor
HONESTY_FLOOR_NT = 30.0
#: the simulator's uniform ring-current field along the dipole axis (to the north geomagnetic
#: pole), nT: ``external_field_teme`` puts -external_nT (25 nT by default) along it
RING_CURRENT_NT = -25.0


#: a true mounting 1.05 deg away from the identity the spacecraft is configured with
MISALIGNED_MOUNT = Rotation.from_rotvec([0.5, -0.6, 0.7], degrees=True).as_matrix()


@cache
def gappy_drift_set(schedule: str) -> Simulation:
    """Three days at 20 s with 30 % of the samples missing and a 40 nT/day drift per axis,
    12 h blocks of ``schedule`` (the model's 35 nT acceptance case)."""
    return simulate(
        SimulationSpec(
            start_unix=START,
            hours=72.0,
            step_s=20.0,
            gap_fraction=0.3,
            drift_nT_per_day=(40.0, -40.0, 40.0),
            schedule=schedule_for(schedule, ep_hours=12.0, sp_hours=12.0),
            seed=3,
        )
    )


@cache
def scenario(name: str) -> Simulation:
    """Named scenarios: 685 km SSO, 10 nT noise, 25 nT external field, 0.02 deg jitter."""
    kw: dict[str, Any] = {"start_unix": START, "hours": 24.0, "step_s": 10.0, "bias_nT": BIAS}
    if name == "ep_day":
        kw["schedule"] = schedule_for("earth")
    elif name == "sp_day":
        kw["schedule"] = schedule_for("sun")
    elif name == "mixed_short":
        # EP and SP stretches of 50 min: shorter than one orbit (~98.6 min)
        kw["schedule"] = [ScheduleBlock("earth", 50 / 60), ScheduleBlock("sun", 50 / 60)]
    elif name == "mixed_long":
        kw["schedule"] = schedule_for("mixed", ep_hours=6.0, sp_hours=2.0)
    elif name == "ep_drift":
        kw["schedule"] = schedule_for("earth")
        kw["hours"] = 48.0
        kw["drift_nT_per_day"] = (60.0, -40.0, 30.0)
    elif name == "ep_mounted":
        kw["schedule"] = schedule_for("earth")
        c, s = np.cos(np.radians(30.0)), np.sin(np.radians(30.0))
        kw["mount"] = ((c, -s, 0.0), (s, c, 0.0), (0.0, 0.0, 1.0))
    elif name == "ep_per_mode":
        kw["schedule"] = schedule_for("mixed", ep_hours=12.0, sp_hours=12.0)
        kw["bias_by_mode_nT"] = {"sun": (1150.0, -650.0, 750.0)}
    elif name == "ep_scale":
        kw["schedule"] = schedule_for("earth")
        kw["scale"] = (0.01, -0.005, 0.008)
    elif name in ("ep_misaligned", "sp_misaligned"):
        # the magnetometer is mounted 1.05 deg off the nominal (identity) mounting it is
        # configured with: field-proportional errors of ~700 nT
        kw["schedule"] = schedule_for("earth" if name == "ep_misaligned" else "sun")
        kw["mount"] = MISALIGNED_MOUNT
    else:
        raise KeyError(name)
    return simulate(SimulationSpec(**kw))


def assert_honest(result: Any, truth_bias: np.ndarray, floor_nT: float = HONESTY_FLOOR_NT) -> None:
    """Every valid axis: |error| <= 3 sigma + floor (method.md §4)."""
    err = np.asarray(result.bias_nT) - truth_bias
    for i in range(3):
        if result.valid_axes[i]:
            assert abs(err[i]) <= 3 * result.sigma_nT[i] + floor_nT, (
                f"axis {'xyz'[i]}: error {err[i]:.1f} nT vs sigma {result.sigma_nT[i]:.1f} nT"
            )


#: the temperature coefficient of :func:`temperature_day`, nT per K per axis
TEMPERATURE_K_NT = (5.0, -5.0, 5.0)


def temperature_day(time_shift_s: float = 0.0) -> Simulation:
    """A day at 10 s with a temperature-driven bias: 5 nT/K (:data:`TEMPERATURE_K_NT`) over a
    +-12 K orbital cycle (the model's 15 nT / 10 % acceptance case), seed 7."""
    return simulate(
        SimulationSpec(
            start_unix=START,
            hours=24.0,
            step_s=10.0,
            temperature_amplitude_K=12.0,
            temperature_coeff_nT_per_K=TEMPERATURE_K_NT,
            time_shift_s=time_shift_s,
            seed=7,
        )
    )
