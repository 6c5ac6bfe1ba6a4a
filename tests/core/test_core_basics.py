"""Time conventions, the telemetry container and the estimator configuration."""

import datetime as dt

import numpy as np
import pytest

from calib_core import (
    GAIN_PRESETS,
    EstimationConfig,
    Telemetry,
    iso_to_unix,
    unix_to_iso,
    unix_to_iso_array,
)
from calib_core.timeutil import decimal_year, unix_to_jd


def test_iso_round_trip_and_reference_epoch() -> None:
    t = iso_to_unix("2026-03-20T00:00:00.000Z")
    ref = dt.datetime(2026, 3, 20, tzinfo=dt.UTC).timestamp()
    assert t == ref
    assert unix_to_iso(t) == "2026-03-20T00:00:00.000Z"
    assert list(unix_to_iso_array([t, t + 0.25])) == [
        "2026-03-20T00:00:00.000Z",
        "2026-03-20T00:00:00.250Z",
    ]


def test_julian_date_of_j2000() -> None:
    # J2000.0 = 2000-01-01T12:00:00 = JD 2451545.0 (Meeus, Astronomical Algorithms, ch. 7)
    jd, fr = unix_to_jd(iso_to_unix("2000-01-01T12:00:00Z"))
    assert float(jd) == 2451544.5
    assert float(fr) == pytest.approx(0.5, abs=1e-12)


def test_decimal_year_bounds() -> None:
    y = decimal_year([iso_to_unix("2024-01-01T00:00:00Z"), iso_to_unix("2024-07-02T00:00:00Z")])
    assert y[0] == 2024.0
    assert y[1] == pytest.approx(2024.0 + 183 / 366, abs=1e-12)  # 2024 is a leap year


def _tm(n: int = 5) -> Telemetry:
    t = np.arange(n, dtype=float) * 10.0
    return Telemetry(time_unix=t, b_nT=np.ones((n, 3)), mode=np.array(["earth"] * n))


def test_telemetry_shapes_checked() -> None:
    with pytest.raises(ValueError, match="b_nT"):
        Telemetry(time_unix=np.zeros(3), b_nT=np.zeros((2, 3)), mode=np.array(["earth"] * 3))
    with pytest.raises(ValueError, match="both"):
        Telemetry(time_unix=np.zeros(1), b_nT=np.zeros((1, 3)), mode=["e"], r_km=np.zeros((1, 3)))


def test_telemetry_concatenate_orders_and_rejects_overlap() -> None:
    a = _tm()
    b = _tm()
    b.time_unix = b.time_unix + 100.0
    c = Telemetry.concatenate([b, a])
    assert c.time_unix.tolist() == [0, 10, 20, 30, 40, 100, 110, 120, 130, 140]
    assert c.equals(Telemetry.concatenate([a, b]))
    with pytest.raises(ValueError, match="overlap"):
        Telemetry.concatenate([a, _tm()])


def test_config_defaults_match_interfaces() -> None:
    cfg = EstimationConfig.from_dict({})
    assert cfg.method == "orbit_geometry"
    assert cfg.orbit_geometry.gains == "physics"
    assert cfg.orbit_geometry.reference_mean == "zero"
    assert cfg.orbit_geometry.poly_degree is None  # estimation.poly_degree applies
    assert cfg.poly_degree == 0 and cfg.degree_for("orbit_geometry") == 0
    assert cfg.regressors == [] and cfg.correction_level == "bias"
    assert cfg.attitude_ls.time_shift is False
    assert cfg.orbit_geometry.max_geometric_residual_nT == 50
    assert cfg.max_sigma_nT == 200
    claims = GAIN_PRESETS["patent-claims"]
    assert claims == {"earth": (True, True, False), "sun": (False, False, True)}
    assert GAIN_PRESETS["patent-description"]["sun"] == (True, True, False)


def test_config_rejects_bad_values_with_alternatives() -> None:
    with pytest.raises(ValueError, match="physics"):
        EstimationConfig.from_dict({"estimation": {"orbit_geometry": {"gains": "nope"}}})
    with pytest.raises(ValueError, match="rotation"):
        EstimationConfig.from_dict({"mount": [[2, 0, 0], [0, 1, 0], [0, 0, 1]]})
    with pytest.raises(ValueError, match="reference_mean"):
        EstimationConfig.from_dict({"estimation": {"orbit_geometry": {"reference_mean": "x"}}})


def test_the_service_config_is_the_core_schema_plus_its_schedule() -> None:
    from pydantic import ValidationError

    from app.spacecraft_config import SpacecraftConfig
    from calib_core import SpacecraftSettings

    assert issubclass(SpacecraftConfig, SpacecraftSettings)
    cfg = SpacecraftConfig.model_validate(
        {"mount": [[0, -1, 0], [1, 0, 0], [0, 0, 1]], "estimation": {"twostep": {"clip_sigma": 3}}}
    )
    est = cfg.to_estimation_config("twostep")
    assert est.method == "twostep" and est.twostep.clip_sigma == 3.0
    assert est.mount_matrix.tolist() == [[0, -1, 0], [1, 0, 0], [0, 0, 1]]
    assert (
        est.to_dict()
        == EstimationConfig.from_dict(cfg.model_dump()).with_method("twostep").to_dict()
    )
    with pytest.raises(ValidationError) as bad:
        SpacecraftConfig.model_validate({"estimation": {"attitude_ls": {"clip_sigma": 0.5}}})
    assert bad.value.errors()[0]["loc"] == ("estimation", "attitude_ls", "clip_sigma")
    # the estimators ignore the service's keys; the service rejects keys nobody knows
    assert EstimationConfig.from_dict({"estimation": {"schedule": "x", "nope": 1}}).method
    with pytest.raises(ValidationError, match="nope"):
        SpacecraftConfig.model_validate({"estimation": {"nope": 1}})
