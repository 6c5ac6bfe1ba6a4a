"""CCSDS OMM in JSON, XML and KVN against the same TLE through SGP4; large catalogue numbers."""

from __future__ import annotations

import json

import numpy as np
import pytest

from calib_core import OmmError, parse_omm_text, parse_orbit_text, parse_tle, propagate
from tests.helpers.omm_samples import L1, L2, gp_json, omm_kvn, omm_xml


def _max_position_difference_km(a: object, b: object) -> float:
    tle = parse_tle(L1, L2)
    t = tle.epoch_unix + np.linspace(-43200.0, 86400.0, 193)
    r1, _, ok1 = propagate([a], t)  # type: ignore[list-item]
    r2, _, ok2 = propagate([b], t)  # type: ignore[list-item]
    assert ok1.all() and ok2.all()
    return float(np.max(np.linalg.norm(r1 - r2, axis=1)))


@pytest.mark.parametrize(
    "text",
    [json.dumps(gp_json()), json.dumps([gp_json()]), omm_xml(), omm_kvn()],
    ids=["json-object", "json-list", "xml", "kvn"],
)
def test_each_encoding_propagates_like_the_tle(text: str) -> None:
    (el,) = parse_omm_text(text)
    tle = parse_tle(L1, L2)
    assert el.norad_id == 25544 and el.element_set_no == 292 and el.name == "ISS (ZARYA)"
    # the TLE's epoch has 1e-8 day (0.9 ms) resolution, the OMM's 1 us
    assert el.epoch_unix == pytest.approx(tle.epoch_unix, abs=1e-3)
    # same mean elements: positions agree to metres over a day and a half (here < 5 mm)
    assert _max_position_difference_km(el, tle) < 5e-6
    # the exported TLE of a record carries the same elements
    assert el.line1[2:7] == "25544" and el.line2[8:16] == L2[8:16]


@pytest.mark.parametrize(("norad_id", "line1_id"), [(270001, "T0001"), (1234567, "")])
def test_catalogue_numbers_beyond_five_digits(norad_id: int, line1_id: str) -> None:
    small = parse_omm_text(omm_kvn())[0]
    (big,) = parse_omm_text(omm_xml(norad_id))
    assert big.norad_id == norad_id
    assert big.line1[2:7] == line1_id  # Alpha-5 up to 339999, no TLE at all beyond
    # the number plays no part in the propagation
    assert _max_position_difference_km(big, small) == 0.0


def test_several_records_in_one_document() -> None:
    second = gp_json(ELEMENT_SET_NO=293, EPOCH="2008-09-21T12:00:00")
    sets = parse_omm_text(json.dumps([gp_json(), second]))
    assert [s.element_set_no for s in sets] == [292, 293]
    kvn = parse_omm_text(omm_kvn() + omm_kvn(270001))
    assert [s.norad_id for s in kvn] == [25544, 270001]


@pytest.mark.parametrize(
    ("record", "field"),
    [
        (gp_json(MEAN_MOTION=None), "MEAN_MOTION"),
        (gp_json(ECCENTRICITY="abc"), "ECCENTRICITY"),
        (gp_json(ECCENTRICITY=1.5), "ECCENTRICITY"),
        (gp_json(EPOCH="yesterday"), "EPOCH"),
        (gp_json(NORAD_CAT_ID="x1"), "NORAD_CAT_ID"),
        (gp_json(REF_FRAME="GCRF"), "REF_FRAME"),
        (gp_json(MEAN_ELEMENT_THEORY="DSST"), "MEAN_ELEMENT_THEORY"),
    ],
)
def test_malformed_records_name_the_field(record: dict[str, object], field: str) -> None:
    with pytest.raises(OmmError, match=field) as info:
        parse_omm_text(json.dumps(record))
    assert info.value.field == field


def test_malformed_documents() -> None:
    with pytest.raises(OmmError, match="OMM record 1: OMM field BSTAR") as info:
        parse_omm_text(json.dumps([gp_json(), gp_json(BSTAR="?")]))
    assert info.value.field == "[1].BSTAR"
    for bad in ("<ndm><omm>", "[]", "KEY WITHOUT EQUALS", "<ndm/>"):
        with pytest.raises(OmmError):
            parse_omm_text(bad)


def test_orbit_files_of_either_kind() -> None:
    assert parse_orbit_text(f"ISS\n{L1}\n{L2}\n")[0].name == "ISS"
    assert parse_orbit_text(omm_kvn())[0].norad_id == 25544
    assert parse_orbit_text(omm_xml(400000))[0].norad_id == 400000
