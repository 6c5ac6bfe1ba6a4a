"""One ISS element set in every OMM encoding, typed from the TLE of Vallado et al. 2006."""

from __future__ import annotations

from typing import Any

L1 = "1 25544U 98067A   08264.51782528 -.00002182  00000-0 -11606-4 0  2927"
L2 = "2 25544  51.6416 247.4627 0006703 130.5360 325.0288 15.72125391563537"

META = {
    "OBJECT_NAME": "ISS (ZARYA)",
    "OBJECT_ID": "1998-067A",
    "CENTER_NAME": "EARTH",
    "REF_FRAME": "TEME",
    "TIME_SYSTEM": "UTC",
    "MEAN_ELEMENT_THEORY": "SGP4",
}
MEAN = {
    "EPOCH": "2008-09-20T12:25:40.104192",
    "MEAN_MOTION": 15.72125391,
    "ECCENTRICITY": 0.0006703,
    "INCLINATION": 51.6416,
    "RA_OF_ASC_NODE": 247.4627,
    "ARG_OF_PERICENTER": 130.5360,
    "MEAN_ANOMALY": 325.0288,
}
TLE_PARAMS = {
    "EPHEMERIS_TYPE": 0,
    "CLASSIFICATION_TYPE": "U",
    "NORAD_CAT_ID": 25544,
    "ELEMENT_SET_NO": 292,
    "REV_AT_EPOCH": 56353,
    "BSTAR": -0.11606e-4,
    "MEAN_MOTION_DOT": -0.00002182,
    "MEAN_MOTION_DDOT": 0,
}


def gp_json(**changes: Any) -> dict[str, Any]:
    """CelesTrak GP JSON object; ``changes`` replace fields (None removes one)."""
    out: dict[str, Any] = {**META, **MEAN, **TLE_PARAMS}
    for k, v in changes.items():
        if v is None:
            out.pop(k, None)
        else:
            out[k] = v
    return out


def omm_xml(norad_id: int = 25544) -> str:
    def block(tag: str, d: dict[str, Any]) -> str:
        return f"<{tag}>" + "".join(f"<{k}>{v}</{k}>" for k, v in d.items()) + f"</{tag}>"

    params = {**TLE_PARAMS, "NORAD_CAT_ID": norad_id}
    return (
        '<?xml version="1.0" encoding="UTF-8"?>\n'
        '<ndm xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance">'
        '<omm id="CCSDS_OMM_VERS" version="2.0"><header><CREATION_DATE>2008-09-20T13:00:00'
        "</CREATION_DATE><ORIGINATOR>TEST</ORIGINATOR></header><body><segment>"
        + block("metadata", META)
        + "<data>"
        + block("meanElements", MEAN)
        + block("tleParameters", params)
        + "</data></segment></body></omm></ndm>\n"
    )


def omm_kvn(norad_id: int = 25544) -> str:
    units = {"MEAN_MOTION": " [rev/day]", "INCLINATION": " [deg]", "RA_OF_ASC_NODE": " [deg]"}
    lines = ["CCSDS_OMM_VERS = 2.0", "COMMENT typed from a TLE", "CREATION_DATE = 2008-09-20T13:00"]
    lines += ["ORIGINATOR = TEST"]
    lines += [f"{k} = {v}" for k, v in META.items()]
    lines += [f"{k} = {v}{units.get(k, '')}" for k, v in MEAN.items()]
    lines += [f"{k} = {v}" for k, v in {**TLE_PARAMS, "NORAD_CAT_ID": norad_id}.items()]
    return "\n".join(lines) + "\n"
