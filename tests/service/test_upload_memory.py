"""The budget of concurrent upload memory (MAGBIAS_UPLOAD_MEMORY_BYTES): an upload that cannot
reserve its worst-case parse memory answers 503 with Retry-After (before its body is read when
Content-Length is known; a chunked body as it grows) and stores nothing, while the uploads
holding the budget succeed; every outcome gives its reservation back."""

from __future__ import annotations

import asyncio
import io
import tracemalloc
import zipfile
from collections.abc import AsyncIterator
from typing import Any

import httpx
import numpy as np
import pytest
from starlette.requests import Request

from app.api.routes.passes import read_body as _read_body
from app.errors import PayloadTooLargeError, UploadMemoryBusyError
from app.main import create_app
from app.services.upload_memory import UploadMemoryBudget, default_budget_bytes
from app.settings import Settings
from app.telemetry_io import PassTooLarge, memory_bound, parse_pass
from tests.helpers.api import table_counts
from tests.helpers.factories import T0_UNIX, pass_csv, spacecraft_payload

CSV = "text/csv"
NPZ = "application/x-npz"
PARQUET = "application/vnd.apache.parquet"


def test_reservations_share_the_budget_and_are_released() -> None:
    budget = UploadMemoryBudget(1000, retry_after_s=7)
    with budget.reservation() as a:
        a.ensure(600)
        a.ensure(400)  # never shrinks
        assert a.held_bytes == 600 and budget.available_bytes == 400
        b = budget.reservation()
        with pytest.raises(UploadMemoryBusyError) as info:
            b.ensure(401)
        assert info.value.status == 503 and info.value.headers == {"Retry-After": "7"}
        assert b.held_bytes == 0 and budget.available_bytes == 400
        b.ensure(400)
        assert budget.available_bytes == 0
        b.release()
        with pytest.raises(PayloadTooLargeError, match="whole upload memory budget"):
            budget.reservation().ensure(1001)  # can never fit: 413, not 503
    assert budget.available_bytes == 1000
    with pytest.raises(RuntimeError), budget.reservation() as c:
        c.ensure(1000)
        raise RuntimeError("a failing upload")
    assert budget.available_bytes == 1000


def test_default_budget_is_two_gib_or_half_the_memory() -> None:
    total = default_budget_bytes()
    assert 0 < total <= 2 << 30
    assert Settings(upload_memory_bytes=None).upload_memory_bytes is None
    with pytest.raises(ValueError):
        Settings(upload_memory_bytes=0)


def test_memory_bound_per_format() -> None:
    assert memory_bound("text/csv; charset=utf-8", 1000) == 11_000
    assert memory_bound("application/json", 1000) == 7_000
    # compressed formats: the larger of the body bound and the declared decoded size bound
    assert memory_bound(NPZ, 1000) == 5_000
    assert memory_bound(NPZ, 1000, decoded_bytes=10**6) == 1000 + 4_500_000
    assert memory_bound("image/png", 1000) == 1000  # refused (415) before any parse


def _zeros_npz(n: int) -> bytes:
    buf = io.BytesIO()
    cols = {
        "time": T0_UNIX + np.arange(n, dtype=np.float64),
        **{c: np.zeros(n) for c in ("bx", "by", "bz")},
        "mode": np.array(["earth"] * n),
    }
    np.savez_compressed(buf, **cols)  # type: ignore[arg-type]
    return buf.getvalue()


def test_compressed_body_reserves_its_declared_decoded_size_before_inflating() -> None:
    body = _zeros_npz(2_000_000)  # 16 MB a float column, a few hundred kB deflated
    with zipfile.ZipFile(io.BytesIO(body)) as zf:
        decoded = sum(i.file_size for i in zf.infolist())
    asked: list[int] = []

    def refuse(nbytes: int) -> None:
        asked.append(nbytes)
        raise UploadMemoryBusyError("busy")

    tracemalloc.start()
    try:
        with pytest.raises(UploadMemoryBusyError):
            parse_pass(body, NPZ, reserve=refuse)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert asked == [memory_bound(NPZ, len(body), decoded)]
    assert asked[0] > 4 * decoded > 100 * len(body)
    assert peak < decoded / 8  # refused before a member was inflated
    kept: list[int] = []
    tm = parse_pass(body, NPZ, reserve=kept.append)
    assert len(tm) == 2_000_000 and kept == asked


def test_chunked_body_reserves_as_it_grows() -> None:
    sent: list[int] = []

    async def receive() -> dict[str, Any]:
        sent.append(1)
        return {"type": "http.request", "body": b"x" * 100, "more_body": len(sent) < 50}

    budget = UploadMemoryBudget(11 * 2000)
    other = budget.reservation()
    other.ensure(11 * 1000)  # another upload in flight
    held = budget.reservation()

    def reserve(n: int) -> None:
        held.ensure(memory_bound(CSV, n))

    req = Request({"type": "http", "method": "POST", "path": "/", "headers": []}, receive)
    with pytest.raises(UploadMemoryBusyError):
        asyncio.run(_read_body(req, 10**6, reserve))
    assert len(sent) == 11  # 1,100 bytes would need more than the budget: reading stopped
    assert held.held_bytes == 11 * 1000
    held.release()
    # with Content-Length the whole bound is reserved before anything is read
    sent.clear()
    headers = [(b"content-length", b"2000")]
    req = Request({"type": "http", "method": "POST", "path": "/", "headers": headers}, receive)
    with pytest.raises(UploadMemoryBusyError):
        asyncio.run(_read_body(req, 10**6, reserve))
    assert sent == [] and held.held_bytes == 0
    other.release()
    assert budget.available_bytes == budget.total_bytes


async def _held_body(body: bytes, go: asyncio.Event) -> AsyncIterator[bytes]:
    """A chunked body: all of ``body``, then the end of the stream only once ``go`` is set."""
    yield body
    await go.wait()


def test_uploads_beyond_the_budget_get_503_and_store_nothing(db_url: str, keys) -> None:
    first = pass_csv(n=300)
    second = pass_csv(n=300, start_unix=T0_UNIX + 1e5)
    third = pass_csv(n=300, start_unix=T0_UNIX + 2e5)
    need = memory_bound(CSV, max(len(first), len(second), len(third)))
    app = create_app(Settings(database_url=db_url, upload_memory_bytes=2 * need + need // 2))
    budget: UploadMemoryBudget = app.state.upload_memory
    auth = {"Authorization": f"Bearer {keys['operator']}", "Content-Type": CSV}
    admin = {"Authorization": f"Bearer {keys['admin']}"}

    async def run() -> None:
        transport = httpx.ASGITransport(app=app)
        async with httpx.AsyncClient(transport=transport, base_url="http://t") as c:
            sc = await c.post("/api/v1/spacecraft", json=spacecraft_payload(), headers=admin)
            url = f"/api/v1/spacecraft/{sc.json()['id']}/passes"
            go = asyncio.Event()
            # two uploads in flight hold two bounds of the budget ...
            held = [
                asyncio.create_task(c.post(url, content=_held_body(b, go), headers=auth))
                for b in (first, second)
            ]
            for _ in range(200):
                if budget.available_bytes < need:
                    break
                await asyncio.sleep(0.01)
            assert budget.available_bytes < need
            # ... so a third is refused before its body is read, and a chunked one as it grows
            refused = [
                await c.post(url, content=third, headers=auth),
                await c.post(url, content=_held_body(third, asyncio.Event()), headers=auth),
            ]
            for r in refused:
                assert r.status_code == 503, r.text
                assert r.headers["content-type"].startswith("application/problem+json")
                assert int(r.headers["Retry-After"]) > 0
                assert r.json()["type"] == "urn:magbias:problem:upload-memory-busy"
            assert table_counts(app)["passes"] == 0
            go.set()
            assert [(await t).status_code for t in held] == [201, 201]
            assert budget.available_bytes == budget.total_bytes
            # the retry once the budget is free succeeds
            assert (await c.post(url, content=third, headers=auth)).status_code == 201
            # errors give the reservation back: 422, 409 (overlap), 415
            bad = third.replace(b"earth", b"", 1)
            assert (await c.post(url, content=bad, headers=auth)).status_code == 422
            overlap = pass_csv(n=300, start_unix=T0_UNIX + 1e5 + 5)
            assert (await c.post(url, content=overlap, headers=auth)).status_code == 409
            other = {**auth, "Content-Type": "image/png"}
            assert (await c.post(url, content=third, headers=other)).status_code == 415
            assert budget.available_bytes == budget.total_bytes
            assert table_counts(app)["passes"] == 3

    asyncio.run(run())


def test_an_upload_larger_than_the_whole_budget_is_413(db_url: str, keys) -> None:
    body = pass_csv(n=300)
    app = create_app(Settings(database_url=db_url, upload_memory_bytes=len(body)))
    auth = {"Authorization": f"Bearer {keys['admin']}"}

    async def run() -> None:
        transport = httpx.ASGITransport(app=app)
        async with httpx.AsyncClient(transport=transport, base_url="http://t") as c:
            sc = await c.post("/api/v1/spacecraft", json=spacecraft_payload(), headers=auth)
            url = f"/api/v1/spacecraft/{sc.json()['id']}/passes"
            r = await c.post(url, content=body, headers={**auth, "Content-Type": CSV})
            assert r.status_code == 413, r.text
            assert "MAGBIAS_UPLOAD_MEMORY_BYTES" in r.json()["detail"]

    asyncio.run(run())
    assert app.state.upload_memory.available_bytes == len(body)
    assert table_counts(app)["passes"] == 0


def test_parse_limits_are_unchanged_by_a_reserve_hook() -> None:
    with pytest.raises(PassTooLarge):
        parse_pass(_zeros_npz(100), NPZ, max_decoded_bytes=100, reserve=lambda n: None)


def test_warm_up_parses_a_small_pass_of_every_format(monkeypatch: pytest.MonkeyPatch) -> None:
    from app.services import passes
    from app.telemetry_io import warm

    bodies = list(warm.warm_up_bodies(300))
    kinds = [ctype for _, ctype in bodies]
    assert sorted(set(kinds)) == sorted([CSV, "application/json", NPZ, PARQUET])
    assert len(bodies) == 7  # CSV; JSON ISO and Unix; NPZ stored and deflated; Parquet x2
    parsed = [parse_pass(body, ctype) for body, ctype in bodies]
    for tm, ctype in zip(parsed, kinds, strict=True):
        assert len(tm) == 300 and tm.mode.tolist()[:2] == ["earth", "earth"], ctype
        assert tm.equals(parsed[0]), ctype  # the same pass in every format
    runs: list[int] = []
    monkeypatch.setattr(warm, "warm_up", lambda parse, rows: runs.append(rows))
    passes.warm_up(rows=100)  # the server's start-up warm-up runs every format
    assert len(runs) == 1
