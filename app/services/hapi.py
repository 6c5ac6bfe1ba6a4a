"""HAPI 3.1 (Heliophysics Application Programmer's Interface) over the stored passes.

Per spacecraft three datasets (ids ``{name}/mag_raw``, ``{name}/mag_corrected``,
``{name}/bias``), each with the time parameter ``Time`` (HAPI ``isotime``, millisecond,
``2026-03-20T00:00:00.000Z``) and magnetometer-frame vectors in nT:

- ``mag_raw``: ``B_raw`` [3], the uploaded field;
- ``mag_corrected``: ``B_corrected`` [3], the rules and terms of :mod:`app.services.corrected`
  (the same numbers as ``GET /corrected``; raw - Delta(t) with ``estimation.correction: bias``);
  the data response carries the ``X-Magbias-*`` headers of ``/corrected`` and, with a header,
  ``x_magbias_applied`` (the applied estimates and terms);
- ``bias``: ``bias`` [3] = raw - corrected (Delta(t) with ``correction: bias``) at each sample
  and ``bias_valid`` [3] (1 where an accepted estimate valid on that axis applies, 0 where the
  axis is left uncorrected and ``bias`` is 0).

Requests follow HAPI 3.1: ``dataset``/``start``/``stop`` (and the 2.x names ``id``/
``time.min``/``time.max``), ``start`` inclusive, ``stop`` exclusive; errors carry a HAPI
status code (:class:`HapiError`). This module knows datasets and requests; the encoders are
:mod:`app.products.hapi`.
"""

from __future__ import annotations

import datetime as _dt
import re
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from sqlalchemy import func, select
from sqlalchemy.orm import Session, sessionmaker

from app.db.models import Pass, Spacecraft
from calib_core import FloatArray, unix_to_iso

from . import corrected as corr_svc
from . import scopes

HAPI_VERSION = "3.1"
FORMATS = ("csv", "binary", "json")
KINDS = ("mag_raw", "mag_corrected", "bias")
TIME_LENGTH = 24  # 2026-03-20T00:00:00.000Z

MESSAGES = {
    1200: "OK",
    1201: "OK - no data for time range",
    1400: "Bad request - user input error",
    1401: "Bad request - unknown API parameter name",
    1402: "Bad request - error in start time",
    1403: "Bad request - error in stop time",
    1404: "Bad request - start time equal to or after stop time",
    1405: "Bad request - time outside valid range",
    1406: "Bad request - unknown dataset id",
    1407: "Bad request - unknown dataset parameter",
    1409: "Bad request - unsupported output format",
    1410: "Bad request - unsupported include value",
    1411: "Bad request - out of order or duplicate parameters",
    1500: "Internal server error",
}
_HTTP = {1406: 404, 1407: 404, 1500: 500}


class HapiError(Exception):
    """A request HAPI answers with a status code other than 1200/1201."""

    def __init__(self, code: int, detail: str = "", http_status: int | None = None) -> None:
        super().__init__(detail or MESSAGES[code])
        self.code = code
        self.detail = detail
        self.http_status = http_status or _HTTP.get(code, 400)


def status(code: int, detail: str = "") -> dict[str, Any]:
    message = MESSAGES[code] + (f": {detail}" if detail else "")
    return {"code": code, "message": message}


def envelope(code: int = 1200, detail: str = "", **members: Any) -> dict[str, Any]:
    return {"HAPI": HAPI_VERSION, "status": status(code, detail), **members}


@dataclass(frozen=True)
class Parameter:
    name: str
    type: str  # double | integer
    units: str | None
    description: str
    labels: tuple[str, str, str]

    def info(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "type": self.type,
            "units": self.units,
            "fill": None,
            "size": [3],
            "label": list(self.labels),
            "description": self.description,
        }


TIME_INFO = {
    "name": "Time",
    "type": "isotime",
    "units": "UTC",
    "fill": None,
    "length": TIME_LENGTH,
    "description": "sample time, UTC",
}

_VEC = "magnetometer frame (the frame of the uploaded bx, by, bz)"
PARAMETERS: dict[str, tuple[Parameter, ...]] = {
    "mag_raw": (Parameter("B_raw", "double", "nT", f"raw field, {_VEC}", ("Bx", "By", "Bz")),),
    "mag_corrected": (
        Parameter(
            "B_corrected",
            "double",
            "nT",
            f"corrected field (I + D)^-1 (raw - Delta(t) - K (h - h_ref)), the terms "
            f"estimation.correction applies (bias: raw - Delta(t)), {_VEC}",
            ("Bx", "By", "Bz"),
        ),
    ),
    "bias": (
        Parameter(
            "bias",
            "double",
            "nT",
            f"applied correction raw - corrected (Delta(t) with correction bias), {_VEC}; "
            "0 where not valid",
            ("Delta_x", "Delta_y", "Delta_z"),
        ),
        Parameter(
            "bias_valid",
            "integer",
            None,
            "1: an accepted estimate valid on the axis applies; 0: the axis is uncorrected",
            ("valid_x", "valid_y", "valid_z"),
        ),
    ),
}
TITLES = {
    "mag_raw": "raw magnetometer field",
    "mag_corrected": "bias-corrected magnetometer field",
    "bias": "applied magnetometer bias Delta(t) with validity flags",
}


@dataclass(frozen=True)
class Dataset:
    id: str
    kind: str
    spacecraft_id: int
    spacecraft_name: str
    start_unix: float
    stop_unix: float


def _spans(session: Session, ids: list[int]) -> dict[int, tuple[float, float]]:
    rows = session.execute(
        select(Pass.spacecraft_id, func.min(Pass.start_unix), func.max(Pass.end_unix))
        .where(Pass.spacecraft_id.in_(ids))
        .group_by(Pass.spacecraft_id)
    ).all()
    return {int(r[0]): (float(r[1]), float(r[2])) for r in rows}


def _created(sc: Spacecraft) -> float:
    t = sc.created_at
    return (t if t.tzinfo else t.replace(tzinfo=_dt.UTC)).timestamp()


def datasets(session: Session, principal: Any, name: str | None = None) -> list[Dataset]:
    """The datasets the caller may see (of one spacecraft name when given). A spacecraft
    without passes spans its creation instant."""
    q = select(Spacecraft).order_by(Spacecraft.name)
    if name is not None:
        q = q.where(Spacecraft.name == name)
    scs = [s for s in session.execute(q).scalars() if scopes.visible(principal, s.id)]
    spans = _spans(session, [s.id for s in scs])
    out = []
    for sc in scs:
        lo, hi = spans.get(sc.id, (_created(sc), _created(sc)))
        for kind in KINDS:
            out.append(Dataset(f"{sc.name}/{kind}", kind, sc.id, sc.name, lo, hi))
    return out


def find_dataset(session: Session, principal: Any, dataset_id: str) -> Dataset:
    name, _, kind = dataset_id.rpartition("/")
    if not name or kind not in KINDS:
        raise HapiError(
            1406, f"{dataset_id!r}; ids are NAME/mag_raw, NAME/mag_corrected, NAME/bias"
        )
    for ds in datasets(session, principal, name):
        if ds.kind == kind:
            return ds
    raise HapiError(1406, repr(dataset_id))


def select_parameters(kind: str, text: str | None) -> tuple[Parameter, ...]:
    """The parameters named in ``parameters=`` (all when absent or empty), in dataset order;
    ``Time`` may be named and is always sent."""
    every = PARAMETERS[kind]
    if text is None or text.strip() == "":
        return every
    names = [n.strip() for n in text.split(",")]
    known = ["Time", *(p.name for p in every)]
    unknown = [n for n in names if n not in known]
    if unknown:
        raise HapiError(1407, f"{unknown}; this dataset has {known}")
    order = [known.index(n) for n in names]
    if order != sorted(set(order)):
        raise HapiError(1411, f"give them once each, in the order {known}")
    return tuple(p for p in every if p.name in names)


def info(ds: Dataset, params: tuple[Parameter, ...]) -> dict[str, Any]:
    return envelope(
        parameters=[TIME_INFO, *(p.info() for p in params)],
        startDate=unix_to_iso(ds.start_unix),
        stopDate=unix_to_iso(ds.stop_unix),
        description=f"{TITLES[ds.kind]} of spacecraft {ds.spacecraft_name}",
        x_spacecraft_id=ds.spacecraft_id,
    )


_HAPI_TIME = re.compile(
    r"^(\d{4})-(?:(\d{2})-(\d{2})|(\d{3}))"
    r"(?:T(\d{2})(?::(\d{2})(?::(\d{2})(?:\.(\d{1,9}))?)?)?)?Z?$"
)


def parse_time(text: str, code: int) -> float:
    """HAPI restricted ISO 8601 (``YYYY-MM-DD`` or ``YYYY-DDD``, optional ``Thh[:mm[:ss[.f]]]``,
    optional ``Z``) to Unix seconds; HapiError ``code`` (1402 start, 1403 stop) otherwise."""
    m = _HAPI_TIME.match(text.strip())
    if m is None:
        raise HapiError(code, f"{text!r} is not a HAPI time (2026-03-20T00:00:00.000Z)")
    y, mo, d, doy, hh, mi, ss, frac = m.groups()
    try:
        if doy is not None:
            if not 1 <= int(doy) <= 366:
                raise ValueError("day of year out of range")
            day = _dt.datetime(int(y), 1, 1, tzinfo=_dt.UTC) + _dt.timedelta(days=int(doy) - 1)
            if day.year != int(y):
                raise ValueError("day of year out of range")
        else:
            day = _dt.datetime(int(y), int(mo), int(d), tzinfo=_dt.UTC)
        h, mn, s = int(hh or 0), int(mi or 0), int(ss or 0)
        if h > 23 or mn > 59 or s > 60:
            raise ValueError("time of day out of range")
    except ValueError as exc:
        raise HapiError(code, f"{text!r}: {exc}") from None
    return day.timestamp() + 3600 * h + 60 * mn + s + (float("0." + frac) if frac else 0.0)


@dataclass(frozen=True)
class DataRequest:
    dataset: Dataset
    parameters: tuple[Parameter, ...]
    start_unix: float
    stop_unix: float
    format: str
    header: bool


_NAMES = {"dataset": "id", "start": "time.min", "stop": "time.max"}
_ALLOWED = {
    "dataset",
    "id",
    "start",
    "time.min",
    "stop",
    "time.max",
    "parameters",
    "format",
    "include",
}


def _one(query: Mapping[str, str], name: str, required: bool = True) -> str | None:
    new, old = query.get(name), query.get(_NAMES[name])
    if new is not None and old is not None:
        raise HapiError(1400, f"give {name!r} or {_NAMES[name]!r}, not both")
    value = new if new is not None else old
    if value is None and required:
        code = {"dataset": 1400, "start": 1402, "stop": 1403}[name]
        raise HapiError(code, f"the query parameter {name!r} is required")
    return value


def check_query_names(query: Mapping[str, str], allowed: set[str]) -> None:
    unknown = sorted(set(query) - allowed)
    if unknown:
        raise HapiError(1401, f"{unknown}; allowed: {sorted(allowed)}")


def dataset_of(session: Session, principal: Any, query: Mapping[str, str]) -> Dataset:
    ds_id = _one(query, "dataset")
    assert ds_id is not None
    return find_dataset(session, principal, ds_id)


def data_request(session: Session, principal: Any, query: Mapping[str, str]) -> DataRequest:
    check_query_names(query, _ALLOWED)
    ds = dataset_of(session, principal, query)
    params = select_parameters(ds.kind, query.get("parameters"))
    start = parse_time(str(_one(query, "start")), 1402)
    stop = parse_time(str(_one(query, "stop")), 1403)
    if start >= stop:
        raise HapiError(1404, f"start {unix_to_iso(start)} is not before stop {unix_to_iso(stop)}")
    if start > ds.stop_unix or stop <= ds.start_unix:
        raise HapiError(
            1405,
            f"the dataset spans {unix_to_iso(ds.start_unix)} to {unix_to_iso(ds.stop_unix)}",
        )
    fmt = query.get("format") or "csv"
    if fmt not in FORMATS:
        raise HapiError(1409, f"{fmt!r}; formats: {list(FORMATS)}")
    include = query.get("include")
    if include not in (None, "", "header"):
        raise HapiError(1410, f"{include!r}; only include=header")
    return DataRequest(ds, params, start, stop, fmt, include == "header")


Columns = dict[str, NDArray[Any]]


def plan(session: Session, req: DataRequest) -> corr_svc.CorrectionPlan:
    return corr_svc.plan_correction(
        session, req.dataset.spacecraft_id, req.start_unix, req.stop_unix
    )


def iter_columns(
    factory: sessionmaker[Session], plan: corr_svc.CorrectionPlan, req: DataRequest
) -> Iterator[tuple[FloatArray, Columns]]:
    """(time, {parameter: (n, 3) values}) chunk by chunk over start <= t < stop."""
    names = {p.name for p in req.parameters}
    for t, raw, corr, mode in corr_svc.iter_chunks(factory, plan):
        keep = t < req.stop_unix
        if not keep.all():
            t, raw, corr, mode = t[keep], raw[keep], corr[keep], mode[keep]
        if t.shape[0] == 0:
            continue
        cols: Columns = {}
        if "B_raw" in names:
            cols["B_raw"] = raw
        if "B_corrected" in names:
            cols["B_corrected"] = corr
        if "bias" in names:
            cols["bias"] = raw - corr
        if "bias_valid" in names:
            cols["bias_valid"] = plan.applied_mask(t, mode).astype(np.int32)
        yield t, cols
