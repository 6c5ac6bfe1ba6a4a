"""Dashboard rendering time: the spacecraft page and the fleet page over a temporary SQLite
database holding a year of nightly estimates of three methods (1,095 estimates), plus the demo
week of passes.

Usage: ``.venv/bin/python bench/ui_pages.py [--days D] [--repeat R]``. Prints the best of R
requests (through the ASGI app, no network) for each page and the page sizes.
"""

from __future__ import annotations

import argparse
import re
import tempfile
import time
from pathlib import Path

import numpy as np
from fastapi.testclient import TestClient

from app.db.migrate import upgrade_head
from app.db.session import write_session
from app.demo import seed_demo
from app.main import create_app
from app.services.auth import create_key
from app.services.estimates import store_estimates
from calib_core import EstimateResult, iso_to_unix

DAY = 86400.0


def _result(method: str, t_end: float, rng: np.random.Generator) -> EstimateResult:
    valid = np.array([True, method != "orbit_geometry", method != "orbit_geometry"])
    return EstimateResult(
        method=method,
        bias_nT=np.array([1000.0, -800.0, 600.0]) + rng.normal(0, 10, 3),
        sigma_nT=rng.uniform(5, 60, 3),
        valid_axes=valid,
        valid_from_unix=t_end - DAY,
        valid_to_unix=t_end,
        samples_used=8000,
        samples_rejected=80,
        windows=14,
        config={"method": method},
    )


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--days", type=int, default=365)
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        url = f"sqlite:///{Path(tmp) / 'bench.db'}"
        upgrade_head(url)
        from app.settings import Settings

        settings = Settings(database_url=url, demo=False)
        app = create_app(settings)
        now = iso_to_unix("2026-12-01T00:00:00Z")
        seed = seed_demo(app.state.sessionmaker, settings, now_unix=now)
        assert seed is not None
        rng = np.random.default_rng(1)
        with write_session(app.state.sessionmaker) as s:
            key = create_key(s, name="bench", role="operator")[1]
            for d in range(args.days):
                t = seed.end_unix - (args.days - d) * DAY
                results = [_result(m, t, rng) for m in ("orbit_geometry", "twostep", "attitude_ls")]
                store_estimates(s, seed.spacecraft_id, None, results, alert_sigma=5.0)
            s.commit()
        with TestClient(app) as c:
            page = c.get("/ui/login").text
            token = re.search(r'name="token" value="([^"]+)"', page)
            assert token is not None
            c.post("/ui/login", data={"key": key, "token": token.group(1)})
            sc = seed.spacecraft_id
            paths = ("/ui/fleet", f"/ui/spacecraft/{sc}?days=7", f"/ui/spacecraft/{sc}?days=365")
            for path in paths:
                best = float("inf")
                size = 0
                for _ in range(args.repeat):
                    t0 = time.perf_counter()
                    r = c.get(path)
                    best = min(best, time.perf_counter() - t0)
                    assert r.status_code == 200, r.text[:500]
                    size = len(r.content)
                print(f"{path:32s} best {best * 1000:7.1f} ms   {size / 1024:7.1f} KiB")


if __name__ == "__main__":
    main()
