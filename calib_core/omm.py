"""CCSDS Orbit Mean-elements Messages (OMM, CCSDS 502.0-B-3) as SGP4 element sets.

Three encodings are read: JSON (CelesTrak's and Space-Track's GP records: one object or a list),
XML (NDM/OMM, through ``sgp4.omm.parse_xml``) and KVN (``KEY = value [unit]`` lines; a new record
starts at each ``CCSDS_OMM_VERS``). Every record is initialised with ``sgp4.omm.initialize``,
i.e. ``Satrec.sgp4init`` from the mean elements, never through a TLE string: catalogue numbers
beyond the TLE's five characters (and beyond Alpha-5's 339999, the largest ``sgp4init`` takes)
are carried by :attr:`OmmElements.catalog_number`; the number SGP4 sees plays no part in the
propagation.
"""

from __future__ import annotations

import datetime as _dt
import io
import json
import math
import re
import xml.etree.ElementTree as ET
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar

from sgp4 import exporter
from sgp4 import omm as sgp4_omm
from sgp4.api import Satrec

from .tle import Tle, TleError, parse_tle_text

__all__ = [
    "OmmElements",
    "OmmError",
    "parse_omm_json",
    "parse_omm_kvn",
    "parse_omm_records",
    "parse_omm_text",
    "parse_omm_xml",
    "parse_orbit_text",
]

#: the largest catalogue number ``Satrec.sgp4init`` accepts (Alpha-5 "Z9999")
_SGP4_MAX_SATNUM = 339999

#: mean-element fields every record must carry (CCSDS 502.0-B-3 table 4-3, SGP4 theory)
_REQUIRED = (
    "EPOCH",
    "MEAN_MOTION",
    "ECCENTRICITY",
    "INCLINATION",
    "RA_OF_ASC_NODE",
    "ARG_OF_PERICENTER",
    "MEAN_ANOMALY",
    "NORAD_CAT_ID",
    "BSTAR",
    "MEAN_MOTION_DOT",
)
#: optional fields and the value an absent one takes
_DEFAULTS = {
    "MEAN_MOTION_DDOT": "0",
    "CLASSIFICATION_TYPE": "U",
    "OBJECT_ID": "",
    "EPHEMERIS_TYPE": "0",
    "ELEMENT_SET_NO": "999",
    "REV_AT_EPOCH": "0",
}
_FLOATS = (
    "MEAN_MOTION",
    "ECCENTRICITY",
    "INCLINATION",
    "RA_OF_ASC_NODE",
    "ARG_OF_PERICENTER",
    "MEAN_ANOMALY",
    "BSTAR",
    "MEAN_MOTION_DOT",
    "MEAN_MOTION_DDOT",
)
_INTS = ("NORAD_CAT_ID", "EPHEMERIS_TYPE", "ELEMENT_SET_NO", "REV_AT_EPOCH")
_EPOCH_RE = re.compile(
    r"^(\d{4})-(\d{2})-(\d{2})T(\d{2}):(\d{2}):(\d{2})(\.\d+)?Z?$|^(\d{4})-(\d{3})T(\d{2}):(\d{2}):(\d{2})(\.\d+)?Z?$"
)


class OmmError(TleError):
    """A malformed OMM record; ``field`` names the offending keyword (or None for the whole)."""

    def __init__(self, message: str, field: str | None = None) -> None:
        super().__init__(message)
        self.field = field


@dataclass(frozen=True)
class OmmElements(Tle):
    """An element set from an OMM. ``line1``/``line2`` are the equivalent TLE when one can be
    written (catalogue numbers up to 339999, Alpha-5 above 99999), else empty strings."""

    catalog_number: int = 0
    element_set_no: int | None = None
    KIND: ClassVar[str] = "omm"
    fields: Mapping[str, str] = field(default_factory=dict, hash=False, compare=False)

    @property
    def norad_id(self) -> int:
        return self.catalog_number

    def to_json(self) -> dict[str, Any]:
        """The record as a CelesTrak GP JSON object (numbers as numbers)."""
        out: dict[str, Any] = {}
        for k, v in self.fields.items():
            if k in _INTS:
                out[k] = int(v)
            elif k in _FLOATS:
                out[k] = float(v)
            else:
                out[k] = v
        return out


def _epoch(value: str) -> str:
    """The epoch as ``YYYY-MM-DDTHH:MM:SS.ffffff`` (the form ``sgp4.omm`` reads), UTC."""
    m = _EPOCH_RE.match(value.strip())
    if m is None:
        raise OmmError(
            f"OMM field EPOCH: {value!r} is not an ISO time (YYYY-MM-DDThh:mm:ss[.f])", "EPOCH"
        )
    g = m.groups()
    try:
        if g[0] is not None:
            day = _dt.datetime(int(g[0]), int(g[1]), int(g[2]), int(g[3]), int(g[4]), int(g[5]))
            frac = g[6] or ""
        else:
            day = _dt.datetime(int(g[7]), 1, 1, int(g[9]), int(g[10]), int(g[11]))
            day += _dt.timedelta(days=int(g[8]) - 1)
            frac = g[12] or ""
    except ValueError as exc:
        raise OmmError(f"OMM field EPOCH: {exc}", "EPOCH") from None
    micro = round(float("0" + frac) * 1e6) if frac else 0
    day += _dt.timedelta(microseconds=micro)
    return day.strftime("%Y-%m-%dT%H:%M:%S.%f")


def _normalise(raw: Mapping[str, Any]) -> dict[str, str]:
    if not isinstance(raw, Mapping):
        raise OmmError("an OMM record must be an object of KEYWORD: value", None)
    fields = {str(k).strip().upper(): ("" if v is None else str(v).strip()) for k, v in raw.items()}
    for key in _REQUIRED:
        if not fields.get(key):
            raise OmmError(f"OMM field {key}: missing", key)
    for key, default in _DEFAULTS.items():
        if not fields.get(key):
            fields[key] = default
    theory = fields.get("MEAN_ELEMENT_THEORY", "SGP4").upper()
    if theory not in ("SGP4", "SGP/SGP4"):
        raise OmmError(
            f"OMM field MEAN_ELEMENT_THEORY: {theory!r} cannot be propagated with SGP4",
            "MEAN_ELEMENT_THEORY",
        )
    for key, want in (("REF_FRAME", "TEME"), ("TIME_SYSTEM", "UTC"), ("CENTER_NAME", "EARTH")):
        if key in fields and fields[key].upper() != want:
            raise OmmError(f"OMM field {key}: {fields[key]!r}, SGP4 elements need {want}", key)
    for key in _FLOATS:
        try:
            x = float(fields[key])
        except ValueError:
            raise OmmError(f"OMM field {key}: {fields[key]!r} is not a number", key) from None
        if not math.isfinite(x):
            raise OmmError(f"OMM field {key}: not finite", key)
    for key in _INTS:
        try:
            fields[key] = str(int(float(fields[key])))
        except ValueError:
            raise OmmError(f"OMM field {key}: {fields[key]!r} is not an integer", key) from None
    if int(fields["NORAD_CAT_ID"]) < 1:
        raise OmmError("OMM field NORAD_CAT_ID: must be positive", "NORAD_CAT_ID")
    if not 0.0 <= float(fields["ECCENTRICITY"]) < 1.0:
        raise OmmError("OMM field ECCENTRICITY: must lie in [0, 1)", "ECCENTRICITY")
    if not 0.0 <= float(fields["INCLINATION"]) <= 180.0:
        raise OmmError("OMM field INCLINATION: must lie in [0, 180] deg", "INCLINATION")
    if float(fields["MEAN_MOTION"]) <= 0.0:
        raise OmmError("OMM field MEAN_MOTION: must be positive (rev/day)", "MEAN_MOTION")
    fields["EPOCH"] = _epoch(fields["EPOCH"])
    return fields


def _elements(raw: Mapping[str, Any]) -> OmmElements:
    fields = _normalise(raw)
    catalog = int(fields["NORAD_CAT_ID"])
    sat = Satrec()
    init_fields = dict(fields)
    if catalog > _SGP4_MAX_SATNUM:
        init_fields["NORAD_CAT_ID"] = "0"
    sgp4_omm.initialize(sat, init_fields)
    if sat.error != 0:
        raise OmmError(f"OMM elements rejected by SGP4 (error code {sat.error})", None)
    line1 = line2 = ""
    if catalog <= _SGP4_MAX_SATNUM:
        line1, line2 = exporter.export_tle(sat)
    return OmmElements(
        line1=line1,
        line2=line2,
        satrec=sat,
        name=fields.get("OBJECT_NAME") or None,
        catalog_number=catalog,
        element_set_no=int(fields["ELEMENT_SET_NO"]),
        fields=fields,
    )


def parse_omm_records(records: Mapping[str, Any] | list[Any]) -> list[OmmElements]:
    """Element sets from decoded JSON: one OMM object or a non-empty list of them."""
    items = records if isinstance(records, list) else [records]
    if not items:
        raise OmmError("OMM: the list holds no record", None)
    out = []
    for i, item in enumerate(items):
        try:
            out.append(_elements(item))
        except OmmError as exc:
            if len(items) == 1:
                raise
            where = f"[{i}].{exc.field}" if exc.field else f"[{i}]"
            raise OmmError(f"OMM record {i}: {exc}", where) from None
    return out


def parse_omm(record: Mapping[str, Any] | str) -> OmmElements:
    """Exactly one OMM record: a decoded JSON object (or a one-element list), or a document
    in any encoding (:func:`parse_omm_text`)."""
    out = parse_omm_text(record) if isinstance(record, str) else parse_omm_records(dict(record))
    if len(out) != 1:
        raise OmmError(f"OMM: give exactly one record, not {len(out)}", None)
    return out[0]


def parse_omm_json(text: str) -> list[OmmElements]:
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise OmmError(f"OMM JSON could not be decoded: {exc}", None) from None
    return parse_omm_records(data)


def parse_omm_xml(text: str) -> list[OmmElements]:
    """Every ``segment`` of an NDM/OMM XML document (``sgp4.omm.parse_xml``)."""
    try:
        records = list(sgp4_omm.parse_xml(io.StringIO(text)))
    except ET.ParseError as exc:
        raise OmmError(f"OMM XML could not be parsed: {exc}", None) from None
    except AttributeError:  # a segment without metadata/meanElements/tleParameters
        raise OmmError(
            "OMM XML: each segment needs metadata, data/meanElements and data/tleParameters",
            None,
        ) from None
    if not records:
        raise OmmError("OMM XML holds no segment", None)
    return parse_omm_records(records)


def parse_omm_kvn(text: str) -> list[OmmElements]:
    """KVN records (``KEY = value``, units in brackets dropped, COMMENT lines ignored)."""
    records: list[dict[str, str]] = []
    current: dict[str, str] | None = None
    for n, line in enumerate(text.splitlines(), start=1):
        s = line.strip()
        if not s or s.startswith("COMMENT"):
            continue
        key, sep, value = s.partition("=")
        if not sep:
            raise OmmError(f"OMM KVN line {n}: expected KEYWORD = value", None)
        key = key.strip().upper()
        value = re.sub(r"\[[^\]]*\]\s*$", "", value).strip()
        if key == "CCSDS_OMM_VERS" or current is None:
            current = {}
            records.append(current)
        current[key] = value
    if not records:
        raise OmmError("OMM KVN holds no record", None)
    return parse_omm_records(list(records))


def parse_omm_text(text: str) -> list[OmmElements]:
    """An OMM in any of its encodings, told apart by the first character (``{``/``[``: JSON,
    ``<``: XML, else KVN)."""
    s = text.lstrip("\ufeff \t\r\n")
    if not s:
        raise OmmError("OMM: empty document", None)
    if s[0] in "{[":
        return parse_omm_json(s)
    if s[0] == "<":
        return parse_omm_xml(s)
    return parse_omm_kvn(s)


def parse_orbit_text(text: str) -> list[Tle]:
    """A TLE file (2- or 3-line sets) or an OMM (JSON, XML, KVN): the element sets in it."""
    s = text.lstrip("\ufeff \t\r\n")
    if s[:1] in ("{", "[", "<") or "CCSDS_OMM_VERS" in s or "MEAN_MOTION" in s:
        return list(parse_omm_text(s))
    return parse_tle_text(text)
