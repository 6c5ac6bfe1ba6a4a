"""End to end: a real ``magbias serve --no-worker`` and separate ``magbias worker`` processes,
talking HTTP. Simulated passes are uploaded, an estimation is triggered and run by a worker;
the current bias is checked against the simulation's truth, then the history and the corrected
samples (= raw - Delta(t), exactly). Fault tests: a worker killed with SIGKILL mid-job (the job
is re-run by another worker and succeeds, once), a worker stopped with SIGTERM mid-job
(finishes it), a job that keeps failing (dead after its retries, with its error), while the API
keeps answering."""

from __future__ import annotations

import contextlib
import itertools
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from sqlalchemy import text

from app.db.session import make_engine
from app.telemetry_io import iter_samples_csv, write_pass_csv
from calib_core import EstimateResult, Simulation, SimulationSpec, Telemetry, schedule_for, simulate
from tests.helpers import PG_URL
from tests.helpers.databases import postgres_schema_url
from tests.helpers.servers import LiveServer, live_server
from tests.helpers.sim_cases import BIAS, START, scenario

pytestmark = pytest.mark.e2e

ENV = {
    "MAGBIAS_JOB_LEASE_S": "3",
    "MAGBIAS_JOB_HEARTBEAT_S": "0.5",
    "MAGBIAS_WORKER_POLL_S": "0.2",
    "MAGBIAS_JOB_RETRY_BASE_S": "0.3",
    "MAGBIAS_JOB_MAX_ATTEMPTS": "3",
    "MAGBIAS_WORKER_SHUTDOWN_GRACE_S": "30",
}
#: orbit_geometry with the IGRF mean on an all-EP day: every axis within this of the truth
TRUTH_TOLERANCE_NT = 15.0
IGRF = {"estimation": {"orbit_geometry": {"reference_mean": "igrf"}}}


@dataclass
class Stack:
    server: LiveServer
    database_url: str
    workdir: Path
    answers: list[int] = field(default_factory=list)

    @property
    def api(self) -> str:
        return self.server.base_url + "/api/v1"

    def get(self, path: str, **kw: Any) -> httpx.Response:
        r = httpx.get(self.api + path, headers=self.server.headers(), timeout=30, **kw)
        self.answers.append(r.status_code)
        return r

    def post(self, path: str, headers: dict[str, str] | None = None, **kw: Any) -> httpx.Response:
        h = {**self.server.headers(), **(headers or {})}
        return httpx.post(self.api + path, headers=h, timeout=60, **kw)

    @contextlib.contextmanager
    def worker(self, name: str) -> Iterator[subprocess.Popen[bytes]]:
        """A ``magbias worker`` process (SIGTERM on exit)."""
        env = {**os.environ, **ENV, "MAGBIAS_DATABASE_URL": self.database_url}
        with (self.workdir / f"{name}.err").open("wb") as err:
            proc = subprocess.Popen(
                [sys.executable, "-m", "app.cli", "worker"],
                cwd=self.workdir,
                env=env,
                stdout=subprocess.DEVNULL,
                stderr=err,
            )
        try:
            yield proc
        finally:
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
                try:
                    proc.wait(timeout=40)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()

    def log(self, name: str) -> str:
        return (self.workdir / f"{name}.err").read_text()


@pytest.fixture(
    scope="module", params=["sqlite", pytest.param("postgres", marks=pytest.mark.postgres)]
)
def stack(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory, sqlite_template: Path
) -> Iterator[Stack]:
    workdir = tmp_path_factory.mktemp(f"e2e-{request.param}")
    with contextlib.ExitStack() as es:
        if request.param == "sqlite":
            shutil.copy(sqlite_template, workdir / "magbias.db")
            url = f"sqlite:///{workdir / 'magbias.db'}"
        else:
            if not PG_URL:
                pytest.skip("MAGBIAS_TEST_POSTGRES_URL is not set")
            url = es.enter_context(postgres_schema_url(PG_URL))
        server = es.enter_context(live_server(url, workdir, **ENV))
        yield Stack(server, url, workdir)


def wait_for(
    stack: Stack, job_id: int, pred: Callable[[dict[str, Any]], bool], timeout_s: float = 90.0
) -> dict[str, Any]:
    """Poll the job (and liveness) until ``pred``; every answer must be 200."""
    deadline = time.monotonic() + timeout_s
    while True:
        job = stack.get(f"/jobs/{job_id}").json()
        assert stack.get("/healthz").status_code == 200
        if pred(job):
            return job
        if time.monotonic() > deadline:
            raise AssertionError(f"job {job_id} stuck: {job}")
        time.sleep(0.02)


@lru_cache(maxsize=1)
def dense_day() -> Simulation:
    """A day of Earth pointing at 1 Hz (86,400 samples): estimating it with every method takes
    a worker long enough to be interrupted mid-job."""
    return simulate(
        SimulationSpec(
            start_unix=START, hours=24.0, step_s=1.0, bias_nT=BIAS, schedule=schedule_for("earth")
        )
    )


def new_spacecraft(stack: Stack, sim: Simulation, name: str) -> int:
    r = stack.post(
        "/spacecraft",
        json={
            "name": name,
            "norad_id": sim.tle.norad_id,
            "tle": [sim.tle.line1, sim.tle.line2],
            "config": IGRF,
        },
    )
    assert r.status_code == 201, r.text
    return int(r.json()["id"])


def upload_day(stack: Stack, sc: int, tm: Telemetry, parts: int = 4) -> list[int]:
    ids = []
    edges = np.linspace(0, len(tm), parts + 1).astype(int)
    for a, b in itertools.pairwise(edges):
        body = write_pass_csv(tm.select(slice(int(a), int(b))))
        r = stack.post(
            f"/spacecraft/{sc}/passes", content=body, headers={"Content-Type": "text/csv"}
        )
        r.raise_for_status()
        ids.append(int(r.json()["id"]))
    return ids


def start_estimation(stack: Stack, sc: int, **body: Any) -> int:
    r = stack.post(f"/spacecraft/{sc}/estimations", json={"method": "orbit_geometry", **body})
    assert r.status_code == 202, r.text
    return int(r.json()["job_id"])


def expected_corrected(tm: Telemetry, est: EstimateResult) -> np.ndarray:
    """raw - Delta(t) for a single estimate: its polynomial over its validity, its bias_nT
    (Delta at the epoch) after it, nothing before it."""
    t = tm.time_unix
    inside = (t >= est.valid_from_unix) & (t <= est.valid_to_unix)
    after = t > est.valid_to_unix
    delta = np.zeros_like(tm.b_nT)
    delta[inside] = est.correction_nT(t[inside], tm.mode[inside])
    delta[after] = est.correction_nT(np.full(int(after.sum()), est.epoch_unix), tm.mode[after])
    out: np.ndarray = tm.b_nT - delta
    return out


def test_estimation_end_to_end(stack: Stack) -> None:
    sim = scenario("ep_day")  # 24 h, all Earth pointing, 10 s cadence
    sc = new_spacecraft(stack, sim, "E2E-EP")
    upload_day(stack, sc, sim.telemetry)
    with stack.worker("w-main"):
        jid = start_estimation(stack, sc)
        job = wait_for(stack, jid, lambda j: j["status"] in ("succeeded", "failed"))
    assert job["status"] == "succeeded", job
    assert job["attempts"] == 1

    cur = stack.get(f"/spacecraft/{sc}/bias/current").json()
    assert cur["valid_axes"] == [True, True, True]
    err_nT = np.asarray(cur["bias_nT"]) - np.asarray(BIAS)
    assert np.all(np.abs(err_nT) < TRUTH_TOLERANCE_NT), err_nT
    eid = job["result"]["estimate_id"]
    assert (
        cur["estimate_id"] == eid and [s["estimate_id"] for s in cur["axis_sources"]] == [eid] * 3
    )

    hist = stack.get(f"/spacecraft/{sc}/bias/history").json()
    assert [(h["id"], h["job_id"], h["accepted"], h["alert"]) for h in hist] == [
        (eid, jid, True, False)
    ]
    hist_csv = stack.get(f"/spacecraft/{sc}/bias/history", params={"format": "csv"}).text
    assert hist_csv.splitlines()[1].startswith(f"{eid},{jid},orbit_geometry,")

    est = EstimateResult.from_dict(job["result"])
    r = stack.get(f"/spacecraft/{sc}/corrected")
    assert r.status_code == 200
    assert r.headers["X-Magbias-Estimate-Ids"] == str(eid)
    tm = sim.telemetry
    expected = b"".join(iter_samples_csv(tm.time_unix, expected_corrected(tm, est)))
    assert r.content == expected
    # and the correction removes the true bias: corrected - true field is noise-sized
    rows = np.loadtxt(r.text.splitlines()[1:], delimiter=",", usecols=(1, 2, 3))
    resid_nT = rows - sim.field_true_nT
    assert np.all(np.abs(np.median(resid_nT, axis=0)) < TRUTH_TOLERANCE_NT)
    assert set(stack.answers) == {200}


def test_worker_killed_mid_job_is_rerun_by_another(stack: Stack) -> None:
    sim = dense_day()
    sc = new_spacecraft(stack, sim, "E2E-KILL")
    upload_day(stack, sc, sim.telemetry)
    jid = start_estimation(stack, sc, method="all")
    with stack.worker("w-killed") as doomed:
        job = wait_for(stack, jid, lambda j: j["status"] != "queued")
        assert job["status"] == "running", f"the job ended before the kill: {job}"
        doomed.send_signal(signal.SIGKILL)
        assert doomed.wait(timeout=10) == -signal.SIGKILL
    killed_id = job["worker_id"]
    # nobody works on it now; its lease expires and another worker takes it over
    still = stack.get(f"/jobs/{jid}").json()
    assert still["status"] == "running" and still["attempts"] == 1
    with stack.worker("w-rescue"):
        done = wait_for(stack, jid, lambda j: j["status"] in ("succeeded", "failed"))
    assert done["status"] == "succeeded" and done["attempts"] == 2, done
    assert killed_id in stack.log("w-rescue")  # "job resumed: lease expired: worker ..."
    hist = stack.get(f"/spacecraft/{sc}/bias/history").json()
    methods = sorted(done["result"]["estimate_ids"])
    assert sorted(h["method"] for h in hist) == methods  # stored once
    assert {h["job_id"] for h in hist} == {jid} and "orbit_geometry" in methods
    assert set(stack.answers) == {200}


def test_worker_stopped_mid_job_finishes_it(stack: Stack) -> None:
    sim = dense_day()
    sc = new_spacecraft(stack, sim, "E2E-TERM")
    upload_day(stack, sc, sim.telemetry)
    jid = start_estimation(stack, sc, method="all")
    with stack.worker("w-term") as w:
        job = wait_for(stack, jid, lambda j: j["status"] != "queued")
        assert job["status"] == "running", job
        w.send_signal(signal.SIGTERM)
        assert w.wait(timeout=40) == 0
    done = stack.get(f"/jobs/{jid}").json()
    assert done["status"] == "succeeded" and done["attempts"] == 1, done
    assert "shutting down" in stack.log("w-term")


def test_failing_job_ends_dead_with_its_error(stack: Stack) -> None:
    sim = scenario("ep_day")
    sc = new_spacecraft(stack, sim, "E2E-DEAD")
    (pass_id,) = upload_day(stack, sc, sim.telemetry.select(slice(0, 2000)), parts=1)
    engine = make_engine(stack.database_url)
    try:  # the stored samples become unreadable: every attempt fails
        with engine.begin() as conn:
            conn.execute(
                text("UPDATE pass_data SET blob = :b WHERE pass_id = :p"),
                {"b": b"garbage", "p": pass_id},
            )
    finally:
        engine.dispose()
    jid = start_estimation(stack, sc)
    seen: set[str] = set()
    with stack.worker("w-dead"):
        job = wait_for(
            stack, jid, lambda j: seen.add(j["status"]) or j["status"] == "failed", timeout_s=60
        )
    assert job["dead"] is True and job["state"] == "dead" and job["attempts"] == 3
    assert "corrupt blob" in job["error"] and "result" not in job
    assert "queued" in seen  # it waited for its retries
    problem = stack.get(f"/spacecraft/{sc}/bias/current")
    assert problem.status_code == 404
    stack.answers.pop()
    assert set(stack.answers) == {200}
