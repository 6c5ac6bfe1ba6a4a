"""Per-pass summaries for ``/series`` (docs/formats.md#decimated-series-get-spacecraftidseries).

At upload, the samples of a pass are cut into fixed-width time tiles (:data:`LEVELS_S`: 60 s,
1 h and 1 day; a tile of width w holds the samples with ``floor(t / w) == k``, so tiles start
on whole UTC minutes, hours and days) and, separately, by attitude mode: one tile row per
(tile, mode) present. Each row holds its first and last sample time, the sample count and, per
magnetometer axis, min, max, sum and sum of squares of ``b`` (plus the pass's ``ob_*`` columns
when it has them, as the raw field of the corrected data). Rows with a non-finite component
are left out, as ``/series`` leaves them out. Everything is reduced with numpy (``reduceat``).

The tiles of one pass at one width are stored packed (:data:`TILE_DTYPE`) in one
``pass_summaries`` row, in the transaction that stores the pass, and are deleted with it.
``magbias rebuild-summaries`` (:func:`rebuild_summaries_cli`) computes them for the passes
stored before (or of an older :data:`SUMMARY_VERSION`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from sqlalchemy import delete, select
from sqlalchemy.orm import Session, sessionmaker

from app.db.models import Pass, PassData
from app.db.session import write_session
from app.db.summary_models import PassSummary
from app.storage.codec import Runs, decode_telemetry, mode_runs
from calib_core import FloatArray, Telemetry

#: tile widths, seconds (finest first)
LEVELS_S = (60, 3600, 86400)
#: layout version of the stored tiles
SUMMARY_VERSION = 1

TILE_DTYPE = np.dtype(
    [
        ("t_first", "<f8"),
        ("t_last", "<f8"),
        ("count", "<i8"),
        ("mode", "<i8"),
        ("min", "<f8", (3,)),
        ("max", "<f8", (3,)),
        ("sum", "<f8", (3,)),
        ("sumsq", "<f8", (3,)),
    ]
)

Tiles = NDArray[np.void]


@dataclass(frozen=True)
class PassTiles:
    """The tiles of one pass at one width."""

    level_s: int
    tiles: Tiles
    #: the labels the tiles' ``mode`` codes index
    modes: list[str]
    #: the statistics include the pass's ``ob_*`` columns
    onboard_included: bool


def _groups(key: NDArray[np.int64]) -> tuple[NDArray[np.intp] | None, NDArray[np.intp]]:
    """(order putting equal keys together, stably; None when already grouped, start of each
    group in that order)."""
    order = None
    if key.shape[0] > 1 and bool(np.any(key[1:] < key[:-1])):
        order = np.argsort(key, kind="stable")
        key = key[order]
    starts = np.flatnonzero(np.concatenate([[True], key[1:] != key[:-1]]))
    return order, starts


def _from_samples(
    t: FloatArray, v: FloatArray, code: NDArray[np.int64], n_modes: int, width: int
) -> Tiles:
    """Tiles of ``width`` seconds from samples with increasing times."""
    key = np.floor(t / width).astype(np.int64) * max(n_modes, 1) + code
    order, starts = _groups(key)
    if order is not None:  # a stable sort: the times stay increasing within each group
        t, v, code = t[order], v[order], code[order]
    ends = np.append(starts[1:], t.shape[0])
    vt = np.ascontiguousarray(v.T)  # (3, n): reduceat along contiguous rows is ~6x faster
    out = np.zeros(starts.shape[0], dtype=TILE_DTYPE)
    out["t_first"] = t[starts]
    out["t_last"] = t[ends - 1]
    out["count"] = ends - starts
    out["mode"] = code[starts]
    out["min"] = np.minimum.reduceat(vt, starts, axis=1).T
    out["max"] = np.maximum.reduceat(vt, starts, axis=1).T
    out["sum"] = np.add.reduceat(vt, starts, axis=1).T
    out["sumsq"] = np.add.reduceat(vt * vt, starts, axis=1).T
    return _in_time_order(out)


def _merge(fine: Tiles, n_modes: int, width: int) -> Tiles:
    """Coarser tiles of ``width`` seconds (a multiple of the fine width) from fine tiles."""
    key = np.floor(fine["t_first"] / width).astype(np.int64) * max(n_modes, 1) + fine["mode"]
    order, starts = _groups(key)
    f = fine if order is None else fine[order]
    out = np.zeros(starts.shape[0], dtype=TILE_DTYPE)
    out["t_first"] = np.minimum.reduceat(f["t_first"], starts)
    out["t_last"] = np.maximum.reduceat(f["t_last"], starts)
    out["count"] = np.add.reduceat(f["count"], starts)
    out["mode"] = f["mode"][starts]
    out["min"] = np.minimum.reduceat(f["min"], starts, axis=0)
    out["max"] = np.maximum.reduceat(f["max"], starts, axis=0)
    out["sum"] = np.add.reduceat(f["sum"], starts, axis=0)
    out["sumsq"] = np.add.reduceat(f["sumsq"], starts, axis=0)
    return _in_time_order(out)


def _in_time_order(tiles: Tiles) -> Tiles:
    order = np.argsort(tiles["t_first"], kind="stable")
    return tiles if bool(np.all(order == np.arange(order.shape[0]))) else tiles[order]


#: samples reduced at a time (bounds the temporary memory of :func:`compute` to a few MB)
CHUNK_SAMPLES = 131_072


def compute(tm: Telemetry, runs: Runs | None = None) -> list[PassTiles]:
    """The tiles of a pass at every width of :data:`LEVELS_S` (empty tiles when no sample
    has a finite field). The samples are reduced in chunks; a tile split between two chunks
    is merged again. ``runs``: ``mode_runs(tm.mode)`` when the caller has it."""
    with_ob = tm.onboard_bias_nT is not None
    labels, run_codes, lengths = mode_runs(tm.mode) if runs is None else runs
    code = np.repeat(run_codes.astype(np.int32), lengths)
    n_modes = len(labels)
    parts = []
    for a in range(0, len(tm), CHUNK_SAMPLES):
        z = min(a + CHUNK_SAMPLES, len(tm))
        t, raw, c = tm.time_unix[a:z], tm.b_nT[a:z], code[a:z].astype(np.int64)
        if tm.onboard_bias_nT is not None:
            raw = raw + tm.onboard_bias_nT[a:z]
        if not np.isfinite(raw).all():
            keep = np.isfinite(raw).all(axis=1)
            t, raw, c = t[keep], raw[keep], c[keep]
        if t.shape[0]:
            parts.append(_from_samples(t, raw, c, n_modes, LEVELS_S[0]))
    if not parts:
        empty = np.zeros(0, dtype=TILE_DTYPE)
        return [PassTiles(w, empty, labels, with_ob) for w in LEVELS_S]
    tiles = parts[0] if len(parts) == 1 else _merge(np.concatenate(parts), n_modes, LEVELS_S[0])
    out = [PassTiles(LEVELS_S[0], tiles, labels, with_ob)]
    for w in LEVELS_S[1:]:
        tiles = _merge(tiles, n_modes, w)
        out.append(PassTiles(w, tiles, labels, with_ob))
    return out


def rows(p: Pass, levels: list[PassTiles]) -> list[PassSummary]:
    """The ``pass_summaries`` rows of a stored pass ``p`` (its id assigned)."""
    return [
        PassSummary(
            pass_id=p.id,
            level_s=lv.level_s,
            spacecraft_id=p.spacecraft_id,
            start_unix=p.start_unix,
            end_unix=p.end_unix,
            version=SUMMARY_VERSION,
            tiles=int(lv.tiles.shape[0]),
            modes=list(lv.modes),
            onboard_included=lv.onboard_included,
            data=lv.tiles.tobytes(),
        )
        for lv in levels
    ]


def level_for(bucket_s: float) -> int | None:
    """The coarsest tile width not wider than a bucket (None: buckets finer than every
    width)."""
    fitting = [w for w in LEVELS_S if w <= bucket_s]
    return fitting[-1] if fitting else None


def load(
    session: Session, spacecraft_id: int, level_s: int, from_unix: float, to_unix: float
) -> dict[int, PassTiles]:
    """The stored tiles at ``level_s`` of the spacecraft's passes overlapping [from, to], by
    pass id (passes without summaries of the current version are absent)."""
    q = select(
        PassSummary.pass_id,
        PassSummary.tiles,
        PassSummary.modes,
        PassSummary.onboard_included,
        PassSummary.data,
    ).where(
        PassSummary.spacecraft_id == spacecraft_id,
        PassSummary.level_s == level_s,
        PassSummary.version == SUMMARY_VERSION,
        PassSummary.start_unix <= to_unix,
        PassSummary.end_unix >= from_unix,
    )
    out = {}
    for pid, n, modes, with_ob, data in session.execute(q):
        tiles = np.frombuffer(data, dtype=TILE_DTYPE)
        if tiles.shape[0] != n:
            continue  # damaged: answered from the samples
        out[int(pid)] = PassTiles(level_s, tiles, list(modes), bool(with_ob))
    return out


def rebuild(factory: sessionmaker[Session], *, everything: bool = False) -> tuple[int, int]:
    """Compute and store the summaries of every pass lacking them (of the current version at
    every width; ``everything``: of every pass). Returns (passes summarised, passes kept)."""
    with factory() as s:
        ids = list(s.execute(select(Pass.id).order_by(Pass.id)).scalars())
        have: dict[int, int] = {}
        q = select(PassSummary.pass_id).where(PassSummary.version == SUMMARY_VERSION)
        for pid in s.execute(q).scalars():
            have[int(pid)] = have.get(int(pid), 0) + 1
    todo = [pid for pid in ids if everything or have.get(pid, 0) != len(LEVELS_S)]
    for pid in todo:
        with write_session(factory) as s:
            p = s.get(Pass, pid)
            blob = s.execute(select(PassData.blob).where(PassData.pass_id == pid)).scalar()
            if p is None or blob is None:
                continue  # deleted meanwhile
            s.execute(delete(PassSummary).where(PassSummary.pass_id == pid))
            s.add_all(rows(p, compute(decode_telemetry(blob))))
            s.commit()
    return len(todo), len(ids) - len(todo)


def rebuild_summaries_cli(say: Callable[[str], None]) -> int:
    """``magbias rebuild-summaries``: migrate, then summarise the passes lacking summaries."""
    from app.db.migrate import upgrade_head
    from app.db.session import engine_for, make_sessionmaker
    from app.settings import get_settings

    settings = get_settings()
    upgrade_head(settings.database_url)
    engine = engine_for(settings)
    try:
        done, kept = rebuild(make_sessionmaker(engine))
    finally:
        engine.dispose()
    say(f"pass summaries rebuilt: {done} passes ({kept} already summarised)")
    return 0
