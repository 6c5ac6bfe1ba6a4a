"""``spacecraft.stale``: emitted by the scheduler once per stale period (no estimate for two
lookback periods plus a day), the same rule the dashboard shows as "stale"."""

from __future__ import annotations

import datetime as dt

from fastapi import FastAPI
from fastapi.testclient import TestClient
from sqlalchemy import select

from app.db.models import Spacecraft
from app.db.oploop_models import Event
from app.db.session import write_session
from app.jobs.scheduler import Scheduler
from app.settings import Settings
from app.ui import views
from tests.helpers.estimates import make_result, store
from tests.helpers.factories import spacecraft_payload

DAY = dt.timedelta(days=1)
#: lookback_days 1.5: stale after (2 * 1.5 + 1) = 4 days without an estimate
CONFIG = {"estimation": {"lookback_days": 1.5}}


def _stale_events(app: FastAPI, sc: int) -> list[Event]:
    with app.state.sessionmaker() as s:
        q = select(Event).where(Event.type == "spacecraft.stale", Event.spacecraft_id == sc)
        return list(s.execute(q.order_by(Event.id)).scalars())


def _dashboard_says_stale(app: FastAPI, sc: int, now: dt.datetime) -> bool:
    with app.state.sessionmaker() as s:
        (row,) = views.fleet(s, now_unix=now.timestamp(), only=[sc])
    return ("warn", "stale") in row.states


def test_stale_emitted_once_per_stale_period(
    client: TestClient, app: FastAPI, settings: Settings, admin: dict[str, str]
) -> None:
    r = client.post("/api/v1/spacecraft", json=spacecraft_payload(config=CONFIG), headers=admin)
    sc = int(r.json()["id"])
    with app.state.sessionmaker() as s:
        created = s.get(Spacecraft, sc).created_at  # type: ignore[union-attr]
    sched = Scheduler(app.state.sessionmaker, settings)

    assert sched.stale(created + 3.9 * DAY) == []
    (first,) = sched.stale(created + 4.1 * DAY)  # never estimated for 4 days
    assert sched.stale(created + 5 * DAY) == [] and sched.stale(created + 9 * DAY) == []
    (ev,) = _stale_events(app, sc)
    assert ev.id == first and ev.data["latest_estimate_id"] is None
    assert ev.data["limit_days"] == 4.0 and ev.data["spacecraft_id"] == sc

    # an estimate ends the stale period; 4 days after its epoch a new one begins
    epoch = (created + 10 * DAY).timestamp()
    with write_session(app.state.sessionmaker) as s:
        (est,) = store(s, sc, make_result(valid_from=epoch - 3600, valid_to=epoch))
    assert est.epoch_unix == epoch
    for days, stale in ((10.5, False), (13.9, False), (14.1, True)):
        now = created + days * DAY
        assert _dashboard_says_stale(app, sc, now) is stale, days
        assert len(sched.stale(now)) == int(stale), days
    # a restarted scheduler (tick, as run() calls it) does not repeat it
    Scheduler(app.state.sessionmaker, settings).tick(created + 15 * DAY)
    evs = _stale_events(app, sc)
    assert [e.data["latest_estimate_id"] for e in evs] == [None, est.id]
    assert (
        evs[1]
        .data["latest_epoch"]
        .startswith(dt.datetime.fromtimestamp(epoch, dt.UTC).strftime("%Y-%m-%dT%H:%M"))
    )
