"""The dashboard through the ASGI app (TestClient, SQLite and PostgreSQL): sign-in with the
cookie, CSRF, roles, and what the fleet and spacecraft pages show for stored data."""

from __future__ import annotations

import html as html_text
import re
from html.parser import HTMLParser
from typing import Any

import numpy as np
import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient

from app.db.jobs_models import Job
from app.db.session import write_session
from app.services.auth import list_keys, revoke_key
from app.services.estimates import store_estimates
from app.services.events import last_id as last_event_id
from calib_core import EstimateResult
from tests.helpers.factories import T0_UNIX, pass_csv, spacecraft_payload

DAY = 86400.0


class _Elements(HTMLParser):
    """Every start tag with its attributes and the text directly inside it."""

    def __init__(self) -> None:
        super().__init__()
        self.items: list[dict[str, Any]] = []
        self._open: list[dict[str, Any]] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        el = {"tag": tag, **{k: v or "" for k, v in attrs}, "text": ""}
        self.items.append(el)
        if tag not in ("input", "meta", "link", "br", "img", "circle", "rect", "line", "path"):
            self._open.append(el)

    def handle_endtag(self, tag: str) -> None:
        while self._open:
            if self._open.pop()["tag"] == tag:
                break

    def handle_data(self, data: str) -> None:
        for el in self._open:
            el["text"] += data


def elements(html: str, tag: str | None = None, **attrs: str) -> list[dict[str, Any]]:
    p = _Elements()
    p.feed(html)
    return [
        e
        for e in p.items
        if (tag is None or e["tag"] == tag) and all(e.get(k) == v for k, v in attrs.items())
    ]


def csrf_of(html: str) -> str:
    (el, *_) = elements(html, "input", name="csrf")
    return str(el["value"])


def login(client: TestClient, key: str, nxt: str = "/ui/fleet") -> Any:
    page = client.get("/ui/login", params={"next": nxt})
    assert page.status_code == 200
    (token,) = elements(page.text, "input", name="token")
    return client.post(
        "/ui/login",
        data={"key": key, "token": token["value"], "next": nxt},
        follow_redirects=False,
    )


def result(
    t_end: float,
    bias: tuple[float, float, float],
    valid: tuple[bool, bool, bool] = (True, True, True),
    *,
    method: str = "twostep",
    sigma: tuple[float, float, float] = (5.0, 6.0, 7.0),
) -> EstimateResult:
    return EstimateResult(
        method=method,
        bias_nT=np.asarray(bias, dtype=np.float64),
        sigma_nT=np.asarray(sigma, dtype=np.float64),
        valid_axes=np.asarray(valid, dtype=bool),
        valid_from_unix=t_end - DAY,
        valid_to_unix=t_end,
        samples_used=1000,
        samples_rejected=2,
        windows=12,
        config={"method": method},
    )


@pytest.fixture
def sc_id(client: TestClient, admin: dict[str, str]) -> int:
    r = client.post("/api/v1/spacecraft", json=spacecraft_payload(name="UI-SAT"), headers=admin)
    assert r.status_code == 201, r.text
    return int(r.json()["id"])


def test_pages_need_a_key(client: TestClient, sc_id: int) -> None:
    for path in ("/ui/fleet", f"/ui/spacecraft/{sc_id}"):
        r = client.get(path, follow_redirects=False)
        assert r.status_code == 303, path
        assert r.headers["location"].startswith("/ui/login")
    assert client.get("/ui", follow_redirects=False).headers["location"] == "/ui/fleet"
    r = client.get(f"/ui/spacecraft/{sc_id}?days=7", follow_redirects=False)
    assert r.headers["location"] == f"/ui/login?next=%2Fui%2Fspacecraft%2F{sc_id}%3Fdays%3D7"
    r = client.post(f"/ui/spacecraft/{sc_id}/estimations", data={"csrf": "x"})
    assert r.status_code == 401 and "Sign-in required" in r.text
    assert r.headers["content-type"].startswith("text/html")
    # a cookie with an unknown key is refused and cleared
    client.cookies.set("magbias_ui_session", "mbk_not-a-key", path="/ui")
    r = client.get("/ui/fleet", follow_redirects=False)
    assert r.status_code == 303
    assert 'magbias_ui_session=""' in r.headers.get("set-cookie", "")


def test_login_cookie_logout(client: TestClient, keys: dict[str, str]) -> None:
    bad = login(client, "mbk_wrong")
    assert bad.status_code == 401 and "unknown or revoked API key" in bad.text
    assert "magbias_ui_session" not in client.cookies
    # the login form's token must match its cookie
    r = client.post("/ui/login", data={"key": keys["viewer"], "token": "forged"})
    assert r.status_code == 400 and "magbias_ui_session" not in client.cookies

    ok = login(client, keys["viewer"], nxt="/ui/fleet")
    assert ok.status_code == 303 and ok.headers["location"] == "/ui/fleet"
    cookie = [c for c in ok.headers.get_list("set-cookie") if c.startswith("magbias_ui_session=")]
    assert len(cookie) == 1
    attrs = {a.strip().lower() for a in cookie[0].split(";")[1:]}
    assert {"httponly", "samesite=strict", "path=/ui"} <= attrs
    assert not any(a.startswith(("max-age", "expires")) for a in attrs)  # a session cookie
    fleet = client.get("/ui/fleet")
    assert fleet.status_code == 200 and "test-viewer" in fleet.text
    csp = fleet.headers["content-security-policy"]
    assert "default-src 'none'" in csp and "frame-ancestors 'none'" in csp
    assert fleet.headers["cache-control"] == "no-store"
    assert client.get("/ui/login", follow_redirects=False).status_code == 303  # signed in

    assert client.post("/ui/logout", data={"csrf": "nope"}).status_code == 403
    out = client.post("/ui/logout", data={"csrf": csrf_of(fleet.text)}, follow_redirects=False)
    assert out.status_code == 303 and out.headers["location"] == "/ui/login"
    assert "magbias_ui_session" not in client.cookies
    assert client.get("/ui/fleet", follow_redirects=False).status_code == 303


@pytest.mark.parametrize(
    "target",
    ["https://evil.example/ui/fleet", "//evil.example/ui/", "/api/v1/keys", "/ui/login"],
)
def test_login_never_redirects_outside_the_dashboard(
    client: TestClient, keys: dict[str, str], target: str
) -> None:
    r = login(client, keys["viewer"], nxt=target)
    assert r.status_code == 303 and r.headers["location"] == "/ui/fleet"


def test_a_revoked_key_stops_at_once(
    client: TestClient, app: FastAPI, keys: dict[str, str]
) -> None:
    assert login(client, keys["operator"]).status_code == 303
    assert client.get("/ui/fleet").status_code == 200
    with write_session(app.state.sessionmaker) as s:
        (op,) = [k for k in list_keys(s) if k.name == "test-operator"]
        revoke_key(s, op.id)
    r = client.get("/ui/fleet", follow_redirects=False)
    assert r.status_code == 303 and r.headers["location"].startswith("/ui/login")


def _seed(app: FastAPI, client: TestClient, admin: dict[str, str], sc: int) -> None:
    """Two passes (EP then SP) and three days of estimates: day 2 leaves z invalid, day 3 is a
    5-sigma-plus jump on x (alert)."""
    for start, mode in ((T0_UNIX, "earth"), (T0_UNIX + 3600, "sun")):
        r = client.post(
            f"/api/v1/spacecraft/{sc}/passes",
            content=pass_csv(n=60, start_unix=start, modes=(mode,)),
            headers={**admin, "Content-Type": "text/csv"},
        )
        assert r.status_code == 201, r.text
    with write_session(app.state.sessionmaker) as s:
        t = T0_UNIX + 7200
        store_estimates(s, sc, None, [result(t - 2 * DAY, (1000, -800, 600))], alert_sigma=5)
        store_estimates(
            s,
            sc,
            None,
            [result(t - DAY, (1004, -803, 2900), (True, True, False))],
            alert_sigma=5,
        )
        store_estimates(s, sc, None, [result(t, (1123.4, -806, 606))], alert_sigma=5)
        s.commit()


def test_fleet_shows_current_bias_and_state(
    client: TestClient, app: FastAPI, admin: dict[str, str], keys: dict[str, str], sc_id: int
) -> None:
    assert login(client, keys["viewer"]).status_code == 303
    empty = client.get("/ui/fleet").text
    (row,) = elements(empty, "tr", **{"data-spacecraft-id": str(sc_id)})
    assert "no estimate yet" in row["text"] and "no pass" in row["text"]
    _seed(app, client, admin, sc_id)
    html = client.get("/ui/fleet").text
    (row,) = elements(html, "tr", **{"data-spacecraft-id": str(sc_id)})
    assert "UI-SAT" in row["text"] and "2 passes" in row["text"]
    assert "bias jump" in row["text"]  # x moved by 119 nT, sigma 5 each: > 5 combined sigmas
    cells = {c["data-axis"]: c for c in elements(html, "td") if c.get("data-axis")}
    assert re.sub(r"[ \n\t]+", " ", cells["x"]["text"]).strip() == "1\u2009123.4 ± 5.0"
    assert all("valid" in cells[a]["class"].split() for a in "xyz")
    assert "2026-03-20 02:00 UTC" in row["text"]  # the latest epoch


def test_spacecraft_page_plots_and_jobs(
    client: TestClient, app: FastAPI, admin: dict[str, str], keys: dict[str, str], sc_id: int
) -> None:
    _seed(app, client, admin, sc_id)
    assert login(client, keys["operator"]).status_code == 303
    r = client.get(f"/ui/spacecraft/{sc_id}")
    assert r.status_code == 200
    html = r.text
    circles = elements(html, "circle")
    for axis in "xyz":
        pts = [c for c in circles if c.get("data-axis") == axis and "pt" in c.get("class", "")]
        want_valid = 2 if axis == "z" else 3
        assert sum(c["data-valid"] == "true" for c in pts) == want_valid, axis
    # z of day 2 is 2300 nT off the valid points: drawn as an off-scale hollow triangle
    (off,) = [p for p in elements(html, "polygon") if "offscale" in p.get("class", "")]
    assert off["data-axis"] == "z" and off["data-direction"] == "up"
    modes = {r.get("data-mode") for r in elements(html, "rect") if r.get("class") == "segment"}
    assert modes == {"earth", "sun"}
    assert len([r for r in elements(html, "rect") if r.get("class") == "pass"]) == 2
    assert "magnetometer frame" in html and "UTC" in html and "[nT]" in html
    # current bias: z comes from day 3 (valid there), not from the invalid day 2
    (z,) = elements(html, "tr", **{"data-axis": "z"})
    assert "606.0" in z["text"] and "valid" in z["text"]

    form = elements(html, "form", id="estimate-form")
    assert form and form[0]["action"] == f"/ui/spacecraft/{sc_id}/estimations"
    bad = client.post(f"/ui/spacecraft/{sc_id}/estimations", data={"csrf": "x"})
    assert bad.status_code == 403 and "CSRF" in bad.text
    go = client.post(
        f"/ui/spacecraft/{sc_id}/estimations",
        data={"csrf": csrf_of(html), "method": "twostep"},
        follow_redirects=False,
    )
    assert go.status_code == 303
    m = re.fullmatch(rf"/ui/spacecraft/{sc_id}\?job=(\d+)#jobs", go.headers["location"])
    assert m
    job_id = int(m.group(1))
    with write_session(app.state.sessionmaker) as s:
        job = s.get(Job, job_id)
        assert job is not None and job.status == "queued" and job.spacecraft_id == sc_id
        assert job.params["method"] == "twostep"
        # default window: lookback_days (3) before the end of the newest pass
        assert job.params["to_unix"] == pytest.approx(T0_UNIX + 3600 + 590)
        assert job.params["to_unix"] - job.params["from_unix"] == pytest.approx(3 * DAY)
    page = client.get(go.headers["location"]).text
    (row,) = elements(page, "tr", **{"data-job-id": str(job_id)})
    assert row["data-status"] == "queued" and "twostep" in row["text"]
    assert elements(page, "p", id="queued-flash")
    # no reloading: the job list is updated from the event stream by the page's script
    assert not elements(page, "meta", **{"http-equiv": "refresh"})
    assert elements(page, "script", src="/ui/static/live.js")
    (live,) = elements(page, "div", id="jobs-live")
    assert live["data-src"] == f"/ui/spacecraft/{sc_id}/jobs"
    with write_session(app.state.sessionmaker) as s:  # the stream resumes from the page
        assert int(live["data-events-after"]) == last_event_id(s) > 0


def test_viewer_sees_no_button_and_cannot_start(
    client: TestClient, app: FastAPI, keys: dict[str, str], sc_id: int
) -> None:
    assert login(client, keys["viewer"]).status_code == 303
    html = client.get(f"/ui/spacecraft/{sc_id}").text
    assert not elements(html, "form", id="estimate-form")
    r = client.post(f"/ui/spacecraft/{sc_id}/estimations", data={"csrf": csrf_of(html)})
    assert r.status_code == 403 and "'operator' role" in html_text.unescape(r.text)
    with write_session(app.state.sessionmaker) as s:
        assert s.query(Job).count() == 0


def test_unknown_spacecraft_and_bad_input(client: TestClient, keys: dict[str, str]) -> None:
    assert login(client, keys["operator"]).status_code == 303
    r = client.get("/ui/spacecraft/999")
    assert r.status_code == 404 and "spacecraft 999 not found" in r.text
    assert r.headers["content-type"].startswith("text/html")
    r = client.get("/ui/spacecraft/999?method=bogus")
    assert r.status_code == 422
    html = client.get("/ui/fleet").text
    r = client.post("/ui/spacecraft/999/estimations", data={"csrf": csrf_of(html)})
    assert r.status_code == 404


def test_stylesheet_is_served_locally(client: TestClient) -> None:
    r = client.get("/ui/static/style.css")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/css")
    assert "http" not in r.text  # nothing fetched from elsewhere
    login_page = client.get("/ui/login").text
    refs = re.findall(r'(?:href|src)="([^"]+)"', login_page)
    assert refs and all(u.startswith(("/", "data:")) for u in refs)


def test_spacecraft_page_residual_plot_with_gaps(
    client: TestClient, operator: dict[str, str], keys: dict[str, str], sc_id: int
) -> None:
    html = (login(client, keys["viewer"]), client.get(f"/ui/spacecraft/{sc_id}").text)[1]
    assert "No residual plot" in html  # no passes yet
    # two days with passes that carry quaternions and positions, a day without between them
    for day, seed in ((0, 1), (2, 2)):
        body = pass_csv(
            n=360,
            start_unix=T0_UNIX + day * DAY,
            step_s=10.0,
            seed=seed,
            quaternions=True,
            ephemeris=True,
        )
        r = client.post(
            f"/api/v1/spacecraft/{sc_id}/passes",
            content=body,
            headers={**operator, "Content-Type": "text/csv"},
        )
        assert r.status_code == 201, r.text
    html = client.get(f"/ui/spacecraft/{sc_id}?days=7").text
    assert len(elements(html, "svg", **{"class": "residual"})) == 1
    for axis in "xyz":
        means = [
            p
            for p in elements(html, "path")
            if p.get("data-axis") == axis and p.get("class") == "mean"
        ]
        assert len(means) == 2, axis  # one line per pass: the empty day is not bridged
    days = [r["data-day"] for r in elements(html, "rect") if r.get("class") == "rms"]
    assert days == ["2026-03-20", "2026-03-22"]
