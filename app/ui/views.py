"""What the dashboard pages show, read through the service layer (plus two narrow read queries
that load only the columns a page needs).

Conventions: bias and sigma in the magnetometer frame, nT; times Unix seconds UTC, shown as
``YYYY-MM-DD HH:MM UTC``. The current bias is :func:`app.services.estimates.current_bias`
(per axis, the latest accepted estimate valid on that axis).
"""

from __future__ import annotations

import math
from collections.abc import Collection
from dataclasses import dataclass, field
from typing import Any, cast

import numpy as np
from sqlalchemy import func, select
from sqlalchemy.orm import Session, sessionmaker

from app.db.jobs_models import Estimate, Job
from app.db.models import Pass, Spacecraft, TleRecord
from app.db.queue import API_STATUS, list_jobs
from app.db.types import utcnow
from app.errors import InvalidInputError, NotFoundError
from app.services import estimates as est_svc
from app.services import passes as pass_svc
from app.services import series as series_svc
from app.services import spacecraft as sc_svc
from app.services import stale as stale_svc
from calib_core import SECONDS_PER_DAY, iso_to_unix, unix_to_iso

from . import fleet_data, plots, residual_plot

#: window lengths offered on the spacecraft page (days)
WINDOW_DAYS = (7, 30, 90, 365)
DEFAULT_WINDOW_DAYS = 30
#: beyond this many samples in the window, the mode timeline uses the passes' mode lists
MAX_TIMELINE_SAMPLES = 1_000_000
MAX_TIMELINE_SEGMENTS = 5_000
RECENT_JOBS = 12


def fmt_time(t_unix: float | None) -> str:
    """``2026-03-20 06:00 UTC`` (empty for None)."""
    if t_unix is None or not math.isfinite(t_unix):
        return ""
    iso = unix_to_iso(t_unix, "minutes")
    return f"{iso[:10]} {iso[11:16]} UTC"


def fmt_age(t_unix: float | None, now_unix: float) -> str:
    """How long ago, in the largest sensible unit (``3 h ago``, ``2.5 d ago``)."""
    if t_unix is None or not math.isfinite(t_unix):
        return ""
    d = now_unix - t_unix
    if d < 0:
        return "in the future"
    if d < 90:
        return "just now"
    if d < 5400:
        return f"{d / 60:.0f} min ago"
    if d < 2 * SECONDS_PER_DAY:
        return f"{d / 3600:.0f} h ago"
    return f"{d / SECONDS_PER_DAY:.1f} d ago"


def fmt_nT(v: float | None, digits: int = 1) -> str:
    if v is None or not math.isfinite(v):
        return "–"
    return f"{v:,.{digits}f}".replace(",", "\u2009")


@dataclass
class AxisValue:
    axis: str
    bias_nT: float | None
    sigma_nT: float | None
    valid: bool
    #: the estimate the axis comes from (valid axes only)
    source: dict[str, Any] | None = None

    @property
    def text(self) -> str:
        return f"{fmt_nT(self.bias_nT)} ± {fmt_nT(self.sigma_nT)}"


@dataclass
class FleetRow:
    id: int
    name: str
    norad_id: int
    method: str
    axes: list[AxisValue]
    epoch_unix: float | None
    last_pass_unix: float | None
    passes: int
    alert: bool
    #: the newest job is queued or running
    busy: bool = False
    states: list[tuple[str, str]] = field(default_factory=list)  # (css class, text)


def _floats(values: list[Any] | None) -> list[float | None]:
    out: list[float | None] = []
    for v in values or [None, None, None]:
        out.append(None if v is None else float(v))
    return out


def axes_of(cur: dict[str, Any]) -> list[AxisValue]:
    """The axes of a current-bias document ({}: no estimate)."""
    if not cur:
        return [AxisValue(a, None, None, False) for a in plots.AXES]
    b, s = _floats(cur.get("bias_nT")), _floats(cur.get("sigma_nT"))
    valid = [bool(v) for v in cur.get("valid_axes", [False] * 3)]
    sources = cur.get("axis_sources") or [None, None, None]
    return [AxisValue(a, b[i], s[i], valid[i], sources[i]) for i, a in enumerate(plots.AXES)]


def current_axes(session: Session, spacecraft_id: int) -> tuple[list[AxisValue], dict[str, Any]]:
    """The current bias per axis and the whole current-bias document ({} without estimate)."""
    try:
        cur = est_svc.current_bias(session, spacecraft_id)
    except NotFoundError:
        cur = {}
    return axes_of(cur), cur


def _latest_estimate(session: Session, spacecraft_id: int) -> Estimate | None:
    return session.execute(
        select(Estimate)
        .where(Estimate.spacecraft_id == spacecraft_id)
        .order_by(Estimate.epoch_unix.desc(), Estimate.id.desc())
        .limit(1)
    ).scalar_one_or_none()


def _first_data_unix(session: Session, spacecraft_id: int) -> float | None:
    v = session.execute(
        select(func.min(Pass.start_unix)).where(Pass.spacecraft_id == spacecraft_id)
    ).scalar_one_or_none()
    return None if v is None else float(v)


def _pass_count(session: Session, spacecraft_id: int) -> int:
    n = session.execute(
        select(func.count()).select_from(Pass).where(Pass.spacecraft_id == spacecraft_id)
    ).scalar_one()
    return int(n)


def _states(
    *,
    cur: dict[str, Any],
    latest: Any,
    last_status: str | None,
    lookback_days: float,
    now_unix: float,
) -> list[tuple[str, str]]:
    out: list[tuple[str, str]] = []
    if cur.get("alert"):
        out.append(("alert", "bias jump"))
    if last_status is not None and API_STATUS.get(last_status) == "failed":
        out.append(("alert", "last job failed"))
    if latest is None:
        out.append(("warn", "no estimate yet"))
    else:
        if not latest.accepted:
            out.append(("warn", "latest estimate: no valid axis"))
        if now_unix - latest.epoch_unix > stale_svc.limit_s(lookback_days):
            out.append(("warn", "stale"))
    if cur and not all(cur.get("valid_axes", [])):
        missing = [a for a, v in zip(plots.AXES, cur["valid_axes"], strict=True) if not v]
        out.append(("info", "not determined: " + ", ".join(missing)))
    if not out:
        out.append(("ok", "ok"))
    return out


def fleet(
    session: Session, *, now_unix: float | None = None, only: Collection[int] | None = None
) -> list[FleetRow]:
    """One row per spacecraft (id order); ``only``: these spacecraft (a limited key). A
    constant number of queries (app.ui.fleet_data) however many spacecraft."""
    now = utcnow().timestamp() if now_unix is None else now_unix
    views, _ = sc_svc.list_views(session, limit=10_000, offset=0, only=only)
    ids = [v.spacecraft.id for v in views]
    currents = fleet_data.current_biases(session, ids)
    latests = fleet_data.latest_estimates(session, ids)
    job_status = fleet_data.latest_job_status(session, ids)
    passes = fleet_data.pass_stats(session, ids)
    rows = []
    for v in views:
        sc = v.spacecraft
        cur = currents.get(sc.id, {})
        latest = latests.get(sc.id)
        status = job_status.get(sc.id)
        n_passes, last_pass = passes.get(sc.id, (0, None))
        est_cfg = (sc.config or {}).get("estimation", {})
        rows.append(
            FleetRow(
                id=sc.id,
                name=sc.name,
                norad_id=sc.norad_id,
                method=str(est_cfg.get("method", "orbit_geometry")),
                axes=axes_of(cur),
                epoch_unix=None if latest is None else latest.epoch_unix,
                last_pass_unix=last_pass,
                passes=n_passes,
                alert=bool(cur.get("alert")),
                busy=status in ("queued", "running"),
                states=_states(
                    cur=cur,
                    latest=latest,
                    last_status=status,
                    lookback_days=float(est_cfg.get("lookback_days", 3)),
                    now_unix=now,
                ),
            )
        )
    return rows


@dataclass
class JobRow:
    id: int
    status: str
    dead: bool
    method: str
    trigger: str
    window: str
    created: str
    duration: str
    detail: str


def job_row(job: Job) -> JobRow:
    p = job.params or {}
    status = API_STATUS.get(job.status, job.status)
    duration = ""
    if job.started_at is not None and job.finished_at is not None:
        duration = f"{(job.finished_at - job.started_at).total_seconds():.1f} s"
    detail = ""
    if job.error and status != "succeeded":
        detail = job.error.splitlines()[0][:200]
    elif job.status == "running" and job.progress:
        detail = job.progress[:200]
    elif status == "succeeded" and isinstance(job.result, dict):
        r = job.result
        if "estimate_id" in r:
            detail = f"estimate {r['estimate_id']}" + (" · alert" if r.get("alert") else "")
        elif "estimate_ids" in r:
            detail = "estimates " + ", ".join(str(i) for i in r["estimate_ids"].values())
    window = ""
    if "from_unix" in p and "to_unix" in p:
        window = f"{fmt_time(float(p['from_unix']))} – {fmt_time(float(p['to_unix']))}"
    return JobRow(
        id=job.id,
        status=status,
        dead=job.status == "dead",
        method=str(p.get("method") or "configured"),
        trigger=str(p.get("trigger") or ""),
        window=window,
        created=fmt_time(job.created_at.timestamp()),
        duration=duration,
        detail=detail,
    )


@dataclass
class SpacecraftPage:
    id: int
    name: str
    norad_id: int
    config: dict[str, Any]
    tle_epoch: str
    tle_lines: list[str]
    axes: list[AxisValue]
    current: dict[str, Any]
    #: the latest estimate's full-model terms (:func:`model_terms`)
    model: dict[str, Any]
    window_days: int
    t_range: tuple[float, float]
    method_filter: str | None
    methods_present: list[str]
    history_svg: str
    history_counts: dict[str, int]
    timeline_svg: str
    timeline_source: str
    residual_svg: str
    residual_note: str
    passes: list[dict[str, Any]]
    passes_total: int
    jobs: list[JobRow]
    jobs_active: int
    #: quiet-time selection of the latest estimate: one row per rule (empty: none configured)
    selection: list[dict[str, Any]] = field(default_factory=list)


def _history_arrays(
    session: Session, spacecraft_id: int, t0: float, t1: float, method: str | None
) -> tuple[Any, ...]:
    q = select(
        Estimate.epoch_unix,
        Estimate.bias_nT,
        Estimate.sigma_nT,
        Estimate.valid_axes,
        Estimate.method,
    ).where(
        Estimate.spacecraft_id == spacecraft_id,
        Estimate.epoch_unix >= t0,
        Estimate.epoch_unix <= t1,
    )
    if method is not None:
        q = q.where(Estimate.method == method)
    rows = session.execute(q.order_by(Estimate.epoch_unix, Estimate.id)).all()
    n = len(rows)
    t = np.array([r[0] for r in rows], dtype=np.float64)

    def mat(col: int) -> Any:
        cells = [cast(list[Any], r[col] or [None] * 3) for r in rows]
        vals = [[np.nan if v is None else v for v in c] for c in cells]
        return np.array(vals, dtype=np.float64).reshape(n, 3)

    valid = np.array([[bool(v) for v in r[3]] for r in rows], dtype=bool).reshape(n, 3)
    return t, mat(1), mat(2), valid, [str(r[4]) for r in rows]


def _timeline(
    session: Session, spacecraft_id: int, t0: float, t1: float, max_gap_s: float
) -> tuple[list[plots.Segment], list[tuple[float, float, int]], str]:
    recs, _ = pass_svc.list_passes(session, spacecraft_id, from_unix=t0, to_unix=t1, limit=100_000)
    spans = [(p.start_unix, p.end_unix, p.id) for p in recs]
    total = sum(p.sample_count for p in recs)
    if recs and total <= MAX_TIMELINE_SAMPLES:
        tm = pass_svc.load_samples(session, spacecraft_id, t0, t1)
        dt = np.diff(tm.time_unix)
        gap = max(max_gap_s, 1.5 * float(np.median(dt))) if dt.size else max_gap_s
        segs = plots.mode_segments(tm.time_unix, tm.mode, max_gap_s=gap)
        if len(segs) <= MAX_TIMELINE_SEGMENTS:
            return segs, spans, "samples"
    segs = [plots.Segment(p.start_unix, p.end_unix, m) for p in recs for m in p.modes]
    return segs, spans, "passes"


#: buckets of the residual plot
RESIDUAL_BUCKETS = 600


def _residual(
    session: Session, spacecraft_id: int, t0: float, t1: float, t_range: tuple[float, float]
) -> tuple[str, str]:
    """The residual-to-IGRF plot over [t0, t1] (``GET /series``, 600 buckets, and one bucket
    per UTC day for the RMS misfit), or why there is none."""
    factory = sessionmaker(bind=session.get_bind(), expire_on_commit=False)
    d0 = math.floor(t0 / SECONDS_PER_DAY) * SECONDS_PER_DAY
    d1 = math.ceil(t1 / SECONDS_PER_DAY) * SECONDS_PER_DAY
    try:
        with factory() as s:
            fine = series_svc.series(
                s, factory, spacecraft_id, "residual", t0, t1, RESIDUAL_BUCKETS
            )
        with factory() as s:
            days = max(1, round((d1 - d0) / SECONDS_PER_DAY))
            daily = series_svc.series(s, factory, spacecraft_id, "residual", d0, d1, days)
    except InvalidInputError as exc:
        return "", exc.detail
    if not any(b["count"] for b in fine["buckets"]):
        return "", "no samples in this window"
    return residual_plot.residual_svg(fine["buckets"], daily["buckets"], t_range), ""


def _pm(value: float, sigma: float, valid: bool, fmt: str) -> dict[str, Any]:
    return {"text": f"{value:{fmt}} ± {sigma:{fmt}}", "valid": bool(valid)}


def model_terms(latest: Any) -> dict[str, Any]:
    """The latest estimate's drift degree (and how it was chosen), K per regressor, D and dt,
    formatted; {} without an estimate. Each cell: text and validity (invalid: never applied)."""
    if latest is None:
        return {}
    r = latest.result or {}
    poly = r.get("poly") or {}
    sel = poly.get("degree_selection")
    out: dict[str, Any] = {
        "estimate_id": latest.id,
        "method": r.get("method"),
        "degree": poly.get("degree", 0),
        "degree_how": f"auto: {sel.get('test', '')}" if sel else "configured",
        "regressors": [],
        "scale": None,
        "time_shift": None,
        "regressors_note": ((r.get("diagnostics") or {}).get("regressors") or {}).get("reason"),
    }
    for name, k in (r.get("regressors") or {}).items():
        cells = [
            _pm(c, s, v, ".3g")
            for c, s, v in zip(k["coefficients"], k["sigma"], k["valid"], strict=True)
        ]
        out["regressors"].append({"name": name, "cells": cells, "reference": k["reference"]})
    sc = r.get("scale")
    if sc:
        out["scale"] = [
            [_pm(sc["matrix"][i][j], sc["sigma"][i][j], sc["valid"][i][j], ".2e") for j in range(3)]
            for i in range(3)
        ]
    ts = r.get("time_shift_s")
    if ts:
        out["time_shift"] = _pm(ts["value"], ts["sigma"], ts["valid"], ".3f")
    return out


def spacecraft_page(
    session: Session,
    spacecraft_id: int,
    *,
    days: int | None = None,
    method: str | None = None,
    now_unix: float | None = None,
) -> SpacecraftPage:
    """Everything the spacecraft page shows. The window ends at the newest data (pass end or
    estimate epoch; now when there is neither) and spans ``days`` (default: the shortest of
    WINDOW_DAYS that holds all stored data, at most DEFAULT_WINDOW_DAYS)."""
    now = utcnow().timestamp() if now_unix is None else now_unix
    sc: Spacecraft = sc_svc.get(session, spacecraft_id)
    tle: TleRecord | None = sc_svc.latest_tle(session, spacecraft_id)
    axes, cur = current_axes(session, spacecraft_id)
    latest = _latest_estimate(session, spacecraft_id)
    days, t0, t1 = _page_window(session, spacecraft_id, latest, days, now)
    pad = 0.02 * (t1 - t0)
    t_range = (t0 - pad, t1 + pad)
    t, b, s, valid, methods = _history_arrays(session, spacecraft_id, t0, t1, method)
    present = _methods_present(session, spacecraft_id)
    counts = {
        "estimates": len(methods),
        "valid_points": int(valid.sum()),
        "invalid_points": int((~valid & np.isfinite(b)).sum()),
    }
    history_svg = plots.bias_history_svg(t, b, s, valid, methods, t_range=t_range)
    og = (sc.config or {}).get("estimation", {}).get("orbit_geometry", {})
    segs, spans, source = _timeline(
        session, spacecraft_id, t0, t1, float(og.get("max_gap_s", 120.0))
    )
    timeline_svg = plots.mode_timeline_svg(segs, spans, t_range=t_range)
    residual_svg, residual_note = _residual(session, spacecraft_id, t0, t1, t_range)
    passes, n_passes = _recent_passes(session, spacecraft_id)
    jobs, _ = list_jobs(session, spacecraft_id=spacecraft_id, limit=RECENT_JOBS)
    rows = [job_row(j) for j in jobs]
    return SpacecraftPage(
        id=sc.id,
        name=sc.name,
        norad_id=sc.norad_id,
        config=sc.config or {},
        tle_epoch=fmt_time(tle.epoch_unix) if tle is not None else "",
        tle_lines=[ln for ln in (tle.line1, tle.line2) if ln] if tle is not None else [],
        axes=axes,
        current=cur,
        model=model_terms(latest),
        window_days=days,
        t_range=t_range,
        method_filter=method,
        methods_present=present,
        history_svg=history_svg,
        history_counts=counts,
        timeline_svg=timeline_svg,
        timeline_source=source,
        residual_svg=residual_svg,
        residual_note=residual_note,
        passes=passes,
        passes_total=n_passes,
        jobs=rows,
        jobs_active=sum(1 for r in rows if r.status in ("queued", "running")),
        selection=selection_rows(None if latest is None else latest.result),
    )


def _page_window(
    session: Session,
    spacecraft_id: int,
    latest: Estimate | None,
    days: int | None,
    now_unix: float,
) -> tuple[int, float, float]:
    """The spacecraft page's window: its length in days and [t0, t1], Unix s (see
    :func:`spacecraft_page`)."""
    ends = [x for x in (est_svc.latest_data_unix(session, spacecraft_id),) if x is not None]
    if latest is not None:
        ends.append(latest.epoch_unix)
    t1 = max(ends) if ends else now_unix
    if days is None:
        first = _first_data_unix(session, spacecraft_id)
        span_days = 0.0 if first is None else (t1 - first) / SECONDS_PER_DAY
        days = next((d for d in WINDOW_DAYS if d >= span_days - 1e-6), DEFAULT_WINDOW_DAYS)
        days = min(days, DEFAULT_WINDOW_DAYS)
    return days, t1 - days * SECONDS_PER_DAY, t1


def _methods_present(session: Session, spacecraft_id: int) -> list[str]:
    """The estimators with at least one stored estimate of the spacecraft, sorted."""
    return sorted(
        {
            str(m)
            for (m,) in session.execute(
                select(Estimate.method).where(Estimate.spacecraft_id == spacecraft_id).distinct()
            )
        }
    )


def _recent_passes(session: Session, spacecraft_id: int) -> tuple[list[dict[str, Any]], int]:
    """The 10 newest passes (newest first, as the page lists them) and the number of passes."""
    recs, n_passes = pass_svc.list_passes(
        session,
        spacecraft_id,
        limit=10,
        offset=max(_pass_count(session, spacecraft_id) - 10, 0),
    )
    passes = [
        {
            "id": p.id,
            "start": fmt_time(p.start_unix),
            "end": fmt_time(p.end_unix),
            "hours": f"{(p.end_unix - p.start_unix) / 3600:.1f}",
            "samples": p.sample_count,
            "modes": ", ".join(p.modes),
            "columns": ", ".join(p.columns) or "–",
        }
        for p in reversed(recs)
    ]
    return passes, n_passes


def selection_rows(result: dict[str, Any] | None) -> list[dict[str, Any]]:
    """Per rule of an estimate's ``selection``: threshold, samples removed, whether the index
    covered the whole span, and the excluded and uncovered spans (times as on the page)."""
    out = []
    for rule, rep in ((result or {}).get("selection") or {}).items():
        out.append(
            {
                "rule": rule,
                "threshold": rep.get("threshold"),
                "removed": rep.get("samples_removed", 0),
                "applied": bool(rep.get("applied")),
                "not_covered": rep.get("samples_not_covered", 0),
                "spans": [(s["from"], s["to"], s["samples"]) for s in rep.get("removed_spans", [])],
                "gaps": [(s["from"], s["to"], s["samples"]) for s in rep.get("not_applied", [])],
            }
        )
    return out


def epoch_of(cur: dict[str, Any]) -> float | None:
    """The epoch (Unix s) of a current-bias document, None without one."""
    e = cur.get("epoch")
    return iso_to_unix(e) if isinstance(e, str) else None
