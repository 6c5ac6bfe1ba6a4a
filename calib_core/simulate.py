"""Telemetry simulator with known truth.

TLE -> SGP4 -> IGRF-14 field plus an unmodelled external field, nominal Earth-pointing (EP) and
Sun-pointing (SP) attitudes with jitter, a mode schedule (all EP, all SP, mixed), a bias profile
(constant, drift polynomial, per mode, temperature and battery-current terms),
scale/non-orthogonality errors, a magnetometer time-tag shift, white noise, magnetorquer-
corrupted samples (optionally with their current as a housekeeping column), data gaps and an
optional geomagnetic storm (the external field grows by ``storm_nT`` for ``storm_hours``, with
matching Kp and Dst series from :func:`storm_indices`).

Measurement model (magnetometer frame, nT), for the sample tagged t::

    B_meas(t) = (I + D) @ mount.T @ A_true(t + dt) @ (B_igrf + B_ext)(t + dt) + b(t, mode) + noise
    b(t) = b0 + drift * days + drift2 * days^2 + K_T (T(t) - T_mean) + K_bat I_bat(t)
           [+ K_mtq I_mtq(t) on magnetorquer samples]

with A_true the true ECI-to-body rotation (nominal attitude times jitter), ``mount`` the
magnetometer-to-body rotation, D a symmetric scale/non-orthogonality matrix, dt the time-tag
shift (``time_shift_s``), T the sensor temperature (degC, column ``temperature``: a sine of one
orbital period) and I_bat the battery current (A, column ``hk_battery_A``: a smoothed square
wave of one orbital period, eclipse-like); days from the start.

An onboard correction (``onboard_bias_nT`` from ``onboard_from_unix`` on) is subtracted from
``B_meas`` on board: the telemetry's field is ``B_meas - ob`` and, with ``onboard_columns``,
it carries ``ob`` (columns ``ob_x, ob_y, ob_z``; zeros before the uplink).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._arrays import FloatArray
from .constants import DEG_TO_RAD, SECONDS_PER_DAY
from .ephemeris import make_tle, propagate, raan_for_ltan_deg, sun_synchronous_inclination_deg
from .frames import (
    lvlh_rows,
    matvec,
    rows_to_quat_wxyz,
    small_rotation_rows,
    sun_pointing_rows,
    teme_to_ecef_rows,
)
from .igrf import igrf_teme
from .sun import sun_unit_teme
from .telemetry import Telemetry
from .timeutil import unix_to_iso
from .tle import Tle

#: Geomagnetic dipole axis (IGRF-2020 g10, g11, h11; north geomagnetic pole at ~80.7 N, 72.7 W),
#: ECEF unit vector pointing to the north geomagnetic pole.
_DIPOLE_POLE_ECEF = np.array([0.0505, -0.1605, 0.9857])
_DIPOLE_POLE_ECEF = _DIPOLE_POLE_ECEF / np.linalg.norm(_DIPOLE_POLE_ECEF)
_EXT_REF_RADIUS_KM = 7000.0
_MTQ_DIRECTION = np.array([0.6, 0.3, 0.742]) / np.linalg.norm([0.6, 0.3, 0.742])


@dataclass(frozen=True)
class ScheduleBlock:
    mode: str
    hours: float


def schedule_for(modes: str, ep_hours: float = 6.0, sp_hours: float = 2.0) -> list[ScheduleBlock]:
    """A repeating mode schedule: ``earth``, ``sun`` or ``mixed`` (EP and SP blocks alternate)."""
    if modes == "earth":
        return [ScheduleBlock("earth", 1e9)]
    if modes == "sun":
        return [ScheduleBlock("sun", 1e9)]
    if modes == "mixed":
        return [ScheduleBlock("earth", ep_hours), ScheduleBlock("sun", sp_hours)]
    raise ValueError(f"modes must be 'earth', 'sun' or 'mixed', got {modes!r}")


@dataclass
class SimulationSpec:
    """What to simulate. Units in the names; vectors in the magnetometer frame."""

    start_unix: float
    hours: float = 24.0
    step_s: float = 10.0
    schedule: Sequence[ScheduleBlock] = field(default_factory=lambda: schedule_for("earth"))
    bias_nT: ArrayLike = (1000.0, -800.0, 600.0)
    drift_nT_per_day: ArrayLike = (0.0, 0.0, 0.0)
    #: quadratic drift term: b += drift2 * days^2
    drift2_nT_per_day2: ArrayLike = (0.0, 0.0, 0.0)
    #: temperature T = temperature_mean_C + amplitude * sin(orbital phase); column written when
    #: the amplitude or the coefficient is not zero
    temperature_amplitude_K: float = 0.0
    temperature_mean_C: float = 20.0
    temperature_coeff_nT_per_K: ArrayLike = (0.0, 0.0, 0.0)
    #: battery current I = amplitude * tanh(3 sin(orbital phase + 1 rad)), column hk_battery_A
    battery_current_amplitude_A: float = 0.0
    battery_coeff_nT_per_A: ArrayLike = (0.0, 0.0, 0.0)
    #: write the magnetorquer current (A, 0 when off) as column hk_mtq_A; its field at the
    #: sensor is then K_mtq * I with K_mtq = mtq_disturbance_nT per A along a fixed direction
    mtq_current_column: bool = False
    #: the sample tagged t is measured at t + time_shift_s (s)
    time_shift_s: float = 0.0
    #: per-mode bias overrides (mode label -> bias at start), e.g. {"sun": (1150, -700, 650)}
    bias_by_mode_nT: dict[str, ArrayLike] = field(default_factory=dict)
    noise_nT: float = 10.0
    external_nT: float = 25.0
    #: storm: the external field's amplitude grows by storm_nT (ramps of 1 h at either end)
    #: from storm_start_h (hours after start) for storm_hours; 0 = no storm
    storm_nT: float = 0.0
    storm_start_h: float = 0.0
    storm_hours: float = 0.0
    jitter_deg: float = 0.02
    mtq_fraction: float = 0.01
    mtq_disturbance_nT: float = 3000.0
    gap_fraction: float = 0.0
    #: symmetric scale/non-orthogonality matrix D (3x3) or diagonal scale factors (3,)
    scale: ArrayLike = (0.0, 0.0, 0.0)
    mount: ArrayLike = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
    altitude_km: float = 685.0
    inclination_deg: float | None = None
    ltan_hours: float = 10.5
    eccentricity: float = 0.0
    tle: Tle | None = None
    seed: int = 1
    #: bias subtracted on board from ``onboard_from_unix`` on (None: nothing on board)
    onboard_bias_nT: ArrayLike | None = None
    onboard_from_unix: float = -np.inf
    #: the telemetry carries the onboard bias as ``ob_*`` columns
    onboard_columns: bool = True


@dataclass
class Simulation:
    telemetry: Telemetry
    tle: Tle
    truth: dict[str, Any]
    #: true bias per sample (N, 3), magnetometer frame
    bias_true_nT: FloatArray
    #: true field (no bias, no noise, no scale) per sample, magnetometer frame
    field_true_nT: FloatArray
    #: the IGRF part of the true field per sample, magnetometer frame
    field_igrf_nT: FloatArray


def _vec3(v: ArrayLike, name: str) -> FloatArray:
    a = np.asarray(v, dtype=np.float64).reshape(-1)
    if a.shape != (3,):
        raise ValueError(f"{name} must have three components")
    return a


def _scale_matrix(scale: ArrayLike) -> FloatArray:
    s = np.asarray(scale, dtype=np.float64)
    if s.shape == (3,):
        return np.diag(s)
    if s.shape == (3, 3):
        if not np.allclose(s, s.T):
            raise ValueError("scale matrix D must be symmetric")
        return s
    raise ValueError("scale must be 3 factors or a symmetric 3x3 matrix")


def external_field_teme(r_km: FloatArray, t_unix: FloatArray, amplitude_nT: float) -> FloatArray:
    """A simple unmodelled external field (nT, TEME).

    A uniform magnetospheric ring-current field of ``amplitude_nT`` opposite the dipole axis,
    plus a curl-free, local-time-dependent part of 40 % of that amplitude from the potential
    V = -k R (rho.s)(rho.d) (rho = r / 7000 km, s the Sun direction, d the dipole axis): it is
    not zero-mean over an orbit in the body frames, which makes it an error floor for every
    method that uses a field model.
    """
    if amplitude_nT == 0.0:
        return np.zeros_like(r_km)
    ecef_rows = teme_to_ecef_rows(t_unix)
    pole_teme = np.einsum("nji,j->ni", ecef_rows, _DIPOLE_POLE_ECEF)
    uniform = -amplitude_nT * pole_teme
    s_hat = sun_unit_teme(t_unix)
    rho = r_km / _EXT_REF_RADIUS_KM
    xs = np.einsum("ni,ni->n", rho, s_hat)[:, None]
    zd = np.einsum("ni,ni->n", rho, pole_teme)[:, None]
    # B = -grad V with V = -k (rho.s)(rho.d) R: exactly curl-free
    field_nT: FloatArray = uniform + 0.4 * amplitude_nT * (zd * s_hat + xs * pole_teme)
    return field_nT


def _mode_per_sample(t_rel_s: FloatArray, schedule: Sequence[ScheduleBlock]) -> NDArray[np.str_]:
    if len(schedule) == 1:
        return np.full(t_rel_s.shape, schedule[0].mode, dtype="<U16")
    durations = np.array([b.hours * 3600.0 for b in schedule])
    cycle = durations.sum()
    phase = np.mod(t_rel_s, cycle)
    edges = np.cumsum(durations)
    idx = np.searchsorted(edges, phase, side="right")
    labels = np.array([b.mode for b in schedule], dtype="<U16")
    modes: NDArray[np.str_] = labels[np.minimum(idx, len(schedule) - 1)]
    return modes


def _gap_mask(
    n: int, step_s: float, fraction: float, rng: np.random.Generator
) -> NDArray[np.bool_]:
    keep = np.ones(n, dtype=bool)
    if fraction <= 0:
        return keep
    target = round(fraction * n)
    removed = 0
    while removed < target:
        length = int(rng.uniform(300.0, 1500.0) / step_s) + 1
        start = int(rng.integers(0, max(1, n - length)))
        before = int((~keep[start : start + length]).sum())
        keep[start : start + length] = False
        removed += length - before
    return keep


def _orbit_tle(spec: SimulationSpec) -> Tle:
    """The spec's TLE, or a circular-ish orbit made from its altitude, inclination (default
    Sun-synchronous) and local time of the ascending node."""
    if spec.tle is not None:
        return spec.tle
    inc = spec.inclination_deg
    if inc is None:
        inc = sun_synchronous_inclination_deg(spec.altitude_km, spec.eccentricity)
    return make_tle(
        epoch_unix=spec.start_unix,
        altitude_km=spec.altitude_km,
        inclination_deg=inc,
        raan_deg=raan_for_ltan_deg(spec.start_unix, spec.ltan_hours),
        eccentricity=spec.eccentricity,
        name="MAGBIAS-SIM",
    )


def _truth(
    spec: SimulationSpec,
    tle: Tle,
    errors: tuple[FloatArray, FloatArray, FloatArray, FloatArray],
    bias_kept: FloatArray,
    t_kept: FloatArray,
) -> dict[str, Any]:
    """The truth record of a simulation; ``errors`` = (bias0, drift, D, mount)."""
    bias0, drift, d_matrix, mount = errors
    return {
        "bias_nT": bias0.tolist(),
        "drift_nT_per_day": drift.tolist(),
        "drift2_nT_per_day2": _vec3(spec.drift2_nT_per_day2, "drift2").tolist(),
        "regressors": _regressor_truth(spec),
        "time_shift_s": float(spec.time_shift_s),
        "bias_by_mode_nT": {k: _vec3(b, k).tolist() for k, b in spec.bias_by_mode_nT.items()},
        "bias_at_end_nT": bias_kept[-1].tolist(),
        "start": unix_to_iso(spec.start_unix),
        "end": unix_to_iso(float(t_kept[-1])),
        "frame": "magnetometer",
        "time_unit_drift": "day",
        "scale_matrix": d_matrix.tolist(),
        "mount": mount.tolist(),
        "noise_nT": spec.noise_nT,
        "external_nT": spec.external_nT,
        "storm": {
            "amplitude_nT": spec.storm_nT,
            "start_h": spec.storm_start_h,
            "hours": spec.storm_hours,
            "ramp_s": 3600.0,
        },
        "jitter_deg": spec.jitter_deg,
        "mtq_fraction": spec.mtq_fraction,
        "gap_fraction": spec.gap_fraction,
        "step_s": spec.step_s,
        "hours": spec.hours,
        "schedule": [{"mode": b.mode, "hours": b.hours} for b in spec.schedule],
        "tle": [tle.line1, tle.line2],
        "altitude_km": spec.altitude_km,
        "inclination_deg": tle.inclination_deg,
        "samples": int(t_kept.size),
        "seed": spec.seed,
    }


def _regressor_truth(spec: SimulationSpec) -> dict[str, Any]:
    """The regressor terms of the truth record: column -> coefficients (nT per unit) and the
    reference value at which the term is zero."""
    out: dict[str, Any] = {}
    if _has_temperature(spec):
        out["temperature"] = {
            "coefficients_nT_per_unit": _vec3(spec.temperature_coeff_nT_per_K, "K_T").tolist(),
            "reference": float(spec.temperature_mean_C),
            "amplitude": float(spec.temperature_amplitude_K),
        }
    if spec.battery_current_amplitude_A != 0.0:
        out["hk_battery_A"] = {
            "coefficients_nT_per_unit": _vec3(spec.battery_coeff_nT_per_A, "K_bat").tolist(),
            "reference": 0.0,
            "amplitude": float(spec.battery_current_amplitude_A),
        }
    if spec.mtq_current_column:
        out["hk_mtq_A"] = {
            "coefficients_nT_per_unit": (_MTQ_DIRECTION * spec.mtq_disturbance_nT).tolist(),
            "reference": 0.0,
        }
    return out


def _has_temperature(spec: SimulationSpec) -> bool:
    return spec.temperature_amplitude_K != 0.0 or bool(
        np.any(np.asarray(spec.temperature_coeff_nT_per_K, dtype=np.float64) != 0.0)
    )


def _housekeeping(
    spec: SimulationSpec, t: FloatArray, period_s: float
) -> tuple[FloatArray, dict[str, FloatArray], FloatArray | None]:
    """(N, 3) regressor part of the bias, the hk_* columns, and the temperature column."""
    phase = 2.0 * np.pi * (t - spec.start_unix) / period_s
    bias = np.zeros((t.size, 3))
    temperature = None
    if _has_temperature(spec):
        temperature = spec.temperature_mean_C + spec.temperature_amplitude_K * np.sin(phase)
        k_t = _vec3(spec.temperature_coeff_nT_per_K, "temperature_coeff_nT_per_K")
        bias += (temperature - spec.temperature_mean_C)[:, None] * k_t
    hk: dict[str, FloatArray] = {}
    if spec.battery_current_amplitude_A != 0.0:
        current = spec.battery_current_amplitude_A * np.tanh(3.0 * np.sin(phase + 1.0))
        bias += current[:, None] * _vec3(spec.battery_coeff_nT_per_A, "battery_coeff_nT_per_A")
        hk["hk_battery_A"] = current
    return bias, hk, temperature


def _measured_geometry(
    spec: SimulationSpec, tle: Tle, t: FloatArray, modes: NDArray[np.str_], jitter: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """(r, v, attitude rows, IGRF and external field in ECI) at the true measurement times
    t + time_shift_s; the jitter rotation is that of the tagged sample (jitter varies slowly
    against dt)."""
    tm = t + spec.time_shift_s
    r, v, ok = propagate([tle], tm)
    if not bool(np.all(ok)):
        raise ValueError("SGP4 failed for part of the simulated interval (orbit decayed?)")
    rows = lvlh_rows(r, v)  # EP attitude: body axes (rows) in ECI
    sp = modes == "sun"
    if np.any(sp):
        rows[sp] = sun_pointing_rows(r[sp], v[sp], sun_unit_teme(tm[sp]))
    rows = np.einsum("nij,njk->nik", jitter, rows)
    ext = external_field_teme(r, tm, spec.external_nT)
    storm = storm_amplitude_nT(spec, tm)
    if np.any(storm != 0.0):
        ext = ext + storm[:, None] * external_field_teme(r, tm, 1.0)
    return r, v, rows, igrf_teme(r, tm), ext


def storm_amplitude_nT(spec: SimulationSpec, t_unix: FloatArray) -> FloatArray:
    """The storm's addition to the external-field amplitude at each time (nT): ``storm_nT``
    inside the storm, with linear 1 h ramps at its start and end, 0 outside."""
    if spec.storm_nT == 0.0 or spec.storm_hours <= 0.0:
        return np.zeros(np.shape(t_unix))
    t0 = spec.start_unix + spec.storm_start_h * 3600.0
    t1 = t0 + spec.storm_hours * 3600.0
    ramp = min(3600.0, 0.5 * (t1 - t0))
    shape = np.clip(np.minimum(t_unix - t0, t1 - t_unix) / ramp, 0.0, 1.0)
    return np.asarray(spec.storm_nT * shape, dtype=np.float64)


def storm_indices(
    spec: SimulationSpec,
) -> tuple[tuple[FloatArray, FloatArray], tuple[FloatArray, FloatArray]]:
    """Kp (3-hourly) and Dst (hourly) series matching the simulation, stamped at the start of
    each interval, covering the whole simulated span: ``((t_kp, kp), (t_dst, dst))``.

    Dst of an hour = -(external_nT + the hour's mean storm amplitude), rounded to 1 nT (the
    uniform part of the simulated external field is what Dst measures); Kp = 1.0 (quiet) in
    3-h intervals without storm field, else min(9, 4 + peak storm amplitude / 50 nT), rounded
    to thirds.
    """
    hours = int(np.ceil(spec.hours))
    t_dst = spec.start_unix + 3600.0 * np.arange(hours, dtype=np.float64)
    fine = t_dst[:, None] + np.linspace(0.0, 3600.0, 61)[None, :]
    storm = storm_amplitude_nT(spec, fine.ravel()).reshape(fine.shape)
    dst = -np.round(spec.external_nT + storm.mean(axis=1))
    slots = int(np.ceil(hours / 3))
    t_kp = spec.start_unix + 3 * 3600.0 * np.arange(slots, dtype=np.float64)
    peak = np.zeros(slots)
    np.maximum.at(peak, np.arange(hours) // 3, storm.max(axis=1))
    kp = np.where(peak > 0.0, np.minimum(9.0, np.round(3 * (4.0 + peak / 50.0)) / 3), 1.0)
    return (t_kp, kp), (t_dst, np.asarray(dst, dtype=np.float64))


def _onboard(spec: SimulationSpec, t: FloatArray) -> FloatArray | None:
    """The bias subtracted on board per sample (N, 3), or None."""
    if spec.onboard_bias_nT is None:
        return None
    on = (t >= spec.onboard_from_unix)[:, None]
    return np.where(on, _vec3(spec.onboard_bias_nT, "onboard_bias_nT")[None, :], 0.0)


def simulate(spec: SimulationSpec) -> Simulation:
    """Simulate one stretch of telemetry with known truth (see the module docstring)."""
    rng = np.random.default_rng(spec.seed)
    mount = np.asarray(spec.mount, dtype=np.float64)
    d_matrix = _scale_matrix(spec.scale)
    bias0 = _vec3(spec.bias_nT, "bias_nT")
    drift = _vec3(spec.drift_nT_per_day, "drift_nT_per_day")
    if spec.step_s <= 0 or spec.hours <= 0:
        raise ValueError("hours and step_s must be > 0")
    tle = _orbit_tle(spec)
    n = max(int(np.floor(spec.hours * 3600.0 / spec.step_s + 1e-9)), 1)  # [start, end)
    t = spec.start_unix + np.arange(n, dtype=np.float64) * spec.step_s
    modes = _mode_per_sample(t - spec.start_unix, spec.schedule)
    jitter = np.broadcast_to(np.eye(3), (n, 3, 3))
    if spec.jitter_deg > 0:
        angles = rng.normal(0.0, spec.jitter_deg * DEG_TO_RAD, size=(n, 3))
        jitter = small_rotation_rows(angles)
    tagged = dataclasses.replace(spec, time_shift_s=0.0)
    r, v, rows, b_igrf_eci, b_ext_eci = _measured_geometry(tagged, tle, t, modes, jitter)
    rows_meas = rows
    if spec.time_shift_s != 0.0:
        _, _, rows_meas, b_igrf_eci, b_ext_eci = _measured_geometry(spec, tle, t, modes, jitter)
    to_mag = np.einsum("ji,njk->nik", mount, rows_meas)  # mount.T @ rows: ECI -> magnetometer
    field_igrf_mag = matvec(to_mag, b_igrf_eci)
    field_true_mag = field_igrf_mag + matvec(to_mag, b_ext_eci)

    days = (t - spec.start_unix) / SECONDS_PER_DAY
    drift_part = days[:, None] * drift + days[:, None] ** 2 * _vec3(spec.drift2_nT_per_day2, "d2")
    bias = bias0[None, :] + drift_part
    for label, b_mode in spec.bias_by_mode_nT.items():
        sel = modes == label
        bias[sel] = _vec3(b_mode, f"bias_by_mode_nT[{label}]") + drift_part[sel]
    reg_bias, hk, temperature = _housekeeping(spec, t, tle.period_s)
    bias = bias + reg_bias

    meas = field_true_mag @ (np.eye(3) + d_matrix).T + bias
    meas = meas + rng.normal(0.0, spec.noise_nT, size=(n, 3))

    mtq = rng.random(n) < spec.mtq_fraction
    current = np.zeros(n)
    if np.any(mtq):
        # a magnetorquer's residual field at the sensor: a fixed direction in the sensor frame
        # (coil geometry), of varying strength (the commanded dipole; current 0.5-1 A)
        current[mtq] = rng.uniform(0.5, 1.0, size=int(mtq.sum()))
        meas[mtq] += _MTQ_DIRECTION * spec.mtq_disturbance_nT * current[mtq, None]
    if spec.mtq_current_column:
        hk["hk_mtq_A"] = current
        bias = bias + current[:, None] * _MTQ_DIRECTION * spec.mtq_disturbance_nT

    keep = _gap_mask(n, spec.step_s, spec.gap_fraction, rng)
    quat = rows_to_quat_wxyz(np.transpose(rows, (0, 2, 1)))  # body -> ECI, as tagged
    meas = np.round(meas, 3)
    ob = _onboard(spec, t)
    if ob is not None:
        meas = np.round(meas - ob, 3)
    tm = Telemetry(
        time_unix=t[keep],
        b_nT=np.round(meas, 3)[keep],
        mode=modes[keep],
        quat_wxyz=quat[keep],
        r_km=r[keep],
        v_km_s=v[keep],
        mtq=mtq[keep],
        temperature_C=None if temperature is None else temperature[keep],
        hk={k: col[keep] for k, col in hk.items()},
        onboard_bias_nT=ob[keep] if ob is not None and spec.onboard_columns else None,
    )
    truth = _truth(spec, tle, (bias0, drift, d_matrix, mount), bias[keep], t[keep])
    return Simulation(
        telemetry=tm,
        tle=tle,
        truth=truth,
        bias_true_nT=bias[keep],
        field_true_nT=field_true_mag[keep],
        field_igrf_nT=field_igrf_mag[keep],
    )


def true_bias_at(truth: dict[str, Any], t_unix: float, mode: str | None = None) -> FloatArray:
    """The simulated bias (nT, magnetometer frame) at a time, from a truth dictionary."""
    from .timeutil import iso_to_unix

    start = iso_to_unix(truth["start"])
    b = np.asarray(truth["bias_nT"], dtype=np.float64)
    if mode is not None and mode in truth.get("bias_by_mode_nT", {}):
        b = np.asarray(truth["bias_by_mode_nT"][mode], dtype=np.float64)
    drift = np.asarray(truth["drift_nT_per_day"], dtype=np.float64)
    drift2 = np.asarray(truth.get("drift2_nT_per_day2", (0.0, 0.0, 0.0)), dtype=np.float64)
    days = (t_unix - start) / SECONDS_PER_DAY
    return np.asarray(b + drift * days + drift2 * days**2, dtype=np.float64)
