"""Series summaries: the stored tiles against a brute-force grouping of the samples; /series
from the tiles equal to /series from the samples (raw and corrected, passes with gaps, mixed
modes, per-mode and drifting estimates, aligned and unaligned buckets), and which passes each
path reads; the backfill of passes stored without summaries; a deleted or replaced pass takes
its summaries with it."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient
from sqlalchemy import delete, func, select
from sqlalchemy.orm import Session, sessionmaker

from app.cli import main as cli_main
from app.db.models import Pass, Spacecraft
from app.db.session import write_session
from app.db.summary_models import PassSummary
from app.services import passes as pass_svc
from app.services import series as series_svc
from app.services import summaries
from app.settings import get_settings
from app.storage.codec import content_hash, encode_telemetry
from calib_core import Telemetry
from tests.helpers.estimates import HOUR_S, make_result, store
from tests.helpers.factories import T0_UNIX, make_telemetry, telemetry_csv

DAY_S = 86400.0
#: float tolerance of means (sums of ~10^4 values of ~3e4 nT), nT
MEAN_TOL_NT = 1e-7


def _pass(seed: int, start: float, n: int, step: float, *, gap: slice | None = None) -> Telemetry:
    """A pass at ``step`` s with two alternating modes in runs of 7 samples, optionally with a
    gap (samples removed)."""
    tm = make_telemetry(n=n, start_unix=start, step_s=step, seed=seed, mtq=False)
    tm.mode = np.where((np.arange(n) // 7) % 2 == 0, "earth", "sun")
    if gap is not None:
        keep = np.ones(n, dtype=bool)
        keep[gap] = False
        tm = tm.select(keep)
    return tm


def _store(factory: sessionmaker[Session], sc_id: int, tm: Telemetry) -> int:
    prepared = pass_svc.PreparedPass(tm, encode_telemetry(tm), content_hash(tm))
    p, created = pass_svc.store_pass(factory, sc_id, prepared)
    assert created
    return int(p.id)


@pytest.fixture
def factory(app: FastAPI, client: TestClient) -> sessionmaker[Session]:
    return app.state.sessionmaker  # type: ignore[no-any-return]


@pytest.fixture
def reads(monkeypatch: pytest.MonkeyPatch) -> Iterator[list[int]]:
    """The ids of the passes /series decodes."""
    seen: list[int] = []
    real = pass_svc.load_pass

    def counting(session: Session, spacecraft_id: int, pass_id: int) -> Telemetry:
        seen.append(pass_id)
        return real(session, spacecraft_id, pass_id)

    monkeypatch.setattr(pass_svc, "load_pass", counting)
    yield seen


def _spacecraft(factory: sessionmaker[Session], name: str = "SUMM-1") -> int:
    with write_session(factory) as s:
        sc = Spacecraft(name=name, norad_id=25544, config={"sensor_range_nT": 65000.0})
        s.add(sc)
        s.commit()
        return int(sc.id)


def _days(factory: sessionmaker[Session], sc_id: int, days: int = 6) -> list[Telemetry]:
    """A daily 20-minute pass at 1 Hz, from T0 + 1 h, each with a gap of 100 s."""
    tms = [
        _pass(d, T0_UNIX + d * DAY_S + HOUR_S + 17.5, 1200, 1.0, gap=slice(400, 500))
        for d in range(days)
    ]
    for tm in tms:
        _store(factory, sc_id, tm)
    return tms


def _series(
    factory: sessionmaker[Session],
    sc_id: int,
    quantity: str,
    lo: float,
    hi: float,
    n: int,
    *,
    use: bool = True,
) -> list[dict[str, Any]]:
    out = series_svc.series(factory(), factory, sc_id, quantity, lo, hi, n, use_summaries=use)
    rows: list[dict[str, Any]] = out["buckets"]
    return rows


def _equal(got: list[dict[str, Any]], ref: list[dict[str, Any]]) -> None:
    assert [g["count"] for g in got] == [r["count"] for r in ref]
    assert [(g["start"], g["end"]) for g in got] == [(r["start"], r["end"]) for r in ref]
    for g, r in zip(got, ref, strict=True):
        for axis in "xyz":
            if r["count"] == 0:
                assert g[axis] == r[axis] == {"min": None, "max": None, "mean": None, "rms": None}
                continue
            assert g[axis]["min"] == r[axis]["min"]  # a shift by a constant: bit-identical
            assert g[axis]["max"] == r[axis]["max"]
            assert g[axis]["mean"] == pytest.approx(r[axis]["mean"], abs=MEAN_TOL_NT, rel=0)
            assert g[axis]["rms"] == pytest.approx(r[axis]["rms"], abs=MEAN_TOL_NT, rel=0)


@pytest.mark.parametrize("chunk", [summaries.CHUNK_SAMPLES, 997])
def test_tiles_match_a_grouping_of_the_samples(monkeypatch: pytest.MonkeyPatch, chunk: int) -> None:
    """Also with chunks of 997 samples: tiles split between chunks are merged again."""
    monkeypatch.setattr(summaries, "CHUNK_SAMPLES", chunk)
    tm = _pass(3, T0_UNIX + 30.25, 9000, 0.5, gap=slice(2000, 2600))
    tm.b_nT[17] = np.nan  # left out, as /series leaves it out
    levels = summaries.compute(tm)
    assert [lv.level_s for lv in levels] == list(summaries.LEVELS_S)
    keep = np.isfinite(tm.b_nT).all(axis=1)
    t, b, mode = tm.time_unix[keep], tm.b_nT[keep], tm.mode[keep]
    for lv in levels:
        tiles = lv.tiles
        assert int(tiles["count"].sum()) == t.shape[0]
        labels = np.asarray(lv.modes)[tiles["mode"]]
        for row, label in zip(tiles, labels, strict=True):
            tile = np.floor(row["t_first"] / lv.level_s)
            sel = (np.floor(t / lv.level_s) == tile) & (mode == label)
            assert int(sel.sum()) == row["count"]
            assert row["t_first"] == t[sel].min() and row["t_last"] == t[sel].max()
            np.testing.assert_array_equal(row["min"], b[sel].min(axis=0))
            np.testing.assert_array_equal(row["max"], b[sel].max(axis=0))
            np.testing.assert_allclose(row["sum"], b[sel].sum(axis=0), rtol=1e-12)
            np.testing.assert_allclose(row["sumsq"], (b[sel] ** 2).sum(axis=0), rtol=1e-12)
        assert np.all(np.diff(tiles["t_first"]) >= 0)


def test_upload_over_http_stores_the_summaries(
    client: TestClient, factory: sessionmaker[Session], operator: dict[str, str]
) -> None:
    sc_id = _spacecraft(factory)
    tm = make_telemetry(n=500, step_s=10.0, seed=4)
    r = client.post(
        f"/api/v1/spacecraft/{sc_id}/passes",
        content=telemetry_csv(tm),
        headers=operator | {"Content-Type": "text/csv"},
    )
    assert r.status_code == 201, r.text
    with factory() as s:
        got = s.execute(select(PassSummary).order_by(PassSummary.level_s)).scalars().all()
        assert [g.level_s for g in got] == list(summaries.LEVELS_S)
        assert {g.pass_id for g in got} == {r.json()["id"]}
        tiles = np.frombuffer(got[0].data, dtype=summaries.TILE_DTYPE)
        assert int(tiles["count"].sum()) == 500
        assert tiles["t_first"].min() == tm.time_unix[0]


@pytest.mark.parametrize("quantity", ["raw", "corrected"])
def test_aligned_buckets_come_from_the_summaries(
    factory: sessionmaker[Session], reads: list[int], quantity: str
) -> None:
    """Buckets of whole hours from midnight: every tile inside a bucket, no pass decoded, the
    same buckets as from the samples (min/max bit-identical, means to float rounding)."""
    sc_id = _spacecraft(factory)
    _days(factory, sc_id)
    with write_session(factory) as s:
        per_mode = {"sun": {"bias": (-50.0, 20.0, 7.0), "valid": (True, False, True)}}
        store(
            s,
            sc_id,
            make_result(valid_from=T0_UNIX, valid_to=T0_UNIX + 3 * DAY_S, per_mode=per_mode),
        )
    lo, hi = T0_UNIX, T0_UNIX + 6 * DAY_S
    for n in (144, 6 * 24 * 60):  # 1 h buckets (1 h tiles), 1 min buckets (60 s tiles)
        reads.clear()
        fast = _series(factory, sc_id, quantity, lo, hi, n)
        assert reads == []
        exact = _series(factory, sc_id, quantity, lo, hi, n, use=False)
        assert len(reads) == 6
        _equal(fast, exact)
        assert sum(b["count"] for b in fast) == 6 * 1100


@pytest.mark.parametrize("quantity", ["raw", "corrected"])
def test_unaligned_buckets_read_the_passes_across_an_edge(
    factory: sessionmaker[Session], reads: list[int], quantity: str
) -> None:
    sc_id = _spacecraft(factory)
    _days(factory, sc_id)
    with write_session(factory) as s:
        store(s, sc_id, make_result(valid_from=T0_UNIX, valid_to=T0_UNIX + 6 * DAY_S))
    # 7 buckets of 20.57 h and a range cutting into the first and the last pass
    lo, hi = T0_UNIX + HOUR_S + 600.0, T0_UNIX + 5 * DAY_S + HOUR_S + 300.0
    fast = _series(factory, sc_id, quantity, lo, hi, 7)
    decoded = set(reads)
    reads.clear()
    exact = _series(factory, sc_id, quantity, lo, hi, 7, use=False)
    assert 2 <= len(decoded) < 6  # the cut passes and those across a bucket edge
    _equal(fast, exact)


def test_a_drifting_estimate_is_applied_from_the_samples(
    factory: sessionmaker[Session], reads: list[int]
) -> None:
    """Δ(t) with a drift varies inside a tile: the corrected series reads the passes it
    covers (raw still comes from the summaries), with the same result."""
    sc_id = _spacecraft(factory)
    _days(factory, sc_id)
    with write_session(factory) as s:
        store(
            s,
            sc_id,
            make_result(
                valid_from=T0_UNIX, valid_to=T0_UNIX + 2.5 * DAY_S, drift_nT_per_h=(3.0, -1.0, 0.5)
            ),
        )
    lo, hi = T0_UNIX, T0_UNIX + 6 * DAY_S
    fast = _series(factory, sc_id, "corrected", lo, hi, 144)
    # passes 0-2 under Δ(t); 3-5 after the validity, under the constant Δ(valid_to)
    assert len(reads) == 3
    reads.clear()
    _equal(fast, _series(factory, sc_id, "corrected", lo, hi, 144, use=False))
    reads.clear()
    _series(factory, sc_id, "raw", lo, hi, 144)
    assert reads == []


def test_rebuild_fills_passes_stored_without_summaries(
    factory: sessionmaker[Session], reads: list[int]
) -> None:
    sc_id = _spacecraft(factory)
    _days(factory, sc_id, days=3)
    with factory() as s:
        stored = {(r.pass_id, r.level_s): r.data for r in s.execute(select(PassSummary)).scalars()}
    assert len(stored) == 3 * len(summaries.LEVELS_S)
    with write_session(factory) as s:  # as passes stored before the summaries existed
        s.execute(delete(PassSummary).where(PassSummary.level_s != 60))
        s.commit()
    lo, hi = T0_UNIX, T0_UNIX + 3 * DAY_S
    before = _series(factory, sc_id, "raw", lo, hi, 72)
    assert len(reads) == 3  # no 1 h tiles: from the samples
    assert summaries.rebuild(factory) == (3, 0)
    assert summaries.rebuild(factory) == (0, 3)
    with factory() as s:
        again = {(r.pass_id, r.level_s): r.data for r in s.execute(select(PassSummary)).scalars()}
    assert again == stored
    reads.clear()
    _equal(_series(factory, sc_id, "raw", lo, hi, 72), before)
    assert reads == []


def test_deleting_or_replacing_a_pass_updates_the_summaries(
    factory: sessionmaker[Session], reads: list[int]
) -> None:
    sc_id = _spacecraft(factory)
    tms = _days(factory, sc_id, days=3)
    lo, hi = T0_UNIX, T0_UNIX + 3 * DAY_S
    with factory() as s:
        first = s.execute(select(Pass.id).order_by(Pass.start_unix)).scalars().first()
    with write_session(factory) as s:
        s.execute(delete(Pass).where(Pass.id == first))
        s.commit()
    with factory() as s:
        left = s.execute(select(func.count()).select_from(PassSummary)).scalar_one()
        assert left == 2 * len(summaries.LEVELS_S)
    got = _series(factory, sc_id, "raw", lo, hi, 72)
    assert sum(b["count"] for b in got) == 2 * 1100
    # a different pass over the same time
    new = _pass(99, tms[0].time_unix[0], 1200, 1.0)
    new.b_nT = new.b_nT + 5000.0
    _store(factory, sc_id, new)
    reads.clear()
    fast = _series(factory, sc_id, "raw", lo, hi, 72)
    assert reads == []
    _equal(fast, _series(factory, sc_id, "raw", lo, hi, 72, use=False))
    assert sum(b["count"] for b in fast) == 2 * 1100 + 1200
    first_hour = next(b for b in fast if b["count"])
    assert first_hour["x"]["max"] == float(new.b_nT[:, 0][new.time_unix < lo + 2 * HOUR_S].max())


def test_onboard_columns_are_in_the_tiles(factory: sessionmaker[Session], reads: list[int]) -> None:
    sc_id = _spacecraft(factory)
    tm = _pass(5, T0_UNIX + 60.0, 3000, 1.0)
    tm.onboard_bias_nT = np.tile([100.0, -200.0, 300.0], (3000, 1))
    _store(factory, sc_id, tm)
    lo, hi = T0_UNIX, T0_UNIX + 2 * HOUR_S
    fast = _series(factory, sc_id, "raw", lo, hi, 2)
    assert reads == []
    _equal(fast, _series(factory, sc_id, "raw", lo, hi, 2, use=False))
    raw = tm.b_nT + tm.onboard_bias_nT
    assert fast[0]["z"]["min"] == float(raw[:, 2].min())


def test_a_sample_at_to_is_in_the_last_bucket(
    factory: sessionmaker[Session], reads: list[int]
) -> None:
    sc_id = _spacecraft(factory)
    _store(factory, sc_id, _pass(6, T0_UNIX, 3601, 1.0))
    lo, hi = T0_UNIX, T0_UNIX + HOUR_S
    fast = _series(factory, sc_id, "raw", lo, hi, 60)
    assert reads == []
    assert fast[-1]["count"] == 61 and sum(b["count"] for b in fast) == 3601
    _equal(fast, _series(factory, sc_id, "raw", lo, hi, 60, use=False))


def test_rebuild_summaries_command(
    factory: sessionmaker[Session],
    db_url: str,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    sc_id = _spacecraft(factory)
    _days(factory, sc_id, days=2)
    with write_session(factory) as s:
        s.execute(delete(PassSummary))
        s.commit()
    monkeypatch.setenv("MAGBIAS_DATABASE_URL", db_url)
    get_settings.cache_clear()
    try:
        assert cli_main(["rebuild-summaries"]) == 0
    finally:
        get_settings.cache_clear()
    assert "pass summaries rebuilt: 2 passes (0 already summarised)" in capsys.readouterr().out
    with factory() as s:
        n = s.execute(select(func.count()).select_from(PassSummary)).scalar_one()
    assert n == 2 * len(summaries.LEVELS_S)


def test_a_recorded_uplink_shifts_the_tiles_or_sends_its_pass_to_the_samples(
    client: TestClient,
    factory: sessionmaker[Session],
    operator: dict[str, str],
    reads: list[int],
) -> None:
    """Passes without ob_* columns: the raw field adds the uplinked bias from its effective
    time. The pass it cuts is read; the later ones come from their tiles, shifted."""
    sc_id = _spacecraft(factory)
    tms = _days(factory, sc_id, days=3)
    with write_session(factory) as s:
        est = store(s, sc_id, make_result(bias=(900.0, -700.0, 500.0)))[0]
    ap = client.post(
        f"/api/v1/spacecraft/{sc_id}/bias/approvals",
        json={"estimate_id": est.id},
        headers=operator,
    )
    assert ap.status_code in (200, 201), ap.text
    effective = float(tms[1].time_unix[300])
    up = client.post(
        f"/api/v1/spacecraft/{sc_id}/bias/approvals/{ap.json()['id']}/uplink",
        json={"effective": effective},
        headers=operator,
    )
    assert up.status_code == 200, up.text
    with factory() as s:
        second = s.execute(select(Pass.id).order_by(Pass.start_unix)).scalars().all()[1]
    lo, hi = T0_UNIX, T0_UNIX + 3 * DAY_S
    reads.clear()
    fast = _series(factory, sc_id, "raw", lo, hi, 72)
    assert reads == [second]
    _equal(fast, _series(factory, sc_id, "raw", lo, hi, 72, use=False))
    last = [b for b in fast if b["count"]][-1]
    assert last["x"]["min"] == float(tms[2].b_nT[:, 0].min() + ap.json()["bias_nT"][0])
