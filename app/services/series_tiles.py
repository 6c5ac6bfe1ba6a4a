"""The summary path of ``/series``: the stored tiles of a pass (app.services.summaries) answer
for it when that gives exactly what its samples would (docs/formats.md):

- every tile of the pass inside [from, to] lies within one bucket (its first and last sample
  times fall in the same bucket); a tile across a bucket edge or across ``from``/``to``
  sends the pass to the samples;
- raw: the on-board bias added is constant over each tile (its ``ob_*`` columns are in the
  tiles, or no recorded uplink takes effect inside the tile), so it shifts min, max, sum and
  sum of squares exactly;
- corrected: no applied estimate has terms beyond the bias (regressors K, scale and
  misalignment D), and over each tile the estimate chosen on each axis is the same and its
  Δ is constant in time (a constant bias, or Δ(epoch) outside its validity): Δ(t) with a drift
  polynomial varies inside a tile and sends the pass to the samples.

Min and max shifted by a constant are bit-identical to those of the shifted samples (rounding
is monotone); sums differ by float rounding only.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from calib_core import BoolArray, FloatArray

from .corrected import CorrectionPlan
from .summaries import TILE_DTYPE, PassTiles


@dataclass
class Accumulator:
    """Running per-bucket count, sum, sum of squares, min and max (N, 3)."""

    edges: FloatArray  # (N + 1,)
    count: NDArray[np.int64]
    total: FloatArray
    squares: FloatArray
    low: FloatArray
    high: FloatArray

    @classmethod
    def over(cls, start: float, end: float, n: int) -> Accumulator:
        return cls(
            np.linspace(start, end, n + 1),
            np.zeros(n, dtype=np.int64),
            np.zeros((n, 3)),
            np.zeros((n, 3)),
            np.full((n, 3), np.inf),
            np.full((n, 3), -np.inf),
        )

    def add(self, t: FloatArray, v: FloatArray) -> None:
        """Samples with increasing times ``t`` (inside [start, end]) and values (n, 3); rows
        with a non-finite value are left out."""
        keep = np.isfinite(v).all(axis=1)
        if not keep.all():
            t, v = t[keep], v[keep]
        if t.shape[0] == 0:
            return
        n = self.count.shape[0]
        k = np.clip(np.searchsorted(self.edges, t, side="right") - 1, 0, n - 1)
        first = np.flatnonzero(np.concatenate([[True], k[1:] != k[:-1]]))
        b = k[first]  # the buckets met, each once (increasing)
        self.count[b] += np.diff(np.append(first, t.shape[0]))
        self.total[b] += np.add.reduceat(v, first, axis=0)
        self.squares[b] += np.add.reduceat(v * v, first, axis=0)
        self.low[b] = np.minimum(self.low[b], np.minimum.reduceat(v, first, axis=0))
        self.high[b] = np.maximum(self.high[b], np.maximum.reduceat(v, first, axis=0))

    def add_tiles(
        self,
        k: NDArray[np.intp],
        count: NDArray[np.int64],
        total: FloatArray,
        squares: FloatArray,
        low: FloatArray,
        high: FloatArray,
    ) -> None:
        """Statistics of groups of samples (tiles), each inside the bucket ``k``."""
        np.add.at(self.count, k, count)
        np.add.at(self.total, k, total)
        np.add.at(self.squares, k, squares)
        np.minimum.at(self.low, k, low)
        np.maximum.at(self.high, k, high)

    def rows(self) -> list[dict[str, Any]]:
        """One dict per bucket; statistics null where count is 0."""
        c = self.count
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = self.total / c[:, None]
            rms = np.sqrt(self.squares / c[:, None])
        stats = {"min": self.low, "max": self.high, "mean": mean, "rms": rms}
        lists = {k: np.where(c[:, None] > 0, v, np.nan).tolist() for k, v in stats.items()}
        iso = _iso(self.edges)
        starts, ends = iso[:-1], iso[1:]
        out = []
        for i, n in enumerate(c.tolist()):
            row: dict[str, Any] = {"start": starts[i], "end": ends[i], "count": n}
            for j, axis in enumerate("xyz"):
                row[axis] = {k: (lists[k][i][j] if n else None) for k in stats}
            out.append(row)
        return out


def _iso(t_unix: FloatArray) -> list[str]:
    """``unix_to_iso`` of each time, vectorised: rounded to the microsecond (half to even, as
    ``datetime.fromtimestamp``), then truncated to the millisecond (as ``isoformat``)."""
    whole = np.floor(t_unix)
    us = np.rint((t_unix - whole) * 1e6)
    ms = whole.astype(np.int64) * 1000 + np.floor(us / 1000.0).astype(np.int64)
    text = np.datetime_as_string(ms.astype("datetime64[ms]"), unit="ms")
    return [f"{x}Z" for x in text.tolist()]


def _bucket(edges: FloatArray, t: FloatArray) -> NDArray[np.intp]:
    """Bucket of each time as the exact path assigns it: -1 before ``from``, N after ``to``,
    the last bucket closed."""
    n = edges.shape[0] - 1
    k = np.searchsorted(edges, t, side="right") - 1
    k[t == edges[-1]] = n - 1
    return k


def _varying_ranks(plan: CorrectionPlan) -> BoolArray:
    """By rank: the estimate's Δ(t) varies with time (a drift polynomial, common or per mode)."""
    top = max(plan.results, default=-1)
    out = np.zeros(top + 1, dtype=bool)
    for r, res in plan.results.items():
        polys = [res.poly, *(mb.poly for mb in (res.per_mode or {}).values())]
        out[r] = any(p is not None for p in polys)
    return out


def _delta(
    plan: CorrectionPlan, tf: FloatArray, tl: FloatArray, modes: NDArray[np.str_]
) -> tuple[FloatArray, BoolArray]:
    """Δ (M, 3) of each tile and whether it is constant over [t_first, t_last]."""
    m = tf.shape[0]
    ok = np.ones(m, dtype=bool)
    varying = np.append(_varying_ranks(plan), False)
    groups = [None] if not plan.mode_dependent else [str(g) for g in np.unique(modes)]
    for g in groups:
        sel = np.ones(m, dtype=bool) if g is None else modes == g
        a, z = tf[sel], tl[sel]
        for axis in range(3):
            tab = plan.table(g, axis)
            rf, cf = tab.lookup(a)
            rl, cl = tab.lookup(z)
            no_break = np.searchsorted(tab.breaks, a, "left") == np.searchsorted(
                tab.breaks, z, "right"
            )
            moving = ~cf & varying[rf]  # rank -1 (none) indexes the appended False
            ok[sel] &= (rf == rl) & (cf == cl) & no_break & ~moving
    delta = -plan.correct(tf, np.zeros((m, 3)), modes)
    return delta, ok


def _modes(stored: list[PassTiles]) -> NDArray[np.str_]:
    parts = [np.asarray([*p.modes, ""], dtype=np.str_)[p.tiles["mode"]] for p in stored]
    return np.concatenate(parts) if parts else np.zeros(0, dtype=np.str_)


def fill(
    acc: Accumulator,
    plan: CorrectionPlan,
    quantity: str,
    stored: dict[int, PassTiles],
) -> set[int]:
    """Add to ``acc`` the tiles of the plan's passes that their summaries answer exactly;
    returns the ids of those passes (the others are left to their samples)."""
    if quantity not in ("raw", "corrected") or (quantity == "corrected" and plan.has_terms()):
        return set()
    pids = [pid for pid, _, _ in plan.passes if pid in stored]
    if not pids:
        return set()
    per = [stored[p] for p in pids]
    # bytes, not the structured arrays: concatenating those promotes their fields each time
    tiles = np.concatenate([p.tiles.view(np.uint8) for p in per]).view(TILE_DTYPE)
    owner = np.repeat(np.arange(len(pids)), [p.tiles.shape[0] for p in per])
    edges = acc.edges
    n = edges.shape[0] - 1
    tf, tl = tiles["t_first"], tiles["t_last"]
    kf, kl = _bucket(edges, tf), _bucket(edges, tl)
    inside = (kf == kl) & (kf >= 0) & (kf < n)
    bad = kf != kl
    with_ob = np.array([p.onboard_included for p in per], dtype=bool)[owner]
    ob = np.where(with_ob[:, None], 0.0, plan.onboard.at(tf))
    moved = ~with_ob & (plan.onboard.index_at(tf) != plan.onboard.index_at(tl))
    count = tiles["count"]
    cnt = count[:, None].astype(np.float64)
    low, high = tiles["min"] + ob, tiles["max"] + ob
    total = tiles["sum"] + cnt * ob
    squares = tiles["sumsq"] + 2.0 * ob * tiles["sum"] + cnt * ob * ob
    if quantity == "corrected":
        delta, steady = _delta(plan, tf, tl, _modes(per))
        moved |= ~steady
        low, high = low - delta, high - delta
        squares = squares - 2.0 * delta * total + cnt * delta * delta
        total = total - cnt * delta
    bad |= inside & moved
    bad_pass = np.zeros(len(pids), dtype=bool)
    bad_pass[owner[bad]] = True
    use = inside & ~bad_pass[owner]
    acc.add_tiles(kf[use], count[use], total[use], squares[use], low[use], high[use])
    return {pid for pid, b in zip(pids, bad_pass.tolist(), strict=True) if not b}
