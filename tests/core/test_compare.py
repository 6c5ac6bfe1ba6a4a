"""Shared machinery of the companion estimators (decimation, batch-means covariance) and the
side-by-side comparison of every method (``method: all``)."""

from __future__ import annotations

import dataclasses
import json
from functools import cache

import numpy as np
import pytest

from calib_core import (
    EstimationConfig,
    Simulation,
    SimulationSpec,
    dipole_axis_ecef,
    estimate,
    estimate_all,
    iso_to_unix,
    schedule_for,
    simulate,
    true_bias_at,
)
from calib_core._blocks import cluster_ids, make_blocks
from calib_core._covariance import batch_covariance
from calib_core._ring_current import ring_current_axis_teme
from tests.helpers.sim_cases import START, assert_honest, scenario

# --------------------------------------------------------------------------------------------
# decimation


def _times() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """10 Hz: 60 s EP, a 30 s gap, 20 s EP, 40 s SP; every 7th sample excluded."""
    t = np.concatenate([np.arange(0, 60, 0.1), np.arange(90, 110, 0.1), np.arange(110, 150, 0.1)])
    mode = np.where(t < 110, "earth", "sun")
    candidate = np.ones(t.size, dtype=bool)
    candidate[::7] = False
    return t, mode, candidate


def test_blocks_never_span_a_gap_or_a_mode_change() -> None:
    t, mode, cand = _times()
    b = make_blocks(t, mode, cand, max_rate_Hz=0.2)
    assert int(b.count.sum()) == int(cand.sum())
    per_sample_block = np.repeat(np.arange(len(b)), b.count)
    ts = t[b.index]
    for k in range(len(b)):
        inside = ts[per_sample_block == k]
        assert inside.max() - inside.min() < 5.0  # one 5 s cell at most
        assert np.all(np.diff(inside) < 0.25)  # no gap inside (0.1 s step, one sample missing)
        assert set(mode[b.index][per_sample_block == k]) == {b.mode[k]}
    # 60 s -> 12 blocks, 20 s -> 4, 40 s -> 8
    assert len(b) == 24
    assert b.mode.tolist().count("sun") == 8
    assert b.first_unix == t[cand][0] and b.last_unix == t[cand][-1]


def test_block_means_are_exact_for_a_linear_signal() -> None:
    t, mode, cand = _times()
    b = make_blocks(t, mode, cand, max_rate_Hz=0.2)
    f = np.stack([3.0 * t - 7.0, -0.5 * t, np.full(t.size, 2.0)], axis=1)
    np.testing.assert_allclose(
        b.mean(f), np.stack([3.0 * b.t_unix - 7.0, -0.5 * b.t_unix, np.full(len(b), 2.0)], 1)
    )


def test_slow_data_are_not_averaged() -> None:
    t = np.arange(0.0, 600.0, 10.0)
    b = make_blocks(t, np.full(t.size, "earth"), np.ones(t.size, dtype=bool), 0.2)
    assert len(b) == t.size and np.all(b.count == 1)
    np.testing.assert_array_equal(b.t_unix, t)
    with pytest.raises(ValueError, match="max_rate_Hz"):
        make_blocks(t, np.full(t.size, "earth"), np.ones(t.size, dtype=bool), 0.0)


@cache
def _one_hz() -> Simulation:
    """9 h of Earth-pointing data at 1 Hz (32,400 samples, six orbit-long batches)."""
    return simulate(
        SimulationSpec(start_unix=START, hours=9.0, step_s=1.0, schedule=schedule_for("earth"))
    )


@pytest.mark.parametrize("method", ["twostep", "attitude_ls"])
def test_decimation_changes_neither_estimate_nor_sigma(method: str) -> None:
    sim = _one_hz()

    def run(rate: float):  # type: ignore[no-untyped-def]
        cfg = EstimationConfig.from_dict({"estimation": {method: {"max_rate_Hz": rate}}})
        return estimate(sim.telemetry, [sim.tle], cfg, method)

    full, dec = run(1.0), run(0.2)
    assert full.diagnostics["decimation"]["median_samples_per_block"] == 1.0
    assert dec.diagnostics["decimation"]["median_samples_per_block"] == 5.0
    # the white noise of 5-sample means is sqrt(5) lower, their weight 5x: same information
    np.testing.assert_allclose(dec.bias_nT, full.bias_nT, atol=0.5)  # nT, << sigma
    np.testing.assert_allclose(dec.sigma_nT, full.sigma_nT, rtol=0.1)
    assert dec.valid_axes.all() and full.valid_axes.all()
    assert_honest(dec, sim.bias_true_nT[-1])


# --------------------------------------------------------------------------------------------
# batch-means covariance against a Monte-Carlo reference


def test_batch_covariance_matches_monte_carlo_spread() -> None:
    """Line fit y = a + b tau whose errors share a random offset per batch (fully correlated
    inside each of 20 batches) plus white noise: the white Fisher sigma is far too small, the
    batch-means sigma matches the spread of the estimates over 400 replicas."""
    rng = np.random.default_rng(7)
    m, n_batch = 2000, 20
    tau = np.linspace(-1.0, 1.0, m)
    J = np.stack([np.ones(m), tau], axis=1)
    batch = cluster_ids(np.arange(m, dtype=np.float64), m / n_batch)
    assert np.unique(batch).size == n_batch
    w = np.ones(m)
    prior = np.full(2, 1e6)
    est, sig, sig_white = [], [], []
    for _ in range(400):
        e = rng.normal(0.0, 3.0, n_batch)[batch] + rng.normal(0.0, 1.0, m)
        x, *_ = np.linalg.lstsq(J, e, rcond=None)
        cv = batch_covariance(J, e - J @ x, w, batch, prior)
        est.append(x)
        sig.append(np.sqrt(np.diag(cv.cov)))
        sig_white.append(np.sqrt(np.diag(cv.cov_white)))
        assert cv.measured
    spread = np.std(np.array(est), axis=0)
    mean_sigma = np.mean(np.array(sig), axis=0)
    # the Student-t factor makes the reported sigma ~4 % conservative for 18 dof
    np.testing.assert_allclose(mean_sigma, spread, rtol=0.2)
    assert np.all(np.mean(np.array(sig_white), axis=0) < 0.3 * spread)


def test_batch_covariance_refuses_too_few_batches() -> None:
    m = 300
    J = np.stack([np.ones(m), np.linspace(-1, 1, m)], axis=1)
    r = np.random.default_rng(1).normal(size=m)
    cv = batch_covariance(J, r, np.ones(m), np.zeros(m, dtype=np.intp), np.full(2, 1e6))
    assert not cv.measured and cv.reason is not None and "orbit-long" in cv.reason
    # fully correlated: the m rows carry the information of one
    assert np.all(np.diag(cv.cov) > 0.5 * m * np.diag(cv.cov_white))


# --------------------------------------------------------------------------------------------
# method: all


def test_all_methods_side_by_side() -> None:
    sim = scenario("ep_day")
    cfg = EstimationConfig.from_dict(
        {"estimation": {"method": "all", "orbit_geometry": {"reference_mean": "igrf"}}}
    )
    cmp = estimate_all(sim.telemetry, [sim.tle], cfg)
    assert list(cmp.results) == ["orbit_geometry", "twostep", "attitude_ls"]
    assert cmp.skipped == {}
    for name, res in cmp.results.items():
        assert res.method == name
        # the shared geometry context changes nothing
        alone = estimate(sim.telemetry, [sim.tle], cfg, method=name)
        np.testing.assert_allclose(res.bias_nT, alone.bias_nT, atol=1e-9)
        np.testing.assert_allclose(res.sigma_nT, alone.sigma_nT, atol=1e-9)
        truth = true_bias_at(sim.truth, res.epoch_unix)
        assert res.valid_axes.all()
        assert_honest(res, truth)
    diffs = cmp.differences()
    assert [(d["a"], d["b"]) for d in diffs] == [
        ("orbit_geometry", "twostep"),
        ("orbit_geometry", "attitude_ls"),
        ("twostep", "attitude_ls"),
    ]
    for d in diffs:
        ra, rb = cmp.results[d["a"]], cmp.results[d["b"]]
        want = (rb.bias_nT - ra.bias_nT) / np.hypot(ra.sigma_nT, rb.sigma_nT)
        np.testing.assert_allclose(d["difference_sigma"], want, rtol=1e-12)
        np.testing.assert_allclose(d["difference_nT"], rb.bias_nT - ra.bias_nT, rtol=1e-12)
        # the three estimators agree within their sigmas on an Earth-pointing day
        assert np.all(np.abs(want) < 2.0)
    out = json.loads(json.dumps(cmp.to_dict()))
    assert out["method"] == "all" and set(out["results"]) == set(cmp.results)


def test_invalid_axes_are_not_compared_and_missing_quaternions_skip_attitude_ls() -> None:
    sim = scenario("ep_day")
    tm = dataclasses.replace(sim.telemetry, quat_wxyz=None)
    cmp = estimate_all(tm, [sim.tle], EstimationConfig())  # orbit_geometry: zero reference
    assert list(cmp.results) == ["orbit_geometry", "twostep"]
    assert "quaternions" in cmp.skipped["attitude_ls"]
    og = cmp.results["orbit_geometry"]
    assert og.valid_axes.tolist() == [True, False, False]  # along-track only (method.md §2)
    (d,) = cmp.differences()
    assert d["difference_sigma"][1] is None and d["difference_sigma"][2] is None
    assert d["difference_sigma"][0] is not None and abs(d["difference_sigma"][0]) < 2.0


# --------------------------------------------------------------------------------------------
# the co-estimated ring-current field

#: centred-dipole north geomagnetic pole (geocentric latitude, east longitude, deg) from the
#: definitive models, as tabulated by the WHOI deep-tow group (deeptow.whoi.edu/cdpole.html);
#: the table rounds to 0.01 deg
PUBLISHED_POLES = {1950: (78.47, -68.85), 1980: (78.81, -70.76), 2000: (79.54, -71.57)}
PUBLISHED_POLES[2010] = (80.02, -72.21)


def test_dipole_axis_matches_published_poles() -> None:
    years = sorted(PUBLISHED_POLES)
    t = np.array([iso_to_unix(f"{y}-01-01T00:00:00Z") for y in years])
    axis = dipole_axis_ecef(t)
    assert axis.shape == (len(years), 3)
    np.testing.assert_allclose(np.linalg.norm(axis, axis=1), 1.0, atol=1e-12)
    lat = np.degrees(np.arcsin(axis[:, 2]))
    lon = np.degrees(np.arctan2(axis[:, 1], axis[:, 0]))
    want = np.array([PUBLISHED_POLES[y] for y in years])
    np.testing.assert_allclose(lat, want[:, 0], atol=0.01)  # deg
    np.testing.assert_allclose(lon, want[:, 1], atol=0.01)  # deg
    assert dipole_axis_ecef(float(t[0])).shape == (3,)
    with pytest.raises(ValueError, match="IGRF-14 is defined"):
        dipole_axis_ecef(iso_to_unix("1890-01-01T00:00:00Z"))


def test_ring_current_axis_turns_with_the_earth() -> None:
    """In TEME the axis keeps its angle to the rotation axis and turns once per sidereal day."""
    epoch = START
    t = epoch + np.array([0.0, 6.0 * 3600.0, 86164.0905])  # 0, 6 h, one sidereal day
    d = ring_current_axis_teme(t, epoch)
    assert d.shape == (3, 3)
    np.testing.assert_allclose(d[:, 2], dipole_axis_ecef(epoch)[2], atol=1e-12)
    np.testing.assert_allclose(d[2], d[0], atol=1e-6)
    turn = np.degrees(np.arctan2(d[1, 1], d[1, 0]) - np.arctan2(d[0, 1], d[0, 0])) % 360.0
    assert abs(turn - 90.25) < 0.01  # 6 h of Earth rotation, deg


@pytest.mark.parametrize("method", ["twostep", "attitude_ls"])
def test_ring_current_not_separable_on_a_short_sun_pointing_arc(method: str) -> None:
    """100 min of Sun-pointing data: the attitude is inertially fixed and the dipole axis hardly
    turns, so q trades against the bias along the axis. The posterior says so (q at its prior,
    the bias sigma several times wider than without the term) and the error stays inside it."""
    sim = scenario("sp_day")
    tm = sim.telemetry.select(slice(0, 600))

    def run(term: str):  # type: ignore[no-untyped-def]
        cfg = EstimationConfig.from_dict({"estimation": {method: {"external_field": term}}})
        return estimate(tm, [sim.tle], cfg, method)

    res, none = run("ring_current"), run("none")
    q = res.diagnostics["external_field_nT"]
    assert not q["determined"] and q["sigma"] > 0.9 * q["prior_sigma"]
    assert res.sigma_nT[0] > 3.0 * none.sigma_nT[0]  # x: the axis closest to the dipole axis
    assert not res.valid_axes.any()  # two orbit-long batches: no sigma can be trusted
    err = np.abs(res.bias_nT - true_bias_at(sim.truth, res.epoch_unix))
    np.testing.assert_array_less(err, 3.0 * res.sigma_nT)  # also on the invalid axes
