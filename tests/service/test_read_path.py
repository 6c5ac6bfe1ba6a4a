"""The read path: the stored current bias (kept by each stored estimate, rebuilt by
``magbias rebuild-current``, filled by the migration) agrees with a scan of the history;
conditional GET (ETag, 304) and pages of the history; the answers match the response
models; the fleet page and the spacecraft list take a constant number of queries."""

from __future__ import annotations

import random
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import pytest
from alembic import command
from fastapi import FastAPI
from fastapi.testclient import TestClient
from pydantic import TypeAdapter
from sqlalchemy import event, select

from app.api.schemas import CurrentBias, HistoryRow
from app.cli import main as cli_main
from app.db.current_models import CurrentBiasSlot
from app.db.jobs_models import Estimate
from app.db.migrate import alembic_config, upgrade_head
from app.db.session import write_session
from app.db.types import utcnow
from app.services import current
from app.services.estimates import estimate_summary, jsonable
from app.settings import get_settings
from calib_core import unix_to_iso
from tests.helpers.api import problem_of
from tests.helpers.estimates import HOUR_S, make_result, store
from tests.helpers.factories import T0_UNIX, spacecraft_payload
from tests.service.test_ui_pages import login

DAY_S = 24 * HOUR_S


def _sc(client: TestClient, admin: dict[str, str], name: str = "SAT-1") -> int:
    r = client.post("/api/v1/spacecraft", json=spacecraft_payload(name=name), headers=admin)
    assert r.status_code == 201, r.text
    return int(r.json()["id"])


def _scan(rows: list[Estimate]) -> dict[str, int]:
    """Reference: the slots by a full scan of the accepted estimates (greatest (epoch, id))."""
    out: dict[str, int] = {}
    ordered = sorted(
        (e for e in rows if e.accepted), key=lambda e: (e.epoch_unix, e.id), reverse=True
    )
    for e in ordered:
        for name, ok in zip(("latest", "x", "y", "z"), (True, *e.valid_axes), strict=True):
            if ok:
                out.setdefault(name, e.id)
    return out


def _slots(app: FastAPI, sc: int) -> dict[str, int]:
    with app.state.sessionmaker() as s:
        q = select(CurrentBiasSlot).where(CurrentBiasSlot.spacecraft_id == sc)
        return {r.slot: r.estimate_id for r in s.execute(q).scalars()}


def _random_results(rng: random.Random, n: int) -> list[Any]:
    out = []
    for _ in range(n):
        k = rng.randrange(30)  # out of epoch order, with ties
        valid = tuple(rng.random() < 0.5 for _ in range(3))
        out.append(
            make_result(
                method=rng.choice(("orbit_geometry", "twostep", "attitude_ls")),
                bias=tuple(rng.uniform(-1000, 1000) for _ in range(3)),
                valid=valid,
                valid_from=T0_UNIX + k * DAY_S,
                valid_to=T0_UNIX + (k + 1) * DAY_S,
            )
        )
    return out


def test_stored_slots_follow_a_scan_of_the_history(
    client: TestClient, app: FastAPI, admin: dict[str, str], viewer: dict[str, str]
) -> None:
    sc = _sc(client, admin)
    other = _sc(client, admin, "SAT-2")
    rng = random.Random(7)
    stored: list[Estimate] = []
    with write_session(app.state.sessionmaker) as s:
        store(s, other, make_result(valid=(1, 1, 1)))
    for batch in range(12):
        results = _random_results(rng, rng.randrange(1, 4))
        with write_session(app.state.sessionmaker) as s:
            stored += store(s, sc, *results, job_id=None)
        expected = _scan(stored)
        assert _slots(app, sc) == expected, batch
        r = client.get(f"/api/v1/spacecraft/{sc}/bias/current", headers=viewer)
        if "latest" not in expected:
            problem_of(r, 404)
            continue
        cur = r.json()
        assert cur["estimate_id"] == expected["latest"]
        by_id = {e.id: e for e in stored}
        for i, axis in enumerate("xyz"):
            src = cur["axis_sources"][i]
            if axis in expected:
                e = by_id[expected[axis]]
                assert src == {
                    "estimate_id": e.id,
                    "epoch": unix_to_iso(e.epoch_unix),
                    "method": e.method,
                }
                assert cur["bias_nT"][i] == e.bias_nT[i] and cur["valid_axes"][i] is True
            else:
                assert src is None and cur["valid_axes"][i] is False
    before = _slots(app, sc)
    with write_session(app.state.sessionmaker) as s:
        s.execute(CurrentBiasSlot.__table__.delete())
        s.commit()
    assert _slots(app, sc) == {}
    with write_session(app.state.sessionmaker) as s:
        n = current.rebuild(s)
        s.commit()
    assert _slots(app, sc) == before
    assert n == len(before) + 4  # and the other spacecraft's four slots


def test_rebuild_current_command(
    client: TestClient, app: FastAPI, admin: dict[str, str], db_url: str, monkeypatch, capsys
) -> None:
    sc = _sc(client, admin)
    with write_session(app.state.sessionmaker) as s:
        store(s, sc, make_result(valid=(1, 0, 1)))
        s.execute(CurrentBiasSlot.__table__.delete())
        s.commit()
    assert _slots(app, sc) == {}
    monkeypatch.setenv("MAGBIAS_DATABASE_URL", db_url)
    get_settings.cache_clear()
    try:
        assert cli_main(["rebuild-current"]) == 0
    finally:
        get_settings.cache_clear()
    assert "3 slots" in capsys.readouterr().out
    assert set(_slots(app, sc)) == {"latest", "x", "z"}


def test_migration_fills_the_slots_from_stored_estimates(
    client: TestClient, app: FastAPI, admin: dict[str, str], db_url: str
) -> None:
    sc = _sc(client, admin)
    rng = random.Random(3)
    command.downgrade(alembic_config(db_url), "0005")
    with write_session(app.state.sessionmaker) as s:
        for r in _random_results(rng, 20):
            d = jsonable(r.to_dict())
            s.add(
                Estimate(
                    spacecraft_id=sc,
                    method=r.method,
                    epoch_unix=r.epoch_unix,
                    valid_from_unix=r.valid_from_unix,
                    valid_to_unix=r.valid_to_unix,
                    bias_nT=d["bias_nT"],
                    sigma_nT=d["sigma_nT"],
                    valid_axes=d["valid_axes"],
                    accepted=any(d["valid_axes"]),
                    result=d,
                    created_at=utcnow(),
                )
            )
        s.commit()
    upgrade_head(db_url)
    with app.state.sessionmaker() as s:
        rows = list(s.execute(select(Estimate).where(Estimate.spacecraft_id == sc)).scalars())
    assert _slots(app, sc) == _scan(rows) != {}


def test_conditional_get_of_current_bias(
    client: TestClient, app: FastAPI, admin: dict[str, str], viewer: dict[str, str]
) -> None:
    sc = _sc(client, admin)
    url = f"/api/v1/spacecraft/{sc}/bias/current"
    with write_session(app.state.sessionmaker) as s:
        store(s, sc, make_result(valid=(1, 1, 0)))
    r = client.get(url, headers=viewer)
    assert r.status_code == 200
    tag = r.headers["etag"]
    assert r.headers["cache-control"] == "private, no-cache"
    again = client.get(url, headers={**viewer, "If-None-Match": tag})
    assert again.status_code == 304 and again.content == b"" and again.headers["etag"] == tag
    weak = client.get(url, headers={**viewer, "If-None-Match": f'"x", W/{tag}'})
    assert weak.status_code == 304
    assert client.get(url, headers={**viewer, "If-None-Match": '"other"'}).status_code == 200
    # an estimate that does not change the current bias (older, not accepted) keeps the tag
    with write_session(app.state.sessionmaker) as s:
        store(s, sc, make_result(valid=(0, 0, 0), valid_to=T0_UNIX + 9 * DAY_S))
    assert client.get(url, headers={**viewer, "If-None-Match": tag}).status_code == 304
    with write_session(app.state.sessionmaker) as s:
        store(s, sc, make_result(valid=(0, 0, 1), valid_to=T0_UNIX + 2 * DAY_S))
    changed = client.get(url, headers={**viewer, "If-None-Match": tag})
    assert changed.status_code == 200 and changed.headers["etag"] != tag
    assert changed.json()["valid_axes"] == [True, True, True]
    # the key is checked before the tag
    problem_of(client.get(url, headers={"If-None-Match": tag}), 401)


def test_history_pages_and_conditional_get(
    client: TestClient, app: FastAPI, admin: dict[str, str], viewer: dict[str, str]
) -> None:
    sc = _sc(client, admin)
    url = f"/api/v1/spacecraft/{sc}/bias/history"
    with write_session(app.state.sessionmaker) as s:
        # pairs at the same epoch: the cursor must order by (epoch, id)
        store(
            s,
            sc,
            *(
                make_result(valid_to=T0_UNIX + (k // 2) * DAY_S, valid_from=T0_UNIX - DAY_S)
                for k in range(7)
            ),
        )
    full = client.get(url, headers=viewer)
    assert full.status_code == 200 and "link" not in full.headers
    rows: list[dict[str, Any]] = []
    page_url: str | None = url + "?limit=3&method=orbit_geometry"
    pages = 0
    while page_url is not None:
        r = client.get(page_url, headers=viewer)
        assert r.status_code == 200, r.text
        assert len(r.json()) <= 3
        rows += r.json()
        pages += 1
        link = r.headers.get("link")
        page_url = None if link is None else link.split(">")[0].lstrip("<")
    assert pages == 3 and rows == full.json()
    csv_page = client.get(url, params={"limit": 2, "format": "csv"}, headers=viewer)
    assert csv_page.text.count("\n") == 3 and "format=csv" in csv_page.headers["link"]
    # conditional GET
    tag = full.headers["etag"]
    assert client.get(url, headers={**viewer, "If-None-Match": tag}).status_code == 304
    assert csv_page.headers["etag"] != tag
    with write_session(app.state.sessionmaker) as s:
        store(s, sc, make_result(valid=(0, 0, 0), valid_to=T0_UNIX - 5 * DAY_S))
    assert client.get(url, headers={**viewer, "If-None-Match": tag}).status_code == 200
    bad = problem_of(client.get(url, params={"after": "yesterday"}, headers=viewer), 422)
    assert "query.after" in str(bad)
    problem_of(client.get(url, params={"limit": 0}, headers=viewer), 422)


def test_answers_match_the_response_models(
    client: TestClient, app: FastAPI, admin: dict[str, str], viewer: dict[str, str]
) -> None:
    """The current bias is the model's bytes; the history (spliced from the stored JSON text)
    parses to the model's rendering of every row, keys in the model's order."""
    sc = _sc(client, admin)
    with write_session(app.state.sessionmaker) as s:
        store(
            s,
            sc,
            make_result(bias=(1001.5, -801, 1e-7), valid=(1, 1, 0), drift_nT_per_h=(1, 2, 3)),
            make_result(
                method="twostep",
                bias=(5, float("nan"), 603),
                valid=(0, 0, 1),
                valid_to=T0_UNIX + 2 * DAY_S,
                per_mode={"earth": {"bias": (1, 2, 3), "valid": (1, 1, 1)}},
            ),
            # an alert against the first: alert_detail with numbers and nulls
            make_result(bias=(1201.25, -801, 0), valid=(1, 0, 1), valid_to=T0_UNIX + 3 * DAY_S),
            alert_sigma=3.0,
        )
    r = client.get(f"/api/v1/spacecraft/{sc}/bias/current", headers=viewer)
    model = CurrentBias.model_validate(r.json())
    assert r.content == TypeAdapter(CurrentBias).dump_json(model)
    h = client.get(f"/api/v1/spacecraft/{sc}/bias/history", headers=viewer)
    adapter = TypeAdapter(list[HistoryRow])
    with app.state.sessionmaker() as s:
        orm = s.execute(
            select(Estimate).where(Estimate.spacecraft_id == sc).order_by(Estimate.epoch_unix)
        ).scalars()
        reference = adapter.dump_python(
            adapter.validate_python([estimate_summary(e) for e in orm]), mode="json"
        )
    assert any(row["alert_detail"] for row in reference)
    assert h.json() == reference
    assert all(list(row) == list(HistoryRow.model_fields) for row in h.json())


@contextmanager
def _counting(app: FastAPI) -> Iterator[list[str]]:
    seen: list[str] = []

    def before(conn: Any, cursor: Any, statement: str, *args: Any) -> None:
        seen.append(statement)

    event.listen(app.state.engine, "before_cursor_execute", before)
    try:
        yield seen
    finally:
        event.remove(app.state.engine, "before_cursor_execute", before)


@pytest.mark.parametrize("path", ["/ui/fleet", "/api/v1/spacecraft"])
def test_fleet_and_list_take_a_constant_number_of_queries(
    client: TestClient, app: FastAPI, admin: dict[str, str], keys: dict[str, str], path: str
) -> None:
    login(client, keys["admin"])
    counts = []
    for n in (2, 6):
        while int(client.get("/api/v1/spacecraft", headers=admin).headers["x-total-count"]) < n:
            sc = _sc(client, admin, f"SAT-{n}-{random.random()}")
            with write_session(app.state.sessionmaker) as s:
                store(s, sc, make_result(valid=(1, 0, 1)), make_result(valid=(0, 0, 0)))
        with _counting(app) as seen:
            r = client.get(path, headers=admin)
        assert r.status_code == 200
        counts.append(len(seen))
    assert counts[0] == counts[1] <= 12
