"""Bias estimates: submitting estimation jobs, storing their results (acceptance and the bias
change alert), the current bias and the history.

Conventions (docs/http.md, "Result fields"): vectors in the magnetometer frame, nT; ``epoch``
is the end of the data used and ``bias_nT`` is Delta(epoch). "Latest" always means the
greatest (epoch, id).

- An estimate is **accepted** when at least one axis is valid; only accepted estimates become
  current and correct data.
- **Current bias**, per axis: the value of the latest accepted estimate valid on that axis;
  an axis no accepted estimate determines carries the latest estimate's number, not valid.
- **Bias change alert**: an accepted estimate is flagged when, on an axis valid in both, its
  bias differs from the previous accepted estimate of the same method (the latest with an
  epoch not after its own, from another job) by more than ``k`` combined sigmas,
  ``|b - b_prev| > k * sqrt(sigma**2 + sigma_prev**2)``. Estimates of different methods are
  not compared with each other: their systematic errors differ (docs/methods.md), and one job of
  method "all" stores one estimate per method at the same epoch.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from app.db import queue
from app.db.jobs_models import Estimate, Job
from app.db.models import Pass, Spacecraft
from app.db.session import is_postgres
from app.db.types import utcnow
from app.errors import InvalidInputError, NotFoundError
from calib_core import SECONDS_PER_DAY, EstimateResult, unix_to_iso

from . import current, events
from . import history_json as history_text
from . import spacecraft as sc_svc

AXES = ("x", "y", "z")
METHOD_CHOICES = ("orbit_geometry", "twostep", "attitude_ls", "all")


# --------------------------------------------------------------------------------------------
# submitting


def latest_data_unix(session: Session, spacecraft_id: int) -> float | None:
    """End of the newest stored pass of a spacecraft (Unix s), None without passes."""
    v = session.execute(
        select(func.max(Pass.end_unix)).where(Pass.spacecraft_id == spacecraft_id)
    ).scalar_one_or_none()
    return None if v is None else float(v)


def estimation_params(
    *,
    config: dict[str, Any],
    method: str | None,
    from_unix: float,
    to_unix: float,
    trigger: str,
) -> dict[str, Any]:
    """The ``params`` of an estimation job (the full configuration is a snapshot)."""
    return {
        "method": method,
        "from_unix": float(from_unix),
        "to_unix": float(to_unix),
        "from": unix_to_iso(from_unix),
        "to": unix_to_iso(to_unix),
        "config": config,
        "trigger": trigger,
    }


def submit_estimation(
    session: Session,
    spacecraft_id: int,
    *,
    method: str | None,
    from_unix: float | None,
    to_unix: float | None,
    config_patch: dict[str, Any] | None,
    max_attempts: int,
) -> Job:
    """Validate an estimation request and enqueue its job.

    ``config_patch`` is merged (RFC 7396) over the stored configuration and validated (422
    naming the field). ``to`` defaults to the end of the newest stored pass (now without
    passes), ``from`` to ``to - lookback_days``. ``method`` None: the configuration's.
    """
    sc = sc_svc.get(session, spacecraft_id)
    merged = sc.config if config_patch is None else sc_svc.merge_patch(sc.config, config_patch)
    config = sc_svc.validate_config(merged)
    if method is not None and method not in METHOD_CHOICES:
        raise InvalidInputError(
            f"unknown method {method!r}; use one of {list(METHOD_CHOICES)}",
            errors=[{"field": "body.method", "message": "unknown method"}],
        )
    if to_unix is None:
        latest = latest_data_unix(session, spacecraft_id)
        to_unix = latest if latest is not None else utcnow().timestamp()
    if from_unix is None:
        from_unix = to_unix - float(config["estimation"]["lookback_days"]) * SECONDS_PER_DAY
    if not from_unix < to_unix:
        raise InvalidInputError(
            "'from' must be before 'to'",
            errors=[{"field": "body.from", "message": "must be before 'to'"}],
        )
    params = estimation_params(
        config=config, method=method, from_unix=from_unix, to_unix=to_unix, trigger="api"
    )
    return queue.enqueue(
        session,
        kind="estimation",
        spacecraft_id=spacecraft_id,
        params=params,
        max_attempts=max_attempts,
    )


# --------------------------------------------------------------------------------------------
# storing


def _finite(x: float | None) -> bool:
    return x is not None and math.isfinite(x)


def compare_bias(
    new: Estimate | EstimateResult, prev: Estimate, k_sigma: float
) -> tuple[bool, dict[str, Any]]:
    """The alert test of the module docstring. Returns (flagged, detail)."""
    if isinstance(new, EstimateResult):
        d = new.to_dict()
        bias, sigma, valid = d["bias_nT"], d["sigma_nT"], d["valid_axes"]
    else:
        bias, sigma, valid = new.bias_nT, new.sigma_nT, new.valid_axes
    diff_nT: list[float | None] = []
    diff_sigma: list[float | None] = []
    flagged_axes: list[str] = []
    for i, axis in enumerate(AXES):
        b1, b0, s1, s0 = bias[i], prev.bias_nT[i], sigma[i], prev.sigma_nT[i]
        if not (valid[i] and prev.valid_axes[i] and _finite(b1) and _finite(b0)):
            diff_nT.append(None)
            diff_sigma.append(None)
            continue
        assert b1 is not None and b0 is not None
        delta = float(b1) - float(b0)
        comb = math.hypot(
            s1 if s1 is not None and _finite(s1) else 0.0,
            s0 if s0 is not None and _finite(s0) else 0.0,
        )
        ratio = abs(delta) / comb if comb > 0 else (math.inf if delta != 0 else 0.0)
        diff_nT.append(delta)
        diff_sigma.append(ratio if math.isfinite(ratio) else None)
        if ratio > k_sigma:
            flagged_axes.append(axis)
    detail = {
        "previous_estimate_id": prev.id,
        "threshold_sigma": k_sigma,
        "difference_nT": diff_nT,
        "difference_sigma": diff_sigma,
        "axes": flagged_axes,
    }
    return bool(flagged_axes), detail


def previous_accepted(
    session: Session, spacecraft_id: int, method: str, epoch_unix: float, job_id: int | None
) -> Estimate | None:
    q = select(Estimate).where(
        Estimate.spacecraft_id == spacecraft_id,
        Estimate.accepted.is_(True),
        Estimate.method == method,
        Estimate.epoch_unix <= epoch_unix,
    )
    if job_id is not None:
        q = q.where((Estimate.job_id.is_(None)) | (Estimate.job_id != job_id))
    return session.execute(
        q.order_by(Estimate.epoch_unix.desc(), Estimate.id.desc()).limit(1)
    ).scalar_one_or_none()


def jsonable(value: Any) -> Any:
    """``value`` as strict JSON data: numpy scalars and arrays become Python numbers and lists,
    non-finite floats become null (PostgreSQL's json type has no NaN)."""
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def store_estimates(
    session: Session,
    spacecraft_id: int,
    job_id: int | None,
    results: Sequence[EstimateResult],
    *,
    alert_sigma: float,
) -> list[Estimate]:
    """Add one row per result (flushed, not committed), deciding acceptance and the alert.

    Serialised per spacecraft (PostgreSQL: row lock on the spacecraft; SQLite: the caller's
    writer transaction) so that two jobs finishing together compare against each other in
    order.
    """
    q = select(Spacecraft.id).where(Spacecraft.id == spacecraft_id)
    if is_postgres(session):
        q = q.with_for_update()
    if session.execute(q).scalar_one_or_none() is None:
        raise NotFoundError(f"spacecraft {spacecraft_id} not found")
    rows = []
    for r in results:
        d = jsonable(r.to_dict())
        accepted = bool(any(d["valid_axes"]))
        row = Estimate(
            spacecraft_id=spacecraft_id,
            job_id=job_id,
            method=r.method,
            epoch_unix=float(r.epoch_unix),
            valid_from_unix=float(r.valid_from_unix),
            valid_to_unix=float(r.valid_to_unix),
            bias_nT=d["bias_nT"],
            sigma_nT=d["sigma_nT"],
            valid_axes=d["valid_axes"],
            accepted=accepted,
            alert=False,
            alert_detail=None,
            result=d,
            created_at=utcnow(),
        )
        if accepted:
            prev = previous_accepted(session, spacecraft_id, r.method, r.epoch_unix, job_id)
            if prev is not None:
                row.alert, row.alert_detail = compare_bias(r, prev, alert_sigma)
        session.add(row)
        session.flush()
        rows.append(row)
    current.advance(session, spacecraft_id, rows)
    events.estimates_stored(session, spacecraft_id, rows)
    return rows


# --------------------------------------------------------------------------------------------
# reading


def estimate_summary(e: Any) -> dict[str, Any]:
    """One history row (from an Estimate or a row of the history columns)."""
    return {
        "id": e.id,
        "job_id": e.job_id,
        "method": e.method,
        "epoch": unix_to_iso(e.epoch_unix),
        "valid_from": unix_to_iso(e.valid_from_unix),
        "valid_to": unix_to_iso(e.valid_to_unix),
        "epoch_unix": e.epoch_unix,
        "bias_nT": e.bias_nT,
        "sigma_nT": e.sigma_nT,
        "valid_axes": e.valid_axes,
        "accepted": e.accepted,
        "alert": e.alert,
        "alert_detail": e.alert_detail,
        "created_at": unix_to_iso(e.created_at.timestamp()),
    }


def current_bias_versioned(
    session: Session, spacecraft_id: int
) -> tuple[dict[str, Any], tuple[object, ...]]:
    """(the current-bias document, a version that changes with it); one query over the
    ``current_bias`` slots (app.services.current) however long the history."""
    found = current.read_one(session, spacecraft_id)
    if found is None:
        sc_svc.get(session, spacecraft_id)
        raise NotFoundError(f"spacecraft {spacecraft_id} has no accepted estimate yet")
    return found


def current_bias(session: Session, spacecraft_id: int) -> dict[str, Any]:
    """The latest accepted estimate's result fields, with ``bias_nT``, ``sigma_nT`` and
    ``valid_axes`` composed per axis (module docstring) and ``axis_sources``."""
    return current_bias_versioned(session, spacecraft_id)[0]


#: the columns a history row shows (never the full ``result``)
_HISTORY_COLUMNS = history_text.HISTORY_COLUMNS


def _history_filter(
    session: Session,
    spacecraft_id: int,
    from_unix: float | None,
    to_unix: float | None,
    method: str | None,
) -> list[Any]:
    if from_unix is not None and to_unix is not None and from_unix > to_unix:
        raise InvalidInputError(
            "'from' is after 'to'",
            errors=[{"field": "query.from", "message": "must not be after 'to'"}],
        )
    sc_svc.get(session, spacecraft_id)
    where: list[Any] = [Estimate.spacecraft_id == spacecraft_id]
    if from_unix is not None:
        where.append(Estimate.epoch_unix >= from_unix)
    if to_unix is not None:
        where.append(Estimate.epoch_unix <= to_unix)
    if method is not None:
        where.append(Estimate.method == method)
    return where


def _page_where(
    session: Session,
    spacecraft_id: int,
    from_unix: float | None,
    to_unix: float | None,
    method: str | None,
    after: tuple[float, int] | None,
) -> list[Any]:
    where = _history_filter(session, spacecraft_id, from_unix, to_unix, method)
    if after is not None:
        where.append(
            (Estimate.epoch_unix > after[0])
            | ((Estimate.epoch_unix == after[0]) & (Estimate.id > after[1]))
        )
    return where


def history(
    session: Session,
    spacecraft_id: int,
    *,
    from_unix: float | None = None,
    to_unix: float | None = None,
    method: str | None = None,
    after: tuple[float, int] | None = None,
    limit: int | None = None,
    model_terms: bool = False,
) -> list[Any]:
    """Every estimate (accepted or not) with from <= epoch <= to, oldest first, as rows of the
    history columns. ``after`` (epoch, id): only rows after it in that order; ``limit``: at
    most that many. ``model_terms``: also the result's ``poly``, ``regressors``, ``scale``
    and ``time_shift_s`` (extracted in the database: the rest of ``result`` is not read)."""
    where = _page_where(session, spacecraft_id, from_unix, to_unix, method, after)
    cols: list[Any] = list(_HISTORY_COLUMNS)
    if model_terms:
        cols += [Estimate.result[k].label(k) for k in _MODEL_TERMS]
    q = select(*cols).where(*where).order_by(Estimate.epoch_unix, Estimate.id)
    if limit is not None:
        q = q.limit(limit)
    return list(session.execute(q).all())


def history_json(
    session: Session,
    spacecraft_id: int,
    *,
    from_unix: float | None = None,
    to_unix: float | None = None,
    method: str | None = None,
    after: tuple[float, int] | None = None,
    limit: int | None = None,
) -> tuple[bytes, tuple[float, int] | None]:
    """The rows of :func:`history` as a JSON list of :func:`estimate_summary` documents
    (app.services.history_json), and the cursor of the next page (None: no more rows)."""
    where = _page_where(session, spacecraft_id, from_unix, to_unix, method, after)
    rows = history_text.fetch(session, where, None if limit is None else limit + 1)
    if limit is None or len(rows) <= limit:
        return history_text.render(rows), None
    rows = rows[:limit]
    return history_text.render(rows), (float(rows[-1].epoch_unix), int(rows[-1].id))


def history_version(
    session: Session,
    spacecraft_id: int,
    *,
    from_unix: float | None = None,
    to_unix: float | None = None,
    method: str | None = None,
) -> tuple[int, int, int, str]:
    """(count, greatest id, sum of job ids, latest creation time) of the estimates a history
    query selects: they change whenever its answer does (estimates are only added, or lose
    their job; the creation time tells apart estimates stored under an id used before)."""
    where = _history_filter(session, spacecraft_id, from_unix, to_unix, method)
    n, top, jobs, created = session.execute(
        select(
            func.count(Estimate.id),
            func.coalesce(func.max(Estimate.id), 0),
            func.coalesce(func.sum(func.coalesce(Estimate.job_id, 0)), 0),
            func.max(Estimate.created_at),
        ).where(*where)
    ).one()
    return int(n), int(top), int(jobs), str(created)


HISTORY_CSV_COLUMNS = (
    "id",
    "job_id",
    "method",
    "epoch",
    "valid_from",
    "valid_to",
    "bias_x_nT",
    "bias_y_nT",
    "bias_z_nT",
    "sigma_x_nT",
    "sigma_y_nT",
    "sigma_z_nT",
    "valid_x",
    "valid_y",
    "valid_z",
    "accepted",
    "alert",
)


#: result fields of the full sensor model the history CSV adds (docs/http.md)
_MODEL_TERMS = ("poly", "regressors", "scale", "time_shift_s")
_D_TERMS = ("xx", "yy", "zz", "xy", "xz", "yz")
_D_INDEX = ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))


def _model_columns(names: Sequence[str]) -> list[str]:
    """The CSV columns after :data:`HISTORY_CSV_COLUMNS`: the degree, dt, D, then K of each
    regressor some row has (``names``, sorted)."""
    out = ["poly_degree", "poly_degree_selection", "time_shift_s", "time_shift_sigma_s"]
    out += ["time_shift_valid"]
    out += [f"D_{t}" for t in _D_TERMS] + [f"D_sigma_{t}" for t in _D_TERMS] + ["D_valid"]
    for n in names:
        out += [f"K_{n}_{a}" for a in "xyz"] + [f"K_{n}_sigma_{a}" for a in "xyz"]
        out += [f"K_{n}_valid_{a}" for a in "xyz"] + [f"K_{n}_reference"]
    return out


def _model_cells(e: Any, names: Sequence[str]) -> list[Any]:
    poly, ts, sc = e.poly or {}, e.time_shift_s or {}, e.scale
    regs = e.regressors or {}
    out: list[Any] = [poly.get("degree"), "auto" if poly.get("degree_selection") else "fixed"]
    out += [ts.get("value"), ts.get("sigma"), ts.get("valid")]
    if sc:
        out += [float(sc["matrix"][i][j]) for i, j in _D_INDEX]
        out += [float(sc["sigma"][i][j]) for i, j in _D_INDEX]
        out.append(all(bool(v) for row in sc["valid"] for v in row))
    else:
        out += [None] * 13
    for n in names:
        k = regs.get(n)
        if k is None:
            out += [None] * 10
            continue
        out += [float(v) for v in k["coefficients"]] + [float(v) for v in k["sigma"]]
        out += [bool(v) for v in k["valid"]] + [float(k["reference"])]
    return out


def _cell(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)
    return str(v)


def history_csv(rows: Sequence[Any]) -> bytes:
    """The history as CSV (one row per estimate; empty cell for a missing number). Rows
    selected with ``model_terms`` get the full-model columns after the fixed ones."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    terms = bool(rows) and hasattr(rows[0], "scale")
    names = sorted({n for e in rows for n in (e.regressors or {})}) if terms else []
    w.writerow([*HISTORY_CSV_COLUMNS, *(_model_columns(names) if terms else [])])
    for e in rows:
        extra = _model_cells(e, names) if terms else []
        w.writerow(
            [
                _cell(x)
                for x in (
                    e.id,
                    e.job_id,
                    e.method,
                    unix_to_iso(e.epoch_unix),
                    unix_to_iso(e.valid_from_unix),
                    unix_to_iso(e.valid_to_unix),
                    *e.bias_nT,
                    *e.sigma_nT,
                    *(bool(v) for v in e.valid_axes),
                    bool(e.accepted),
                    bool(e.alert),
                    *extra,
                )
            ]
        )
    return buf.getvalue().encode()


def alert_counts(session: Session) -> list[tuple[int, int]]:
    """(spacecraft_id, number of flagged estimates) for every spacecraft."""
    rows = session.execute(
        select(Spacecraft.id, func.count(Estimate.id))
        .outerjoin(Estimate, (Estimate.spacecraft_id == Spacecraft.id) & Estimate.alert.is_(True))
        .group_by(Spacecraft.id)
        .order_by(Spacecraft.id)
    ).all()
    return [(int(a), int(b)) for a, b in rows]
