"""The dashboard's job list follows the job events in a real browser (headless Chromium via
Playwright): a real ``magbias serve`` without a worker, an estimation started from the page
stays queued for longer than the old 5 s poll, then a ``magbias worker`` process runs it; the
row goes to running and succeeded from ``job.started`` / ``job.succeeded`` without a reload and
without a single fetch of the job table. Skips like tests/e2e/test_browser_dashboard.py
without a browser."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from app.telemetry_io import write_pass_csv
from calib_core import SimulationSpec, iso_to_unix, schedule_for, simulate
from tests.e2e.test_browser_dashboard import LAPTOP, _shot, _sign_in, chromium
from tests.helpers.factories import spacecraft_payload
from tests.helpers.servers import LiveServer, live_server

pytestmark = [pytest.mark.browser, pytest.mark.e2e]
__all__ = ["chromium"]  # the fixture, shared with the dashboard's browser tests

API = "/api/v1"
START = iso_to_unix("2026-03-20T00:00:00Z")
IGRF = {"estimation": {"orbit_geometry": {"reference_mean": "igrf"}}}
#: longer than the 5 s poll the page used to refresh the table with while a job was queued
QUEUED_S = 7.0


@pytest.fixture
def idle_server(tmp_path: Path) -> Iterator[tuple[LiveServer, dict[str, str]]]:
    """``magbias serve --no-worker`` on a fresh SQLite file, and its environment."""
    url = f"sqlite:///{tmp_path / 'magbias.db'}"
    with live_server(url, tmp_path) as server:
        yield server, {**os.environ, "MAGBIAS_DATABASE_URL": url, "MAGBIAS_DEMO": "false"}


def _spacecraft(server: LiveServer) -> int:
    sim = simulate(
        SimulationSpec(
            start_unix=START,
            hours=8.0,
            step_s=30.0,
            bias_nT=(1000.0, -800.0, 600.0),
            schedule=schedule_for("earth"),
        )
    )
    body = spacecraft_payload(tle=[sim.tle.line1, sim.tle.line2], config=IGRF)
    h = server.headers()
    sc = httpx.post(server.base_url + API + "/spacecraft", json=body, headers=h)
    assert sc.status_code == 201, sc.text
    sc_id = int(sc.json()["id"])
    r = httpx.post(
        f"{server.base_url}{API}/spacecraft/{sc_id}/passes",
        content=write_pass_csv(sim.telemetry),
        headers={**h, "Content-Type": "text/csv"},
        timeout=60,
    )
    assert r.status_code == 201, r.text
    return sc_id


def _watch_status(page: Any, job_id: str) -> None:
    """Record every change of the row's ``data-status`` (a MutationObserver sees each one,
    even two in the same task) and mark the document, which a reload would lose."""
    page.evaluate(
        """(id) => {
          window.__notReloaded = true;
          window.__statuses = [];
          const row = document.querySelector(`#jobs-table tr[data-job-id="${id}"]`);
          new MutationObserver((records) => {
            for (const r of records) window.__statuses.push(r.target.dataset.status);
          }).observe(row, {attributes: true, attributeFilter: ["data-status"]});
        }""",
        job_id,
    )


def test_job_row_follows_the_events_without_polling(
    chromium: Any, idle_server: tuple[LiveServer, dict[str, str]]
) -> None:
    server, env = idle_server
    sc = _spacecraft(server)
    ctx = chromium.new_context(viewport=LAPTOP)
    page = ctx.new_page()
    table_fetches: list[str] = []
    page.on(
        "request",
        lambda req: table_fetches.append(req.url) if req.url.endswith(f"/{sc}/jobs") else None,
    )
    worker: subprocess.Popen[bytes] | None = None
    try:
        _sign_in(page, server.base_url, server.admin_key)
        page.goto(f"{server.base_url}/ui/spacecraft/{sc}")
        page.select_option("#method", "orbit_geometry")
        page.click("#start-estimation")
        page.wait_for_url("**?job=*")
        job_id = page.url.split("job=")[1].split("#")[0]
        row = f"#jobs-table tr[data-job-id='{job_id}']"
        page.wait_for_selector("#jobs-live[data-live='open']", timeout=10_000)
        assert page.get_attribute(row, "data-status") == "queued"
        _watch_status(page, job_id)
        time.sleep(QUEUED_S)  # no worker: the job stays queued, and the page does not poll
        assert page.get_attribute(row, "data-status") == "queued"
        assert table_fetches == []

        worker = subprocess.Popen(
            [sys.executable, "-m", "app.cli", "worker"],
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        page.wait_for_selector(f"{row}[data-status='succeeded']", timeout=90_000)
        api = httpx.get(f"{server.base_url}{API}/jobs/{job_id}", headers=server.headers()).json()
        assert api["status"] == "succeeded"
        assert page.evaluate("window.__notReloaded === true")  # the same document
        assert page.evaluate("window.__statuses") == ["running", "succeeded"]
        assert table_fetches == []  # every change came from the event stream
        # the row's cells from job.succeeded: the estimate and the run time
        cells = page.locator(row)
        assert f"estimate {api['result']['estimate_id']}" in cells.locator("td.detail").inner_text()
        assert cells.locator("td.duration").inner_text().endswith(" s")
        assert cells.locator(".badge").inner_text() == "succeeded"
        _shot(page, "jobs-live.png")
    finally:
        if worker is not None:
            worker.terminate()
            worker.wait(timeout=30)
        ctx.close()
