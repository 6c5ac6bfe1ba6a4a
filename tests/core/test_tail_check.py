"""The latest-data check of the companion estimators: a bias step late in the data.

A day of 10 s samples at 502 km, 86.6 deg, earth pointing, whose bias steps by 300 nT at 88 %
of the day (a reset, a heater switched on): the split halves both lie mostly before the step,
the robust fits take the samples after it for outliers, and without the check both estimators
reported the bias before the step with sigma 10 nT, 29 sigma from the bias at the epoch. The
latest eighth and sixteenth, estimated alone, show the step; the difference goes into sigma.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from calib_core import (
    EstimationConfig,
    Simulation,
    SimulationSpec,
    Telemetry,
    estimate,
    schedule_for,
    simulate,
)
from calib_core._drift import TAIL_FRACTIONS
from tests.helpers.sim_cases import assert_honest

BIAS_BEFORE = np.array([-59.2, 1922.9, 1846.6])
STEP = np.array([-291.6, -27.0, -65.2])


def _spec(bias: np.ndarray) -> SimulationSpec:
    return SimulationSpec(
        start_unix=1779148800.0,  # 2026-05-19
        hours=24.0,
        step_s=10.0,
        schedule=schedule_for("earth"),
        bias_nT=tuple(bias),
        altitude_km=502.14,
        inclination_deg=86.6,
        seed=79,
    )


def _stepped(at: float) -> tuple[Telemetry, Simulation]:
    """The day with the bias before the step up to fraction ``at`` of the samples and after
    it from there (the same orbit, attitude and noise: only the bias differs)."""
    before, after = simulate(_spec(BIAS_BEFORE)), simulate(_spec(BIAS_BEFORE + STEP))
    n = len(before.telemetry)
    late = np.arange(n) >= int(at * n)
    changed = {}
    for f in dataclasses.fields(before.telemetry):
        a, b = getattr(before.telemetry, f.name), getattr(after.telemetry, f.name)
        if isinstance(a, np.ndarray) and a.shape[:1] == (n,) and not np.array_equal(a, b):
            changed[f.name] = np.where(late.reshape((n,) + (1,) * (a.ndim - 1)), b, a)
    assert set(changed) == {"b_nT"}  # the bias is all that differs
    return dataclasses.replace(before.telemetry, **changed), before


@pytest.mark.parametrize("method", ["twostep", "attitude_ls"])
def test_a_late_bias_step_is_not_reported_as_the_bias_before_it(method: str) -> None:
    tm, sim = _stepped(0.88)
    t_step = float(tm.time_unix[int(0.88 * len(tm))])
    res = estimate(tm, [sim.tle], EstimationConfig.from_dict({}), method)
    check = res.diagnostics["tail_check"]
    assert check["checked"] and len(check["stretches"]) == len(TAIL_FRACTIONS)
    # the fit itself lands on the bias before the step (the robust fit takes the samples after
    # it for outliers: its epoch, the last sample it used, may come before the step) ...
    assert np.abs(res.bias_nT - BIAS_BEFORE).max() < 60.0
    # ... and its sigma now carries the step, so it is honest both for its own epoch and as
    # the bias that corrects the newest data; x (290 nT) is over max_sigma_nT: not valid
    assert max(check["added_to_sigma_nT"]) > 200.0
    at_epoch = BIAS_BEFORE if res.epoch_unix < t_step else BIAS_BEFORE + STEP
    assert_honest(res, at_epoch, floor_nT=0.0)
    assert_honest(res, BIAS_BEFORE + STEP, floor_nT=0.0)
    assert not res.valid_axes[0]


@pytest.mark.parametrize("method", ["twostep", "attitude_ls"])
def test_no_step_no_addition(method: str) -> None:
    """The same day without the step: every latest stretch agrees, nothing is added."""
    sim = simulate(_spec(BIAS_BEFORE))
    res = estimate(sim.telemetry, [sim.tle], EstimationConfig.from_dict({}), method)
    check = res.diagnostics["tail_check"]
    assert check["checked"]
    assert check["added_to_sigma_nT"] == [0.0, 0.0, 0.0]
    assert res.valid_axes.all()
    assert_honest(res, BIAS_BEFORE, floor_nT=0.0)
