"""Quiet-time selection (calib_core.selection): the rules, their coverage reports, the dipole
latitude, and the estimate on a simulated storm day with and without selection."""

from __future__ import annotations

from functools import cache

import numpy as np
import pytest
from pydantic import ValidationError

from calib_core import (
    EstimationConfig,
    GeomagneticIndices,
    IndexSeries,
    SelectionConfig,
    Simulation,
    SimulationSpec,
    dipole_latitude_deg,
    estimate,
    iso_to_unix,
    schedule_for,
    select_quiet,
    simulate,
    storm_indices,
)
from calib_core.frames import ecef_to_teme

T0 = iso_to_unix("2025-03-10T00:00:00Z")
H = 3600.0
#: the IGRF-14 north geomagnetic pole for 2025.0 as the IGRF-14 release tabulates it (geocentric,
#: rounded to 0.1 deg): the independent reference of the dipole latitude
POLE_LAT_DEG, POLE_LON_DEG = 80.8, -72.8


def _t(hours: float, step_s: float = 60.0) -> np.ndarray:
    return T0 + np.arange(0.0, hours * H, step_s)


def test_no_rule_configured_keeps_everything_and_reports_null() -> None:
    t = _t(6)
    sel = select_quiet(t, None, SelectionConfig())
    assert sel.report is None
    assert sel.keep.all() and sel.keep.shape == t.shape


def test_thresholds_are_validated() -> None:
    with pytest.raises(ValidationError, match="kp_max"):
        SelectionConfig(kp_max=10)
    with pytest.raises(ValidationError, match="exclude_abs_mlat_above_deg"):
        SelectionConfig(exclude_abs_mlat_above_deg=-5)
    with pytest.raises(ValidationError, match="selection"):
        EstimationConfig.model_validate({"selection": {"kp": 2}})


def test_kp_is_a_three_hour_step_function() -> None:
    t = _t(12)
    kp = IndexSeries.of("kp", T0 + 3 * H * np.arange(4), [1.0, 5.0, 2.0, 2.333])
    sel = select_quiet(t, None, SelectionConfig(kp_max=2.0), GeomagneticIndices(kp=kp))
    expected_removed = ((t >= T0 + 3 * H) & (t < T0 + 6 * H)) | (t >= T0 + 9 * H)
    np.testing.assert_array_equal(sel.keep, ~expected_removed)
    rep = sel.report
    assert rep is not None
    assert rep["kp_max"]["samples_removed"] == int(expected_removed.sum()) == 360
    assert rep["kp_max"]["applied"] is True and rep["kp_max"]["not_applied"] == []
    spans = rep["kp_max"]["removed_spans"]
    assert [(s["from"], s["samples"]) for s in spans] == [
        ("2025-03-10T03:00:00.000Z", 180),
        ("2025-03-10T09:00:00.000Z", 180),
    ]


def test_index_gap_is_reported_not_applied_and_samples_kept() -> None:
    t = _t(12)
    # Kp for 00-03 and 06-12 only; the 03-06 slot (disturbed or not) is unknown
    kp = IndexSeries.of("kp", T0 + 3 * H * np.array([0, 2, 3]), [7.0, 1.0, 1.0])
    sel = select_quiet(t, None, SelectionConfig(kp_max=3.0), GeomagneticIndices(kp=kp))
    rep = sel.report
    assert rep is not None
    r = rep["kp_max"]
    assert r["applied"] is False
    assert r["samples_not_covered"] == 180
    assert r["not_applied"] == [
        {"from": "2025-03-10T03:00:00.000Z", "to": "2025-03-10T05:59:00.000Z", "samples": 180}
    ]
    assert r["samples_removed"] == 180  # the 00-03 slot, Kp 7
    uncovered = (t >= T0 + 3 * H) & (t < T0 + 6 * H)
    assert sel.keep[uncovered].all()


def test_missing_index_means_rule_not_applied_anywhere() -> None:
    t = _t(5)
    sel = select_quiet(t, None, SelectionConfig(dst_abs_max_nT=30.0), None)
    assert sel.report is not None
    r = sel.report["dst_abs_max_nT"]
    assert r["applied"] is False and r["samples_removed"] == 0
    assert r["samples_not_covered"] == t.size
    assert sel.keep.all()


def test_dst_and_its_hourly_rate() -> None:
    t = _t(8)
    #          00    01    02    03     04    05    (06 missing)  07
    hours = np.array([0, 1, 2, 3, 4, 5, 7])
    dst = np.array([-10.0, -14.0, -40.0, -45.0, -46.0, -20.0, -21.0])
    series = IndexSeries.of("dst", T0 + H * hours, dst)
    ind = GeomagneticIndices(dst=series)
    rate = select_quiet(t, None, SelectionConfig(ddst_dt_max_nT_per_h=5.0), ind)
    assert rate.report is not None
    r = rate.report["ddst_dt_max_nT_per_h"]
    hour = np.floor((t - T0) / H).astype(int)
    # differences: h1 -4, h2 -26, h3 -5, h4 -1, h5 +26; h0 (no previous hour), h6 (no value)
    # and h7 (previous hour missing) are not covered
    removed = np.isin(hour, [2, 5])
    np.testing.assert_array_equal(rate.keep, ~removed)
    assert r["samples_removed"] == 120
    assert r["applied"] is False
    assert r["samples_not_covered"] == 180
    assert [s["from"] for s in r["not_applied"]] == [
        "2025-03-10T00:00:00.000Z",
        "2025-03-10T06:00:00.000Z",
    ]
    level = select_quiet(t, None, SelectionConfig(dst_abs_max_nT=30.0), ind)
    np.testing.assert_array_equal(level.keep, ~np.isin(hour, [2, 3, 4]))
    assert level.report is not None
    assert level.report["dst_abs_max_nT"]["samples_not_covered"] == 60


def _unit(lat_deg: np.ndarray, lon_deg: np.ndarray) -> np.ndarray:
    la, lo = np.radians(lat_deg), np.radians(lon_deg)
    return np.stack([np.cos(la) * np.cos(lo), np.cos(la) * np.sin(lo), np.sin(la)], axis=-1)


def _reference_mlat_deg(lat_deg: np.ndarray, lon_deg: np.ndarray) -> np.ndarray:
    """Spherical trigonometry with the tabulated pole: sin(mlat) = cos(angle to the pole)."""
    la, lo = np.radians(lat_deg), np.radians(lon_deg)
    pla, plo = np.radians(POLE_LAT_DEG), np.radians(POLE_LON_DEG)
    s = np.sin(la) * np.sin(pla) + np.cos(la) * np.cos(pla) * np.cos(lo - plo)
    return np.degrees(np.arcsin(s))


def test_dipole_latitude_against_the_tabulated_pole() -> None:
    rng = np.random.default_rng(7)
    n = 500
    t = T0 + rng.uniform(0, 86400.0, n)
    lat = np.degrees(np.arcsin(rng.uniform(-1, 1, n)))
    lon = rng.uniform(-180, 180, n)
    r_ecef = 7063.0 * _unit(lat, lon)
    r_teme = ecef_to_teme(r_ecef, t)
    got = dipole_latitude_deg(r_teme, t)
    # tolerance: the tabulated pole's 0.05 deg rounding (and its motion over the day)
    np.testing.assert_allclose(got, _reference_mlat_deg(lat, lon), atol=0.1)
    pole = ecef_to_teme(7000.0 * _unit(np.array([POLE_LAT_DEG]), np.array([POLE_LON_DEG])), T0)
    assert dipole_latitude_deg(pole.reshape(1, 3), np.array([T0]))[0] > 89.9


def test_mlat_rule_removes_high_dipole_latitudes_only() -> None:
    rng = np.random.default_rng(8)
    n = 2000
    t = np.sort(T0 + rng.uniform(0, 86400.0, n))
    lat = np.degrees(np.arcsin(rng.uniform(-1, 1, n)))
    lon = rng.uniform(-180, 180, n)
    r = ecef_to_teme(7063.0 * _unit(lat, lon), t)
    r[:5] = np.nan  # unknown positions: the rule cannot apply there
    sel = select_quiet(t, r, SelectionConfig(exclude_abs_mlat_above_deg=55.0))
    ref = np.abs(_reference_mlat_deg(lat, lon))
    clear = np.abs(ref - 55.0) > 0.2
    clear[:5] = False
    np.testing.assert_array_equal(sel.keep[clear], ref[clear] <= 55.0)
    assert sel.keep[:5].all()
    assert sel.report is not None
    rep = sel.report["exclude_abs_mlat_above_deg"]
    assert rep["latitude"].startswith("dipole")
    assert rep["applied"] is False and rep["samples_not_covered"] == 5
    assert rep["samples_removed"] == int((~sel.keep).sum())
    # about 1 - sin(55 deg) of a uniform sphere lies above |55 deg|
    assert abs(rep["samples_removed"] / n - (1 - np.sin(np.radians(55.0)))) < 0.04


STORM = {"storm_nT": 300.0, "storm_start_h": 6.0, "storm_hours": 9.0}
QUIET_RULES = {"kp_max": 2.0, "dst_abs_max_nT": 30.0}


@cache
def _storm_day() -> tuple[Simulation, GeomagneticIndices, SimulationSpec]:
    spec = SimulationSpec(
        start_unix=T0, hours=24.0, step_s=20.0, schedule=schedule_for("mixed"), seed=1, **STORM
    )
    sim = simulate(spec)
    (tk, kp), (td, dst) = storm_indices(spec)
    ind = GeomagneticIndices(kp=IndexSeries.of("kp", tk, kp), dst=IndexSeries.of("dst", td, dst))
    return sim, ind, spec


def test_storm_indices_match_the_simulated_storm() -> None:
    _sim, ind, _spec = _storm_day()
    assert ind.dst is not None and ind.kp is not None
    hour = np.arange(24)
    storm_hours = (hour >= 6) & (hour < 15)
    np.testing.assert_array_equal(ind.dst.value[~storm_hours], -25.0)
    assert ind.dst.value[storm_hours].max() <= -150.0 + 1e-9  # ramp hours: half the storm
    assert ind.dst.value[8:13].max() == -325.0
    disturbed = [False, False, True, True, True, False, False, False]
    np.testing.assert_array_equal(ind.kp.value > 2.0, disturbed)


@pytest.mark.parametrize("method", ["twostep", "attitude_ls"])
def test_storm_day_selection_removes_the_storm_and_helps(method: str) -> None:
    sim, ind, _spec = _storm_day()
    truth = sim.bias_true_nT[-1]
    tm = sim.telemetry
    plain = estimate(tm, [sim.tle], EstimationConfig.from_dict({}), method, indices=ind)
    cfg = EstimationConfig.from_dict({"estimation": {"selection": QUIET_RULES}})
    quiet = estimate(tm, [sim.tle], cfg, method, indices=ind)
    assert plain.selection is None
    assert quiet.selection is not None
    dst = quiet.selection["dst_abs_max_nT"]
    kp = quiet.selection["kp_max"]
    assert dst["applied"] is True and kp["applied"] is True
    in_storm = (tm.time_unix >= T0 + 6 * H) & (tm.time_unix < T0 + 15 * H)
    assert dst["samples_removed"] == int(in_storm.sum())
    assert [(s["from"], s["to"]) for s in dst["removed_spans"]] == [
        ("2025-03-10T06:00:00.000Z", "2025-03-10T14:59:40.000Z")
    ]
    # Kp is 3-hourly: the slots 06-09, 09-12, 12-15
    assert [(s["from"], s["to"]) for s in kp["removed_spans"]] == [
        ("2025-03-10T06:00:00.000Z", "2025-03-10T14:59:40.000Z")
    ]
    assert quiet.samples_used < plain.samples_used
    err_plain = float(np.linalg.norm(plain.bias_nT - truth))
    err_quiet = float(np.linalg.norm(quiet.bias_nT - truth))
    # measured (seeds 1-3): twostep 15-16 nT -> 2.5-3.5 nT; attitude_ls 3.4-3.9 -> 1.1-1.5 nT
    assert err_quiet < err_plain
    assert err_quiet < 6.0
    if method == "twostep":
        assert err_plain > 2 * err_quiet


def test_subset_of_a_context_keeps_its_selection_aligned() -> None:
    from calib_core.context import Context

    sim, ind, _spec = _storm_day()
    cfg = EstimationConfig.from_dict({"estimation": {"selection": QUIET_RULES}})
    ctx = Context(sim.telemetry, [sim.tle], cfg, ind)
    keep = ctx.selection.keep
    half = np.arange(len(sim.telemetry) // 2, len(sim.telemetry), dtype=np.intp)
    sub = ctx.subset(half)
    np.testing.assert_array_equal(sub.selection.keep, keep[half])
    np.testing.assert_array_equal(sub.usable, ctx.usable[half])
    # a fresh subset (nothing cached) computes the same selection from the indices
    fresh = Context(sim.telemetry, [sim.tle], cfg, ind).subset(half)
    np.testing.assert_array_equal(fresh.usable, ctx.usable[half])
