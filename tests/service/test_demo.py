"""Demo seeding: what is stored, that it happens once and only into an empty database, that
its estimations recover the simulated truth, and that ``magbias serve`` runs it on start."""

from __future__ import annotations

from pathlib import Path

import httpx
import numpy as np
import pytest
from sqlalchemy import func, select

from app import demo
from app.db.jobs_models import Estimate, Job
from app.db.models import Pass, Spacecraft
from app.jobs.worker import Worker
from app.services.passes import load_samples
from app.settings import Settings
from calib_core import true_bias_at
from tests.helpers.factories import spacecraft_payload
from tests.helpers.servers import live_server
from tests.helpers.sim_cases import HONESTY_FLOOR_NT

NOW = 1_796_000_000.0  # 2026-11-30T00:53:20Z
DAY = 86400.0


def _count(sessions, model) -> int:  # type: ignore[no-untyped-def]
    with sessions() as s:
        return int(s.execute(select(func.count()).select_from(model)).scalar_one())


def test_seeds_a_week_once(sessions, settings: Settings) -> None:  # type: ignore[no-untyped-def]
    lines: list[str] = []
    seed = demo.seed_demo(sessions, settings, now_unix=NOW, say=lines.append)
    assert seed is not None
    # a week ending at the last full hour, one pass per day, one sample a minute
    assert seed.end_unix == 1_795_996_800.0 and seed.start_unix == seed.end_unix - 7 * DAY
    assert seed.samples == 7 * 1440 and len(seed.pass_ids) == 7 and len(seed.job_ids) == 7
    assert any("demo:" in ln and "seeding DEMOSAT-1" in ln for ln in lines)
    assert sum("uploaded pass" in ln for ln in lines) == 7
    with sessions() as s:
        (sc,) = s.execute(select(Spacecraft)).scalars()
        assert sc.name == "DEMOSAT-1" and sc.config["estimation"]["method"] == "all"
        passes = list(s.execute(select(Pass).order_by(Pass.start_unix)).scalars())
        starts = np.array([p.start_unix for p in passes])
        assert np.allclose(np.diff(starts), DAY) and starts[0] == seed.start_unix
        assert all(p.modes == ["earth", "sun"] for p in passes)
        assert all({"quaternion", "mtq"} <= set(p.columns) for p in passes)
        tm = load_samples(s, sc.id, None, None)
        assert len(tm) == seed.samples
        # the mixed schedule: 6 h EP then 2 h SP, repeated
        sun = np.mean(tm.mode == "sun")
        assert sun == pytest.approx(0.25, abs=1e-9)
        jobs = list(s.execute(select(Job).order_by(Job.id)).scalars())
        assert [j.status for j in jobs] == ["queued"] * 7
        assert [j.params["trigger"] for j in jobs] == ["demo"] * 7
        assert [j.params["from_unix"] for j in jobs] == [p.start_unix for p in passes]
        assert [j.params["to_unix"] for j in jobs] == [p.end_unix for p in passes]
    # never twice
    assert demo.seed_demo(sessions, settings, now_unix=NOW + DAY) is None
    assert _count(sessions, Spacecraft) == 1 and _count(sessions, Pass) == 7
    assert _count(sessions, Job) == 7


def test_never_seeds_a_database_with_spacecraft(sessions, settings: Settings, client, admin):  # type: ignore[no-untyped-def]
    r = client.post("/api/v1/spacecraft", json=spacecraft_payload(), headers=admin)
    assert r.status_code == 201
    assert demo.seed_demo(sessions, settings, now_unix=NOW) is None
    assert _count(sessions, Spacecraft) == 1 and _count(sessions, Pass) == 0


def test_off_switch(settings: Settings, sessions) -> None:  # type: ignore[no-untyped-def]
    assert settings.demo is False  # the test settings
    assert demo.seed_demo_on_start(settings) is None
    assert _count(sessions, Spacecraft) == 0
    on = settings.model_copy(update={"demo": True})
    assert demo.seed_demo_on_start(on) is not None
    assert _count(sessions, Spacecraft) == 1


def test_demo_estimations_recover_the_truth(sessions, settings: Settings) -> None:  # type: ignore[no-untyped-def]
    """Run the seeded jobs; every valid axis of every estimate lies within 3 sigma + the
    documented floor + half a day of drift (a constant fitted to one day of a drifting bias) of
    the simulated bias at its epoch, and the methods with a field model see the drift."""
    seed = demo.seed_demo(sessions, settings, now_unix=NOW)
    assert seed is not None
    w = Worker(sessions, settings)
    while w.run_once():
        pass
    with sessions() as s:
        jobs = list(s.execute(select(Job)).scalars())
        assert {j.status for j in jobs} == {"succeeded"}
        ests = list(s.execute(select(Estimate).order_by(Estimate.epoch_unix)).scalars())
    assert {e.method for e in ests} == {"orbit_geometry", "twostep", "attitude_ls"}
    assert len(ests) == 21
    drift = np.abs(np.asarray(demo.DEMO_DRIFT_NT_PER_DAY))
    checked = 0
    for e in ests:
        truth = true_bias_at(seed.truth, e.epoch_unix)
        for i in range(3):
            if e.valid_axes[i]:
                err = abs(float(e.bias_nT[i]) - truth[i])
                tol = 3 * float(e.sigma_nT[i]) + HONESTY_FLOOR_NT + 0.5 * drift[i]
                assert err <= tol, (e.method, "xyz"[i], err, tol)
                checked += 1
    assert checked >= 2 * 7 * 3  # twostep and attitude_ls determine every axis every day
    # the patent's model-free estimator leaves the radial/cross-track rows undetermined
    og = [e for e in ests if e.method == "orbit_geometry"]
    assert not any(e.valid_axes[1] for e in og)
    for method in ("twostep", "attitude_ls"):
        rows = [e for e in ests if e.method == method]
        t = np.array([e.epoch_unix for e in rows]) / DAY
        b = np.array([e.bias_nT for e in rows], dtype=np.float64)
        slope = np.polyfit(t, b, 1)[0]
        assert np.allclose(slope, demo.DEMO_DRIFT_NT_PER_DAY, atol=6.0), (method, slope)


@pytest.mark.e2e
def test_serve_seeds_on_first_start_only(tmp_path: Path, sqlite_template: Path) -> None:
    url = f"sqlite:///{tmp_path / 'demo.db'}"
    with live_server(url, tmp_path, MAGBIAS_DEMO="1") as srv:
        out = srv.stdout_path.read_text()
        scs = httpx.get(f"{srv.base_url}/api/v1/spacecraft", headers=srv.headers()).json()
    lines = out.splitlines()
    seeding = [i for i, ln in enumerate(lines) if ln.startswith("demo:")]
    listening = [i for i, ln in enumerate(lines) if ln.startswith("magbias listening")]
    assert len(seeding) >= 9 and listening and max(seeding) < listening[0]
    assert [s["name"] for s in scs] == ["DEMOSAT-1"]
    with live_server(url, tmp_path, MAGBIAS_DEMO="1") as srv:
        again = srv.stdout_path.read_text()
        scs = httpx.get(f"{srv.base_url}/api/v1/spacecraft", headers=srv.headers()).json()
    assert "demo:" not in again
    assert len(scs) == 1
