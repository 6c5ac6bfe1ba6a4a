"""The split-half drift check of the constant-bias estimators (calib_core._drift).

``twostep`` and ``attitude_ls`` fit one constant bias, i.e. the bias near the data's mid-time,
and report it at the epoch (the end of the data). With a bias drifting by (60, -40, 30) nT/day
over 48 h the epoch value is off by about a day of drift; the check must measure the drift
from the two halves and put it into sigma (simulated truth; no model-error floor)."""

from __future__ import annotations

import numpy as np
import pytest

from calib_core import EstimationConfig, estimate, estimate_all, true_bias_at
from tests.helpers.sim_cases import assert_honest, scenario

DAY_S = 86400.0


@pytest.mark.parametrize("method", ["twostep", "attitude_ls"])
def test_a_drifting_bias_is_measured_and_enters_sigma(method: str) -> None:
    sim = scenario("ep_drift")
    res = estimate(sim.telemetry, [sim.tle], EstimationConfig.from_dict({}), method=method)
    truth = true_bias_at(sim.truth, res.epoch_unix)
    err = res.bias_nT - truth
    assert abs(err[0]) > 40.0  # the constant fit really is a day of drift off at the epoch
    check = res.diagnostics["drift_check"]
    assert check["checked"] and check["significant"][0]
    h1, h2 = check["halves"]
    dt_days = (h2["from_unix"] + h2["to_unix"] - h1["from_unix"] - h1["to_unix"]) / 2 / DAY_S
    rate = (np.array(h2["bias_nT"]) - np.array(h1["bias_nT"])) / dt_days
    # the halves' difference recovers the simulated drift (60, -40, 30) nT/day
    np.testing.assert_allclose(rate, sim.truth["drift_nT_per_day"], atol=8.0)
    assert check["added_to_sigma_nT"][0] > 40.0
    assert_honest(res, truth, floor_nT=0.0)


@pytest.mark.parametrize("name", ["ep_day", "sp_day", "mixed_long"])
def test_a_constant_bias_is_left_alone(name: str) -> None:
    """No drift: the halves agree and sigma is unchanged (the check only costs time)."""
    sim = scenario(name)
    for method in ("twostep", "attitude_ls"):
        res = estimate(sim.telemetry, [sim.tle], EstimationConfig.from_dict({}), method=method)
        check = res.diagnostics["drift_check"]
        assert check["checked"]
        assert not any(check["significant"]), (method, check["difference_sigma"])
        assert check["added_to_sigma_nT"] == [0.0, 0.0, 0.0]


def test_a_common_bias_over_modes_with_different_biases_is_not_precise() -> None:
    """12 h EP then 12 h SP with a bias that differs by mode (~150 nT): the halves are the two
    modes, they disagree, and the common bias carries that disagreement in its sigma."""
    sim = scenario("ep_per_mode")
    comp = estimate_all(sim.telemetry, [sim.tle], EstimationConfig.from_dict({}))
    for method in ("twostep", "attitude_ls"):
        res = comp.results[method]
        check = res.diagnostics["drift_check"]
        assert all(check["significant"]), (method, check["difference_sigma"])
        assert min(res.sigma_nT) > 100.0


def test_too_little_data_skips_the_check() -> None:
    sim = scenario("ep_day")
    tm = sim.telemetry.select(np.arange(300))
    res = estimate(tm, [sim.tle], EstimationConfig.from_dict({}), method="twostep")
    check = res.diagnostics["drift_check"]
    assert check == {
        "test": "first half vs second half of the usable samples, Delta compared at the cut",
        "checked": False,
        "reason": "too few usable samples",
    }


def test_a_half_that_cannot_be_estimated_leaves_the_estimate_and_says_why() -> None:
    from calib_core._drift import with_drift_check
    from calib_core.context import Context
    from calib_core.twostep import estimate_twostep

    sim = scenario("ep_day")
    ctx = Context(sim.telemetry, [sim.tle], EstimationConfig.from_dict({}).with_method("twostep"))
    result = estimate_twostep(ctx)
    sigma = result.sigma_nT.copy()

    def failing(sub: Context) -> object:
        raise np.linalg.LinAlgError("singular matrix")

    out = with_drift_check(ctx, result, failing)  # type: ignore[arg-type]
    check = out.diagnostics["drift_check"]
    assert check["checked"] is False and "singular matrix" in check["reason"]
    np.testing.assert_array_equal(out.sigma_nT, sigma)
