"""CCSDS OEM: reading (KVN, XML), interpolation, frames and time systems, writing, and the
estimators' use of an OEM, against SGP4 and an independent frame path (erfa, IAU-76/80)."""

from __future__ import annotations

import dataclasses

import erfa
import numpy as np
import pytest

from calib_core import (
    EstimationConfig,
    OemError,
    SimulationSpec,
    estimate,
    make_tle,
    oem_from_teme,
    parse_oem,
    propagate,
    simulate,
    write_oem_kvn,
)

T0 = 1_718_000_000.0  # 2024-06-10
OMEGA = 7.292115146706979e-5


@pytest.fixture(scope="module")
def orbit() -> dict[str, np.ndarray]:
    tle = make_tle(epoch_unix=T0, altitude_km=520.0, inclination_deg=97.5, raan_deg=40.0)
    tn = T0 + np.arange(0.0, 6 * 3600.0 + 1.0, 60.0)
    r, v, ok = propagate([tle], tn)
    assert ok.all()
    tq = T0 + 0.37 + np.arange(0.0, 6 * 3600.0 - 1.0, 7.0)
    rq, vq, _ = propagate([tle], tq)
    return {"tn": tn, "r": r, "v": v, "tq": tq, "rq": rq, "vq": vq}


def _jd(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    days = np.floor(t / 86400.0)
    return 2440587.5 + days, t / 86400.0 - days


def _rz(a: np.ndarray) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    m = np.zeros((a.size, 3, 3))
    m[:, 0, 0], m[:, 0, 1], m[:, 1, 0], m[:, 1, 1], m[:, 2, 2] = c, s, -s, c, 1.0
    return m


def _teme_to_eme2000_classical(t: np.ndarray, r: np.ndarray, v: np.ndarray):
    """Vallado's route, independent of calib_core: r_TOD = R3(−Eq_eq) r_TEME, then the
    IAU-76/80 precession-nutation back to the mean equator and equinox of J2000."""
    jd, fr = _jd(t)
    tt1, tt2 = erfa.taitt(*erfa.utctai(jd, fr))
    npm = erfa.pnm80(tt1, tt2)  # r_TOD = npm @ r_J2000
    to_tod = _rz(-erfa.eqeq94(tt1, tt2))
    m = np.einsum("nji,njk->nik", npm, to_tod)  # npm.T @ R3(-eqeq)
    return np.einsum("nij,nj->ni", m, r), np.einsum("nij,nj->ni", m, v)


def _teme_to_itrf_erfa(t: np.ndarray, r: np.ndarray, v: np.ndarray):
    """r_ITRF = R3(GMST82) r_TEME (erfa.gmst82, UT1 = UTC), v with −ω × r."""
    jd, fr = _jd(t)
    m = _rz(erfa.gmst82(jd, fr))
    ri = np.einsum("nij,nj->ni", m, r)
    vi = np.einsum("nij,nj->ni", m, v) - np.cross([0.0, 0.0, OMEGA], ri)
    return ri, vi


def _kvn(t_text: list[str], r: np.ndarray, v: np.ndarray, **meta: str) -> str:
    head = {
        "OBJECT_NAME": "SAT",
        "OBJECT_ID": "2024-001A",
        "CENTER_NAME": "EARTH",
        "REF_FRAME": "TEME",
        "TIME_SYSTEM": "UTC",
        "START_TIME": t_text[0],
        "STOP_TIME": t_text[-1],
        "INTERPOLATION": "LAGRANGE",
        "INTERPOLATION_DEGREE": "7",
    }
    head.update(meta)
    lines = ["CCSDS_OEM_VERS = 2.0", "CREATION_DATE = 2024-06-10T00:00:00", "ORIGINATOR = TEST"]
    lines += ["META_START", *(f"{k} = {val}" for k, val in head.items()), "META_STOP"]
    lines += [
        f"{e} " + " ".join(f"{x:.9f}" for x in (*ri, *vi))
        for e, ri, vi in zip(t_text, r, v, strict=True)
    ]
    return "\n".join(lines) + "\n"


def _iso(t: np.ndarray) -> list[str]:
    return [str(x) for x in np.round(t * 1e6).astype(np.int64).astype("datetime64[us]")]


@pytest.mark.parametrize(
    ("interp", "degree", "tol_m", "tol_mm_s"),
    [("LAGRANGE", 7, 0.05, 0.1), ("HERMITE", 5, 2.0, 100.0), ("LAGRANGE", 3, 20.0, 20.0)],
)
def test_teme_interpolation_matches_sgp4(orbit, interp, degree, tol_m, tol_mm_s) -> None:
    """60 s SGP4 states; degree-7 Lagrange reproduces SGP4 at 7 s to < 5 cm (measured 3 mm).
    Hermite's velocity is the derivative of the position polynomial, so SGP4's own r/v
    mismatch (~30 mm/s) shows in it."""
    text = _kvn(
        _iso(orbit["tn"]),
        orbit["r"],
        orbit["v"],
        INTERPOLATION=interp,
        INTERPOLATION_DEGREE=str(degree),
    )
    oem = parse_oem(text)
    r, v, ok = oem.state_teme(orbit["tq"])
    assert ok.all()
    assert np.abs(r - orbit["rq"]).max() * 1e3 < tol_m
    assert np.abs(v - orbit["vq"]).max() * 1e6 < tol_mm_s


def test_eme2000_and_itrf_files_convert_to_teme(orbit) -> None:
    """States written in EME2000 (classical IAU-76/80 route) and ITRF (erfa GMST82) come back
    as the SGP4 TEME states: EME2000 to the model difference between the IAU 2006/2000A pole
    and IAU-76/80 (< 5 m), ITRF to 1 cm."""
    tn = orbit["tn"]
    for frame, convert, tol_m, tol_mm_s in (
        ("EME2000", _teme_to_eme2000_classical, 5.0, 5.0),
        ("ITRF", _teme_to_itrf_erfa, 0.01, 0.01),
    ):
        r, v = convert(tn, orbit["r"], orbit["v"])
        oem = parse_oem(_kvn(_iso(tn), r, v, REF_FRAME=frame))
        rt, vt, ok = oem.state_teme(tn[5:-5])
        assert ok.all()
        assert np.abs(rt - orbit["r"][5:-5]).max() * 1e3 < tol_m, frame
        assert np.abs(vt - orbit["v"][5:-5]).max() * 1e6 < tol_mm_s, frame
    # GCRF differs from EME2000 by the frame bias only (< 23 mas: < 1 m at 7,000 km)
    r, v = _teme_to_eme2000_classical(tn, orbit["r"], orbit["v"])
    gcrf = parse_oem(_kvn(_iso(tn), r, v, REF_FRAME="GCRF")).state_teme(tn[5:-5])[0]
    assert np.abs(gcrf - orbit["r"][5:-5]).max() * 1e3 < 6.0


def test_time_systems_shift_by_leap_seconds(orbit) -> None:
    """The same states with TAI, GPS and TT epochs (TAI − UTC = 37 s in 2024)."""
    tn = orbit["tn"]
    want = parse_oem(_kvn(_iso(tn), orbit["r"], orbit["v"])).state_teme(orbit["tq"])[0]
    for ts, offset in (("TAI", 37.0), ("GPS", 18.0), ("TT", 69.184)):
        oem = parse_oem(_kvn(_iso(tn + offset), orbit["r"], orbit["v"], TIME_SYSTEM=ts))
        np.testing.assert_allclose(oem.segments[0].t_unix, tn, atol=1e-6)
        np.testing.assert_allclose(oem.state_teme(orbit["tq"])[0], want, atol=1e-9)


def test_xml_reads_like_kvn(orbit) -> None:
    tn, r, v = orbit["tn"][:20], orbit["r"][:20], orbit["v"][:20]
    epochs = _iso(tn)
    rows = "".join(
        f"<stateVector><EPOCH>{e}</EPOCH>"
        + "".join(
            f"<{n} units='km'>{x:.9f}</{n}>"
            for n, x in zip(("X", "Y", "Z", "X_DOT", "Y_DOT", "Z_DOT"), (*ri, *vi), strict=True)
        )
        + "</stateVector>"
        for e, ri, vi in zip(epochs, r, v, strict=True)
    )
    xml = (
        '<?xml version="1.0"?><oem id="CCSDS_OEM_VERS" version="2.0"><header>'
        "<CREATION_DATE>2024-06-10T00:00:00</CREATION_DATE><ORIGINATOR>T</ORIGINATOR></header>"
        "<body><segment><metadata><OBJECT_NAME>SAT</OBJECT_NAME><OBJECT_ID>2024-001A</OBJECT_ID>"
        "<CENTER_NAME>EARTH</CENTER_NAME><REF_FRAME>TEME</REF_FRAME><TIME_SYSTEM>UTC</TIME_SYSTEM>"
        f"<START_TIME>{epochs[0]}</START_TIME><STOP_TIME>{epochs[-1]}</STOP_TIME>"
        "<INTERPOLATION>HERMITE</INTERPOLATION><INTERPOLATION_DEGREE>5</INTERPOLATION_DEGREE>"
        f"</metadata><data><COMMENT>c</COMMENT>{rows}<covarianceMatrix><EPOCH>{epochs[0]}</EPOCH>"
        "</covarianceMatrix></data></segment></body></oem>"
    )
    a = parse_oem(xml)
    b = parse_oem(_kvn(epochs, r, v, INTERPOLATION="HERMITE", INTERPOLATION_DEGREE="5"))
    tq = tn[0] + np.linspace(0.0, tn[-1] - tn[0], 77)
    np.testing.assert_array_equal(a.state_teme(tq)[0], b.state_teme(tq)[0])
    bad = xml.replace("<Y_DOT units='km'>", "<Y_DOT units='km'>x", 1)
    with pytest.raises(OemError) as exc:
        parse_oem(bad)
    assert exc.value.field == "segment[1].stateVector[1].Y_DOT"


def test_write_round_trip(orbit) -> None:
    """write_oem_kvn -> parse_oem -> write_oem_kvn is the identity; states to 1e-9 km."""
    for frame in ("TEME", "EME2000", "ITRF"):
        oem = oem_from_teme(
            orbit["tn"],
            orbit["r"],
            orbit["v"],
            object_name="SAT",
            object_id="2024-001A",
            ref_frame=frame,
        )
        text = write_oem_kvn(oem)
        back = parse_oem(text)
        assert write_oem_kvn(back) == text
        seg, seg0 = back.segments[0], oem.segments[0]
        assert seg.ref_frame == frame
        np.testing.assert_allclose(seg.r_km, seg0.r_km, atol=1e-9)
        np.testing.assert_allclose(seg.t_unix, seg0.t_unix, atol=1e-6)
        r, _v, ok = back.state_teme(orbit["tq"])
        assert ok.all()
        assert np.abs(r - orbit["rq"]).max() < 5e-4  # 0.5 m (ITRF/EME2000 via erfa)


def test_coverage_and_useable_span(orbit) -> None:
    tn = orbit["tn"]
    e = _iso(tn)
    text = _kvn(e, orbit["r"], orbit["v"], USEABLE_START_TIME=e[10], USEABLE_STOP_TIME=e[20])
    oem = parse_oem(text)
    ok = oem.covers(np.array([tn[9], tn[10], tn[15] + 1.0, tn[20], tn[21], tn[-1] + 60.0]))
    assert ok.tolist() == [False, True, True, True, False, False]
    r, _v, ok = oem.state_teme(np.array([tn[0], tn[12]]))
    assert ok.tolist() == [False, True] and np.isnan(r[0]).all()


@pytest.mark.parametrize(
    ("edit", "line", "field"),
    [
        (lambda s: s.replace("REF_FRAME = TEME", "REF_FRAME = J2000"), 8, "REF_FRAME"),
        (lambda s: s.replace("CENTER_NAME = EARTH", "CENTER_NAME = MOON"), 7, "CENTER_NAME"),
        (lambda s: s.replace("TIME_SYSTEM = UTC", "TIME_SYSTEM = UT1"), 9, "TIME_SYSTEM"),
        (
            lambda s: s.replace("INTERPOLATION = LAGRANGE", "INTERPOLATION = SPLINE"),
            12,
            "INTERPOLATION",
        ),
        (lambda s: s.replace("OBJECT_ID = 2024-001A\n", ""), 4, "OBJECT_ID"),
        (lambda s: s.replace("META_STOP\n", ""), 14, "META_STOP"),
        (
            lambda s: s.replace("INTERPOLATION_DEGREE = 7", "INTERPOLATION_DEGREE = seven"),
            13,
            "INTERPOLATION_DEGREE",
        ),
    ],
)
def test_malformed_metadata_names_line_and_field(orbit, edit, line, field) -> None:
    text = edit(_kvn(_iso(orbit["tn"][:30]), orbit["r"][:30], orbit["v"][:30]))
    with pytest.raises(OemError) as exc:
        parse_oem(text)
    assert exc.value.field == field
    assert exc.value.line == line
    if line is not None:
        assert f"line {line}" in str(exc.value)


def test_malformed_data_lines(orbit) -> None:
    lines = _kvn(_iso(orbit["tn"][:30]), orbit["r"][:30], orbit["v"][:30]).splitlines()
    first = lines.index("META_STOP") + 1
    cases = {
        "X_DOT": [*lines[first + 3].split()[:4], "1.2.3", *lines[first + 3].split()[5:]],
        "data": lines[first + 3].split()[:5],
        "EPOCH": ["2024-13-01T00:00:00", *lines[first + 3].split()[1:]],
    }
    for field, tokens in cases.items():
        bad = lines.copy()
        bad[first + 3] = " ".join(tokens)
        with pytest.raises(OemError) as exc:
            parse_oem("\n".join(bad))
        assert (exc.value.line, exc.value.field) == (first + 4, field)
    swapped = lines.copy()
    swapped[first + 3], swapped[first + 4] = swapped[first + 4], swapped[first + 3]
    with pytest.raises(OemError, match="increase") as exc:
        parse_oem("\n".join(swapped))
    assert exc.value.line == first + 5


def test_estimate_with_oem_matches_tle() -> None:
    """The same simulated day estimated with the TLE and with an OEM of that TLE's SGP4
    states (EME2000, 60 s, Lagrange 7): biases agree to 1 % of sigma; the result says which
    source served the samples."""
    sim = simulate(SimulationSpec(start_unix=T0, hours=24.0, step_s=10.0, seed=3))
    tm = dataclasses.replace(sim.telemetry, r_km=None, v_km_s=None)
    t = np.arange(T0 - 600.0, T0 + 24 * 3600.0 + 600.0, 60.0)
    r, v, _ = propagate([sim.tle], t)
    oem = oem_from_teme(t, r, v, object_name="SIM", object_id="X", ref_frame="EME2000")
    oem = parse_oem(write_oem_kvn(oem), source="oem:7")
    cfg = EstimationConfig.from_dict({})
    with_tle = estimate(tm, [sim.tle], cfg, method="twostep")
    with_oem = estimate(tm, [sim.tle], cfg, method="twostep", oems=[oem])
    assert with_oem.valid_axes.all()
    diff = np.abs(with_oem.bias_nT - with_tle.bias_nT)
    assert (diff < 0.01 * with_tle.sigma_nT).all(), (diff, with_tle.sigma_nT)
    assert [s["source"] for s in with_oem.ephemeris_sources] == ["oem:7"]
    assert with_tle.ephemeris_sources[0]["source"].startswith("tle:")
    assert with_oem.to_dict()["ephemeris_sources"] == with_oem.ephemeris_sources
    assert with_oem.diagnostics.get("ephemeris", "oem") == "oem"


def test_oem_gap_falls_back_to_tle() -> None:
    """An OEM covering the first half: the rest comes from the TLE, in that order."""
    sim = simulate(SimulationSpec(start_unix=T0, hours=4.0, step_s=10.0, seed=5))
    tm = dataclasses.replace(sim.telemetry, r_km=None, v_km_s=None)
    t = np.arange(T0 - 600.0, T0 + 2 * 3600.0, 60.0)
    r, v, _ = propagate([sim.tle], t)
    oem = oem_from_teme(t, r, v, object_name="SIM", object_id="X")
    oem = parse_oem(write_oem_kvn(oem), source="oem:1")
    res = estimate(tm, [sim.tle], EstimationConfig.from_dict({}), "twostep", oems=[oem])
    spans = res.ephemeris_sources
    assert spans[0]["source"] == "oem:1"
    assert spans[1]["source"] == sim.tle.label
    assert spans[0]["to"] < spans[1]["from"]
    # the passes' own x..vz columns come first
    own = estimate(sim.telemetry, [sim.tle], EstimationConfig.from_dict({}), "twostep", oems=[oem])
    assert [s["source"] for s in own.ephemeris_sources] == ["telemetry"]
