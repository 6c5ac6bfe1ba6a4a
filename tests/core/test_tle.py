"""TLE and OMM parsing: checksums, error messages, multi-set files, OMM equivalence."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from calib_core import TleError, parse_omm, parse_tle, parse_tle_text, propagate
from calib_core.tle import tle_checksum

# ISS element set, as printed in Vallado et al. 2006 (AIAA 2006-6753) and many tutorials
L1 = "1 25544U 98067A   08264.51782528 -.00002182  00000-0 -11606-4 0  2927"
L2 = "2 25544  51.6416 247.4627 0006703 130.5360 325.0288 15.72125391563537"

# the same elements as a CCSDS OMM record in CelesTrak's JSON form (typed by hand from the TLE)
OMM = {
    "OBJECT_NAME": "ISS (ZARYA)",
    "OBJECT_ID": "1998-067A",
    "EPOCH": "2008-09-20T12:25:40.104192",
    "MEAN_MOTION": 15.72125391,
    "ECCENTRICITY": 0.0006703,
    "INCLINATION": 51.6416,
    "RA_OF_ASC_NODE": 247.4627,
    "ARG_OF_PERICENTER": 130.5360,
    "MEAN_ANOMALY": 325.0288,
    "EPHEMERIS_TYPE": 0,
    "CLASSIFICATION_TYPE": "U",
    "NORAD_CAT_ID": 25544,
    "ELEMENT_SET_NO": 292,
    "REV_AT_EPOCH": 56353,
    "BSTAR": -0.11606e-4,
    "MEAN_MOTION_DOT": -0.00002182,
    "MEAN_MOTION_DDOT": 0,
}


def test_checksums_of_a_published_tle() -> None:
    assert tle_checksum(L1) == 7 and tle_checksum(L2) == 7


def test_parse_fields() -> None:
    t = parse_tle(L1, L2)
    assert t.norad_id == 25544
    assert t.epoch_iso == "2008-09-20T12:25:40.104Z"
    assert t.inclination_deg == pytest.approx(51.6416)
    assert t.period_s == pytest.approx(86400.0 / 15.72125391, rel=1e-4)


@pytest.mark.parametrize(
    ("l1", "l2", "message"),
    [
        (L1[:-1] + "8", L2, "line 1: bad checksum 8 (computed 7)"),
        (L1, L2[:-1] + "0", "line 2: bad checksum"),
        (L1[:60], L2, "line 1 must be 69 characters"),
        (L2, L1, "line 1 must start with '1 '"),
        (L1, L2.replace("25544", "25545", 1)[:-1] + "8", "disagree on the catalogue number"),
    ],
)
def test_malformed_tles_are_refused_with_a_reason(l1: str, l2: str, message: str) -> None:
    with pytest.raises(TleError, match=re.escape(message)):
        parse_tle(l1, l2)


def test_tle_files_two_and_three_line() -> None:
    sets = parse_tle_text(f"ISS (ZARYA)\n{L1}\n{L2}\n\n{L1}\n{L2}\n")
    assert [s.name for s in sets] == ["ISS (ZARYA)", None]
    with pytest.raises(TleError, match="no element set"):
        parse_tle_text("just a name\n")
    with pytest.raises(TleError, match="line 1 is not part"):
        parse_tle_text(f"{L1}\n")


def test_omm_gives_the_same_orbit_as_the_tle() -> None:
    tle = parse_tle(L1, L2)
    omm = parse_omm(json.dumps([OMM]))
    assert omm.norad_id == 25544 and omm.name == "ISS (ZARYA)"
    t = tle.epoch_unix + np.linspace(0.0, 86400.0, 97)
    r1, v1, ok1 = propagate([tle], t)
    r2, v2, ok2 = propagate([omm], t)
    assert ok1.all() and ok2.all()
    # same mean elements: positions agree to well under a metre over a day
    assert np.max(np.linalg.norm(r1 - r2, axis=1)) < 1e-3  # km
    assert np.max(np.linalg.norm(v1 - v2, axis=1)) < 1e-6  # km/s


def test_bad_omm_is_refused() -> None:
    with pytest.raises(TleError, match="OMM"):
        parse_omm({"OBJECT_NAME": "X"})
