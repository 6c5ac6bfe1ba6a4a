"""The dashboard's operator loop through the ASGI app: approve buttons with the checks'
outcome, approving and marking uplinked (CSRF, roles, audit entries), the onboard vs total
bias and its source, the job list fragment, the audit view for admins."""

from __future__ import annotations

from typing import Any

from fastapi import FastAPI
from fastapi.testclient import TestClient

from app.db.session import write_session
from tests.helpers.estimates import make_result, store
from tests.helpers.factories import spacecraft_payload
from tests.service.test_ui_pages import csrf_of, elements, login


def _setup(client: TestClient, app: FastAPI, admin: dict[str, str]) -> tuple[int, int, int]:
    cfg = {"sensor": {"counts_per_nT": 0.5, "bias_limit_nT": 5000.0}}
    r = client.post("/api/v1/spacecraft", json=spacecraft_payload(config=cfg), headers=admin)
    sc = int(r.json()["id"])
    with write_session(app.state.sessionmaker) as s:
        (good,) = store(s, sc, make_result(bias=(1001.0, -801.0, 5.0)))
        (bad,) = store(
            s, sc, make_result(valid=(True, False, True), valid_from=2e9, valid_to=2e9 + 60)
        )
    return sc, int(good.id), int(bad.id)


def _row(html: str, **attrs: str) -> dict[str, Any]:
    (row,) = elements(html, "tr", **attrs)
    return row


def test_approve_and_mark_uplinked_from_the_dashboard(
    client: TestClient, app: FastAPI, admin: dict[str, str], keys: dict[str, str]
) -> None:
    sc, good, bad = _setup(client, app, admin)
    assert login(client, keys["operator"]).status_code == 303
    page = client.get(f"/ui/spacecraft/{sc}").text
    assert "passes" in _row(page, **{"data-estimate-id": str(good)})["text"]
    refused = _row(page, **{"data-estimate-id": str(bad)})["text"]
    assert "refused" in refused and "axis y is not valid" in refused
    buttons = elements(page, "button", **{"class": "approve"})
    assert [b["data-estimate-id"] for b in buttons] == [str(good)]  # none for the refused one
    assert "nothing yet" in elements(page, "p", id="onboard-source")[0]["text"]
    csrf = csrf_of(page)

    forged = client.post(f"/ui/spacecraft/{sc}/approvals", data={"csrf": "x", "estimate_id": good})
    assert forged.status_code == 403
    r = client.post(
        f"/ui/spacecraft/{sc}/approvals",
        data={"csrf": csrf, "estimate_id": bad},
        follow_redirects=False,
    )
    assert r.status_code == 422 and "axis y is not valid" in r.text
    r = client.post(
        f"/ui/spacecraft/{sc}/approvals",
        data={"csrf": csrf, "estimate_id": good},
        follow_redirects=False,
    )
    assert r.status_code == 303, r.text
    (ap,) = client.get(f"/api/v1/spacecraft/{sc}/bias/approvals", headers=_bearer(keys)).json()
    page = client.get(f"/ui/spacecraft/{sc}").text
    row = _row(page, **{"data-approval-id": str(ap["id"])})
    assert row["data-uplinked"] == "no" and "501, -401, 3" in row["text"]  # counts, half away

    bad_time = client.post(
        f"/ui/spacecraft/{sc}/approvals/{ap['id']}/uplink",
        data={"csrf": csrf, "effective": "soon"},
    )
    assert bad_time.status_code == 422 and "form.effective" in bad_time.text
    r = client.post(
        f"/ui/spacecraft/{sc}/approvals/{ap['id']}/uplink",
        data={"csrf": csrf, "effective": "2026-03-20T12:00:00Z", "note": "pass 7"},
        follow_redirects=False,
    )
    assert r.status_code == 303
    page = client.get(f"/ui/spacecraft/{sc}").text
    row = _row(page, **{"data-approval-id": str(ap["id"])})
    assert row["data-uplinked"] == "yes" and "2026-03-20T12:00:00.000Z" in row["text"]
    src = elements(page, "p", id="onboard-source")[0]["text"]
    assert "recorded uplinks" in src and f"approval {ap['id']}" in src

    def cells(cls: str) -> list[str]:
        found = elements(page, "td", **{"class": f"num {cls}"})
        return [e["text"].strip().replace("\u2009", "") for e in found]

    assert cells("onboard-val") == ["1001.0", "-801.0", "5.0"]
    # current total: x, z from the newer estimate (1000, 600), y from the approved one (-801)
    assert cells("residual-val") == ["-1.0", "0.0", "595.0"]

    entries = client.get(
        "/api/v1/audit",
        params={"spacecraft_id": sc},
        headers={"Authorization": "Bearer " + keys["admin"]},
    ).json()
    ui = [(e["action"], e["route"]) for e in entries if e["route"].startswith("/ui/")]
    assert ("uplink.record", "/ui/spacecraft/{spacecraft_id}/approvals/{approval_id}/uplink") in ui
    assert ("approval.create", "/ui/spacecraft/{spacecraft_id}/approvals") in ui


def _bearer(keys: dict[str, str]) -> dict[str, str]:
    return {"Authorization": "Bearer " + keys["operator"]}


def test_viewer_cannot_approve_and_sees_no_forms(
    client: TestClient, app: FastAPI, admin: dict[str, str], keys: dict[str, str]
) -> None:
    sc, good, _ = _setup(client, app, admin)
    login(client, keys["viewer"])
    page = client.get(f"/ui/spacecraft/{sc}").text
    assert not elements(page, "button", **{"class": "approve"})
    r = client.post(
        f"/ui/spacecraft/{sc}/approvals", data={"csrf": csrf_of(page), "estimate_id": good}
    )
    assert r.status_code == 403 and "operator" in r.text
    frag = client.get(f"/ui/spacecraft/{sc}/jobs")
    assert frag.status_code == 200 and "No job yet" in frag.text
    assert client.get("/ui/audit").status_code == 403
    assert client.get("/ui/spacecraft/999/jobs").status_code == 404


def test_audit_view_for_admins_filtered(
    client: TestClient, app: FastAPI, admin: dict[str, str], keys: dict[str, str]
) -> None:
    sc, _, _ = _setup(client, app, admin)
    client.post(
        f"/api/v1/spacecraft/{sc}/tles", json={"tle": spacecraft_payload()["tle"]}, headers=admin
    )
    login(client, keys["admin"])
    page = client.get("/ui/audit")
    assert page.status_code == 200
    actions = [r["data-action"] for r in elements(page.text, "tr") if "data-action" in r]
    assert {"spacecraft.create", "tle.add", "ui.login"} <= set(actions)
    only = client.get("/ui/audit", params={"action": "tle.add"}).text
    assert [r["data-action"] for r in elements(only, "tr") if "data-action" in r] == ["tle.add"]
    assert "1 entries" in only
    bad = client.get("/ui/audit", params={"from": "yesterday"})
    assert bad.status_code == 422 and "query.from" in bad.text
    assert elements(page.text, "a", href="/ui/audit")  # the admin's navigation link
