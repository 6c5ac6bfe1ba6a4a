"""The operator's loop in a real browser (headless Chromium via Playwright, against a real
``magbias serve`` with the demo): approve an estimate, mark it uplinked, see the on-board bias
and the audit entry; the job list updated live from the event stream; a key limited to one
spacecraft gets 404 pages for another. Skips like tests/e2e/test_browser_dashboard.py without a
browser."""

from __future__ import annotations

import subprocess
import sys
import time
from typing import Any

import httpx
import pytest

from tests.e2e.test_browser_dashboard import (
    FIRST_RESULTS_S,
    LAPTOP,
    Served,
    _shot,
    _sign_in,
    chromium,
    served,
)
from tests.helpers.factories import spacecraft_payload

pytestmark = [pytest.mark.browser, pytest.mark.e2e]
__all__ = ["chromium", "served"]  # the fixtures, shared with the dashboard's browser tests


def _cli_key(served: Served, *args: str) -> str:
    out = subprocess.run(
        [sys.executable, "-m", "app.cli", "apikey", "create", *args],
        cwd=served.workdir,
        env=served.env,
        capture_output=True,
        text=True,
        check=True,
        timeout=60,
    )
    return out.stdout.strip().splitlines()[-1]


#: seconds the demo's estimation jobs may take, from the server's start, on a loaded machine
DEMO_JOBS_S = 300.0


def _demo_jobs_done(served: Served) -> None:
    """Wait until no job is queued or running: the page lists the newest estimates
    (``APPROVAL_ESTIMATES``), so demo jobs still finishing could push the chosen row off it
    between the click and the page that confirms the approval."""
    auth = {"Authorization": f"Bearer {served.admin_key}"}
    while True:
        open_jobs = sum(
            int(
                httpx.get(
                    f"{served.base_url}/api/v1/jobs",
                    params={"status": state, "limit": 1},
                    headers=auth,
                    timeout=30,
                ).headers["x-total-count"]
            )
            for state in ("queued", "running")
        )
        if open_jobs == 0:
            return
        assert time.monotonic() - served.started < DEMO_JOBS_S, f"{open_jobs} jobs still open"
        time.sleep(1.0)


def _demo_page(page: Any, served: Served) -> str:
    """Open DEMOSAT-1's page once its demo jobs are done and an estimate can be approved; its
    path."""
    _demo_jobs_done(served)
    page.click("text=DEMOSAT-1")
    page.wait_for_url("**/ui/spacecraft/*")
    while page.locator("button.approve").count() == 0:
        assert time.monotonic() - served.started < 2 * FIRST_RESULTS_S, "no approvable estimate"
        time.sleep(1.0)
        page.reload()
    return str(page.url.split(served.base_url)[1].split("?")[0].split("#")[0])


def test_approve_then_mark_uplinked_in_the_browser(chromium: Any, served: Served) -> None:
    ctx = chromium.new_context(viewport=LAPTOP)
    page = ctx.new_page()
    try:
        _sign_in(page, served.base_url, served.admin_key)
        path = _demo_page(page, served)
        first = page.locator("button.approve").first
        est_id = first.get_attribute("data-estimate-id")
        assert "passes" in page.locator(f"tr[data-estimate-id='{est_id}'] td.checks").inner_text()
        first.click()
        page.wait_for_url("**?approved=*")
        assert "approved (" in page.locator(f"tr[data-estimate-id='{est_id}']").inner_text()
        row = page.locator("#uplinks-table tr[data-uplinked='no']").first
        ap_id = row.get_attribute("data-approval-id")
        row.locator("input[name=effective]").fill("2026-03-20T12:00:00Z")
        row.locator("input[name=note]").fill("browser")
        row.locator("button.mark-uplinked").click()
        page.wait_for_url("**?uplinked=*")
        done = page.locator(f"#uplinks-table tr[data-approval-id='{ap_id}']")
        assert done.get_attribute("data-uplinked") == "yes"
        assert "effective 2026-03-20T12:00:00.000Z" in done.inner_text()
        src = page.inner_text("#onboard-source")
        assert "recorded uplinks" in src and f"approval {ap_id}" in src
        _shot(page, "spacecraft-uplinked.png")

        # the job list follows the event stream: no reload until the job has succeeded
        page.select_option("#method", "twostep")
        page.click("#start-estimation")
        page.wait_for_url("**?job=*")
        job_id = page.url.split("job=")[1].split("#")[0]
        page.wait_for_selector("#jobs-live[data-live='open']", timeout=10_000)
        page.wait_for_selector(
            f"#jobs-table tr[data-job-id='{job_id}'][data-status='succeeded']", timeout=60_000
        )
        assert page.url.endswith(f"?job={job_id}#jobs")  # the same page, never reloaded

        page.goto(f"{served.base_url}/ui/audit?action=uplink.record")
        rows = page.locator("#audit-table tr[data-action='uplink.record']")
        assert rows.count() == 1 and f"approval_id={ap_id}" in rows.first.inner_text()
        assert path.startswith("/ui/spacecraft/")
    finally:
        ctx.close()


def test_limited_key_gets_404_pages_for_other_spacecraft(chromium: Any, served: Served) -> None:
    other = httpx.post(
        served.base_url + "/api/v1/spacecraft",
        json=spacecraft_payload(name="OTHER-SAT"),
        headers={"Authorization": f"Bearer {served.admin_key}"},
    ).json()["id"]
    key = _cli_key(
        served, "--name", "ui-limited", "--role", "operator", "--spacecraft", "DEMOSAT-1"
    )
    ctx = chromium.new_context(viewport=LAPTOP)
    page = ctx.new_page()
    try:
        _sign_in(page, served.base_url, key)
        fleet = page.inner_text("#fleet")
        assert "DEMOSAT-1" in fleet and "OTHER-SAT" not in fleet
        for suffix in ("", "/jobs"):
            resp = page.goto(f"{served.base_url}/ui/spacecraft/{other}{suffix}")
            assert resp is not None and resp.status == 404, suffix
            hidden = page.inner_text("main")
            assert f"spacecraft {other} not found" in hidden
            # the same page as for a spacecraft that does not exist: nothing to enumerate
            missing = page.goto(f"{served.base_url}/ui/spacecraft/999999{suffix}")
            assert missing is not None and missing.status == 404
            assert page.inner_text("main").replace("999999", str(other)) == hidden
        own = page.goto(served.base_url + "/ui/fleet")
        assert own is not None and own.status == 200
        page.click("text=DEMOSAT-1")
        page.wait_for_url("**/ui/spacecraft/*")
        assert page.locator("#approvals").count() == 1
        _shot(page, "limited-key.png")
    finally:
        ctx.close()
