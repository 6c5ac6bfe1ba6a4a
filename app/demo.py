"""Demo data for a first start: ``magbias serve`` on a database without any spacecraft (unless
``MAGBIAS_DEMO=0``) registers one simulated spacecraft, uploads a week of its telemetry and
queues its estimations, so that the dashboard shows a bias history within a minute.

What is seeded (all through the same service functions as the HTTP API):

- ``DEMOSAT-1``: a 685 km sun-synchronous orbit (TLE designed by ``calib_core.ephemeris``),
  configuration ``estimation.method = "all"`` (orbit_geometry with the patent's model-free
  reference mean, twostep and attitude_ls side by side) and ``lookback_days = 1``;
- 7 days ending at the last full UTC hour, one sample every 60 s, from
  ``calib_core.simulate``: mixed schedule (6 h Earth-pointing, 2 h Sun-pointing), bias
  (1000, -800, 600) nT drifting by (25, -15, 10) nT/day in the magnetometer frame, 10 nT noise,
  25 nT external field, 0.02 deg attitude jitter, 1 % torquer-corrupted samples, quaternions;
- one pass per UTC day of data (CSV, as an operator would upload it);
- one estimation job per pass (trigger ``demo``), run by whichever worker is up.

Seeding happens at most once: only into a database with no spacecraft at all, and the unique
spacecraft name stops a second process that raced past that check.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker

from app import telemetry_io
from app.db import queue
from app.db.models import Spacecraft
from app.db.session import write_session
from app.errors import DuplicateNameError
from app.services import estimates as est_svc
from app.services import passes as pass_svc
from app.services import spacecraft as sc_svc
from app.settings import Settings
from calib_core import SECONDS_PER_DAY, Telemetry

_log = logging.getLogger("magbias.demo")

DEMO_NAME = "DEMOSAT-1"
DEMO_NORAD_ID = 99001
DEMO_DAYS = 7
DEMO_STEP_S = 60.0
DEMO_ALTITUDE_KM = 685.0
DEMO_BIAS_NT = (1000.0, -800.0, 600.0)
DEMO_DRIFT_NT_PER_DAY = (25.0, -15.0, 10.0)
DEMO_EP_HOURS = 6.0
DEMO_SP_HOURS = 2.0
DEMO_CONFIG: dict[str, Any] = {"estimation": {"method": "all", "lookback_days": 1}}

Say = Callable[[str], None]


@dataclass(frozen=True)
class DemoSeed:
    """What :func:`seed_demo` stored."""

    spacecraft_id: int
    pass_ids: list[int]
    samples: int
    job_ids: list[int]
    start_unix: float
    end_unix: float
    #: the simulator's truth (``calib_core.simulate``), magnetometer frame, nT
    truth: dict[str, Any] = field(repr=False)
    seconds: float = 0.0


def has_spacecraft(session: Session) -> bool:
    return session.execute(select(Spacecraft.id).limit(1)).first() is not None


def demo_window(now_unix: float, days: int = DEMO_DAYS) -> tuple[float, float]:
    """[start, end) of the demo data: ``days`` days ending at the last full UTC hour."""
    end = math.floor(now_unix / 3600.0) * 3600.0
    return end - days * SECONDS_PER_DAY, end


def simulate_demo(start_unix: float, days: int = DEMO_DAYS, step_s: float = DEMO_STEP_S) -> Any:
    """The demo spacecraft's telemetry (a ``calib_core.simulate.Simulation``)."""
    from calib_core import (
        SimulationSpec,
        make_tle,
        raan_for_ltan_deg,
        schedule_for,
        simulate,
        sun_synchronous_inclination_deg,
    )

    tle = make_tle(
        epoch_unix=start_unix,
        altitude_km=DEMO_ALTITUDE_KM,
        inclination_deg=sun_synchronous_inclination_deg(DEMO_ALTITUDE_KM, 0.0),
        raan_deg=raan_for_ltan_deg(start_unix, 10.5),
        norad_id=DEMO_NORAD_ID,
        name=DEMO_NAME,
    )
    spec = SimulationSpec(
        start_unix=start_unix,
        hours=24.0 * days,
        step_s=step_s,
        schedule=schedule_for("mixed", ep_hours=DEMO_EP_HOURS, sp_hours=DEMO_SP_HOURS),
        bias_nT=DEMO_BIAS_NT,
        drift_nT_per_day=DEMO_DRIFT_NT_PER_DAY,
        tle=tle,
        seed=2026,
    )
    return simulate(spec)


def seed_demo(
    factory: sessionmaker[Session],
    settings: Settings,
    *,
    now_unix: float | None = None,
    days: int = DEMO_DAYS,
    step_s: float = DEMO_STEP_S,
    say: Say | None = None,
) -> DemoSeed | None:
    """Seed the demo into a database without spacecraft (module docstring); None (and nothing
    written) when the database already has one."""
    out = say or (lambda _msg: None)
    t_start = time.perf_counter()
    with factory() as s:
        if has_spacecraft(s):
            return None
    start, end = demo_window(time.time() if now_unix is None else now_unix, days)
    out(
        f"demo: empty database: seeding {DEMO_NAME} with {days} days of simulated telemetry "
        "(set MAGBIAS_DEMO=0 to skip)"
    )
    sim = simulate_demo(start, days, step_s)
    tm = sim.telemetry
    out(f"demo: simulated {len(tm)} samples in {time.perf_counter() - t_start:.1f} s")
    registered = _register_demo(factory, settings, sim)
    if registered is None:
        return None
    sc_id, config = registered
    pass_ids, spans = _upload_daily_passes(factory, settings, sc_id, config, tm, start, days, out)
    job_ids = _queue_estimations(factory, settings, sc_id, config, spans)
    seconds = time.perf_counter() - t_start
    out(
        f"demo: {DEMO_NAME} ready in {seconds:.1f} s; {len(job_ids)} estimation jobs queued "
        "(one per day, every method), computed by the job worker"
    )
    return DemoSeed(
        spacecraft_id=sc_id,
        pass_ids=pass_ids,
        samples=len(tm),
        job_ids=job_ids,
        start_unix=start,
        end_unix=end,
        truth=sim.truth,
        seconds=seconds,
    )


def _register_demo(
    factory: sessionmaker[Session], settings: Settings, sim: Any
) -> tuple[int, dict[str, Any]] | None:
    """Register the demo spacecraft: its id and stored configuration, or None when another
    process seeded or registered a spacecraft meanwhile."""
    with write_session(factory) as s:
        if has_spacecraft(s):
            return None
        try:
            view = sc_svc.create(
                s,
                name=DEMO_NAME,
                norad_id=DEMO_NORAD_ID,
                config=DEMO_CONFIG,
                tle=[sim.tle.line1, sim.tle.line2],
                default_sensor_range_nT=settings.sensor_range_nT,
            )
        except DuplicateNameError:
            return None
        return view.spacecraft.id, dict(view.spacecraft.config)


def _upload_daily_passes(
    factory: sessionmaker[Session],
    settings: Settings,
    sc_id: int,
    config: dict[str, Any],
    tm: Telemetry,
    start: float,
    days: int,
    out: Say,
) -> tuple[list[int], list[tuple[float, float]]]:
    """One CSV pass per UTC day of ``tm`` (as an operator would upload it): the stored pass ids
    and their [start, end] spans, Unix s."""
    day = np.floor((tm.time_unix - start) / SECONDS_PER_DAY).astype(np.int64)
    pass_ids: list[int] = []
    spans: list[tuple[float, float]] = []
    for d in range(days):
        part = tm.select(day == d)
        if len(part) == 0:
            continue
        body = telemetry_io.write_pass_csv(part)
        prepared = pass_svc.prepare_pass(
            body,
            "text/csv",
            sensor_range_nT=float(config["sensor_range_nT"]),
            quaternion_tolerance=settings.quaternion_norm_tolerance,
            max_samples=settings.max_pass_samples,
        )
        p, _created = pass_svc.store_pass(factory, sc_id, prepared)
        pass_ids.append(p.id)
        spans.append((p.start_unix, p.end_unix))
        out(f"demo: uploaded pass {len(pass_ids)}/{days} ({len(part)} samples, {len(body)} bytes)")
    return pass_ids, spans


def _queue_estimations(
    factory: sessionmaker[Session],
    settings: Settings,
    sc_id: int,
    config: dict[str, Any],
    spans: list[tuple[float, float]],
) -> list[int]:
    """One estimation job (trigger ``demo``) per pass span: the job ids."""
    job_ids = []
    with factory() as s:
        for a, e in spans:
            params = est_svc.estimation_params(
                config=config, method=None, from_unix=a, to_unix=e, trigger="demo"
            )
            job = queue.enqueue(
                s,
                kind="estimation",
                spacecraft_id=sc_id,
                params=params,
                max_attempts=settings.job_max_attempts,
            )
            job_ids.append(job.id)
    return job_ids


def seed_demo_on_start(settings: Settings, say: Say | None = None) -> DemoSeed | None:
    """``magbias serve``: seed unless ``MAGBIAS_DEMO=0``. A failure is logged, not raised: the
    service starts without the demo."""
    if not settings.demo:
        return None
    from app.db.session import engine_for, make_sessionmaker

    engine = engine_for(settings)
    try:
        return seed_demo(make_sessionmaker(engine), settings, say=say)
    except Exception:
        _log.exception("demo seeding failed; starting without the demo spacecraft")
        return None
    finally:
        engine.dispose()
