"""The dashboard in a real browser: headless Chromium (Debian's /usr/bin/chromium, driven by
Playwright) against a real ``magbias serve`` (in-process worker, demo seeding, temporary SQLite
database). Screenshots go to ``test-output/browser/``.

Without Chromium or Playwright these tests skip, unless ``MAGBIAS_REQUIRE_BROWSER=1`` (CI),
where a missing browser fails them.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import pytest

from tests.helpers import ROOT
from tests.helpers.servers import free_port

pytestmark = [pytest.mark.browser, pytest.mark.e2e]

CHROMIUM = os.environ.get("MAGBIAS_CHROMIUM", "/usr/bin/chromium")
REQUIRED = os.environ.get("MAGBIAS_REQUIRE_BROWSER") == "1"
SHOTS = ROOT / "test-output" / "browser"
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
#: the issue's promise: a newcomer sees the demo's bias history within a minute of starting
FIRST_RESULTS_S = 60.0
LAPTOP = {"width": 1366, "height": 768}


def _missing(reason: str) -> None:
    if REQUIRED:
        pytest.fail(f"{reason} (MAGBIAS_REQUIRE_BROWSER=1)")
    pytest.skip(reason)


@dataclass
class Served:
    base_url: str
    admin_key: str
    started: float
    env: dict[str, str]
    workdir: Path


@pytest.fixture(scope="module")
def chromium() -> Iterator[Any]:
    if not (os.path.isfile(CHROMIUM) and os.access(CHROMIUM, os.X_OK)):
        _missing(f"no Chromium at {CHROMIUM} (Debian package 'chromium')")
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        _missing("Playwright for Python is not installed (pip install playwright)")
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)
        try:
            yield browser
        finally:
            browser.close()


@pytest.fixture(scope="module")
def served(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Served]:
    """``magbias serve`` with the worker and demo seeding, as a newcomer would start it."""
    workdir = tmp_path_factory.mktemp("browser")
    port = free_port()
    env = {
        **os.environ,
        "MAGBIAS_DATABASE_URL": f"sqlite:///{workdir / 'magbias.db'}",
        "MAGBIAS_HOST": "127.0.0.1",
        "MAGBIAS_PORT": str(port),
        "MAGBIAS_DEMO": "1",
    }
    out, err = (workdir / "serve.out").open("wb"), (workdir / "serve.err").open("wb")
    started = time.monotonic()
    proc = subprocess.Popen(
        [sys.executable, "-m", "app.cli", "serve", "--no-scheduler"],
        cwd=workdir,
        env=env,
        stdout=out,
        stderr=err,
    )
    base = f"http://127.0.0.1:{port}"
    try:
        while True:
            if proc.poll() is not None:
                raise RuntimeError((workdir / "serve.err").read_text()[-3000:])
            try:
                if httpx.get(base + "/readyz", timeout=1).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            if time.monotonic() - started > FIRST_RESULTS_S:
                raise RuntimeError("server not ready: " + (workdir / "serve.err").read_text())
            time.sleep(0.1)
        key = (workdir / "magbias-admin.key").read_text().strip()
        yield Served(base, key, started, env, workdir)
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        out.close()
        err.close()


def _sign_in(page: Any, base: str, key: str) -> None:
    page.goto(base + "/ui/fleet")
    assert "/ui/login" in page.url
    page.fill("#key", key)
    page.click("#sign-in")
    page.wait_for_url(base + "/ui/fleet")


def _shot(page: Any, name: str) -> Path:
    SHOTS.mkdir(parents=True, exist_ok=True)
    path = SHOTS / name
    page.screenshot(path=str(path), full_page=True)
    assert path.stat().st_size > 10_000
    return path


def test_operator_sees_the_demo_and_starts_an_estimation(chromium: Any, served: Served) -> None:
    ctx = chromium.new_context(viewport=LAPTOP)
    page = ctx.new_page()
    try:
        page.goto(served.base_url + "/ui/fleet")
        page.fill("#key", "mbk_wrong")
        page.click("#sign-in")
        assert "unknown or revoked API key" in page.inner_text("main")
        page.fill("#key", served.admin_key)
        page.click("#sign-in")
        page.wait_for_url(served.base_url + "/ui/fleet")
        row = page.locator("#fleet tbody tr").filter(has_text="DEMOSAT-1")
        assert row.count() == 1
        page.click("text=DEMOSAT-1")
        page.wait_for_url("**/ui/spacecraft/*")

        # the demo's seven daily estimations, all methods, land within a minute of the start
        want = 7 * 2  # twostep and attitude_ls determine every axis every day
        while True:
            valid = {
                a: page.locator(f"svg.bias-history circle.pt.valid[data-axis='{a}']").count()
                for a in "xyz"
            }
            if min(valid.values()) >= want:
                break
            assert time.monotonic() - served.started < FIRST_RESULTS_S, valid
            time.sleep(1.0)
            page.reload()
        took = time.monotonic() - served.started
        print(f"demo bias history complete {took:.1f} s after 'magbias serve' started")
        for a in "xyz":
            assert page.locator(f"svg.bias-history path.line[data-axis='{a}']").count() >= 2
            assert page.locator(f"svg.bias-history polygon.band[data-axis='{a}']").count() >= 2
        # the patent's estimator cannot determine the cross-track axis: drawn as not valid
        assert page.locator("svg.bias-history .pt.invalid[data-axis='y']").count() == 7
        for mode in ("earth", "sun"):
            assert page.locator(f"svg.mode-timeline rect.segment[data-mode='{mode}']").count() > 5
        assert page.locator("svg.mode-timeline rect.pass").count() == 7
        # readable on a laptop: the plot fills the width and nothing scrolls sideways
        box = page.locator("svg.bias-history").bounding_box()
        assert box is not None and box["width"] > 0.6 * LAPTOP["width"]
        assert page.evaluate("document.documentElement.scrollWidth <= window.innerWidth")
        assert "magnetometer frame" in page.inner_text("#history")
        _shot(page, "spacecraft.png")

        page.select_option("#method", "twostep")
        page.click("#start-estimation")
        page.wait_for_url("**/ui/spacecraft/*?job=*")
        job_id = page.url.split("job=")[1].split("#")[0]
        job_row = page.locator(f"#jobs-table tr[data-job-id='{job_id}']")
        assert job_row.count() == 1
        assert "twostep" in job_row.inner_text()
        deadline = time.monotonic() + 30
        while job_row.get_attribute("data-status") != "succeeded":
            assert job_row.get_attribute("data-status") in ("queued", "running")
            assert time.monotonic() < deadline, (
                job_row.inner_text(),
                (served.workdir / "serve.err").read_text()[-4000:],
            )
            time.sleep(0.5)
            page.reload()  # (a goto that changes only the #fragment would not reload)
            job_row = page.locator(f"#jobs-table tr[data-job-id='{job_id}']")
        _shot(page, "spacecraft-after-estimation.png")

        page.goto(served.base_url + "/ui/fleet")
        cells = page.locator("#fleet td.axis.valid")
        assert cells.count() == 3
        _shot(page, "fleet.png")
        page.click("text=Sign out")
        page.wait_for_url("**/ui/login")
        page.goto(served.base_url + "/ui/fleet")
        assert "/ui/login" in page.url
    finally:
        ctx.close()


def test_viewer_has_no_estimation_button(chromium: Any, served: Served) -> None:
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "app.cli",
            "apikey",
            "create",
            "--name",
            "ui-viewer",
            "--role",
            "viewer",
        ],
        cwd=served.workdir,
        env=served.env,
        capture_output=True,
        text=True,
        check=True,
        timeout=60,
    )
    viewer_key = out.stdout.strip().splitlines()[-1]
    ctx = chromium.new_context(viewport=LAPTOP)
    page = ctx.new_page()
    try:
        _sign_in(page, served.base_url, viewer_key)
        assert "viewer" in page.inner_text("header")
        page.click("text=DEMOSAT-1")
        page.wait_for_url("**/ui/spacecraft/*")
        assert page.locator("#start-estimation").count() == 0
        # the cookie is HttpOnly: page scripts cannot read the key
        assert "mbk_" not in page.evaluate("document.cookie")
        sc_path = page.url.split(served.base_url)[1].split("?")[0]
        csrf = page.evaluate("document.querySelector('input[name=csrf]').value")
        r = ctx.request.post(
            f"{served.base_url}{sc_path}/estimations",
            form={"csrf": csrf, "method": "twostep"},
            max_redirects=0,
        )
        assert r.status == 403
    finally:
        ctx.close()
