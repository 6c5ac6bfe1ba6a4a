"""Corrected samples, magnetometer frame, nT, streamed pass by pass:
corrected = (I + D)^-1 (raw - Delta(t) - K (h - h_ref)), the terms ``estimation.correction``
asks for and the estimate determined (:mod:`app.services.corrected_terms`; with the default
``bias``: raw - Delta(t)).

Which estimate corrects a sample, per axis (only accepted estimates; "newest" is the greatest
(epoch, id); an estimate is valid on an axis for a sample of mode m if its common bias is valid
on that axis, or its per-mode bias of mode m is):

1. the newest estimate valid on the axis whose [valid_from, valid_to] covers the sample: its
   Delta(t) (``EstimateResult.correction_nT``: the polynomial, the sample's mode for per-mode
   estimates);
2. else the newest estimate valid on the axis whose validity ended before the sample: its
   constant Delta(epoch), i.e. its ``bias_nT`` (after the last validity range, and in gaps
   between ranges);
3. else none: the axis of that sample is left uncorrected (reported as such).

The choice is piecewise constant in time: a :class:`CorrectionPlan` holds, per (mode, axis),
the breakpoints (every valid_from and valid_to) and the estimate chosen at each breakpoint and
in each open interval between them. It is built from estimate and pass metadata only, before
any sample is read, and it names the estimates applied (to some part of the stored passes in
the range) and the uncorrected intervals; streaming then applies that same plan to each chunk
with ``searchsorted``, vectorised. The plan also names, per applied estimate, the terms
applied (``applied_terms``) and the passes that lack a regressor column an applied K needs
(``regressors_missing``: those get that estimate's bias only).

The raw field is ``b + ob`` (app.services.onboard): the bias already subtracted on board, from
the pass's ``ob_*`` columns or else the recorded uplinks (``onboard_source``). With
``bias=True`` the output adds per sample the total bias applied (``bias_*`` = Delta(t)), the
on-board bias (``ob_*``) and the residual still to remove (``residual_*`` = Delta(t) - ob).
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray
from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker

from app.db.jobs_models import Estimate
from app.db.models import Pass
from app.errors import InvalidInputError
from app.spacecraft_config import SpacecraftConfig
from calib_core import (
    AppliedTerms,
    BoolArray,
    EstimateResult,
    FloatArray,
    Telemetry,
    applied_terms,
    regressor_columns,
    unix_to_iso,
)

from . import corrected_terms as terms_svc
from . import onboard as ob_svc
from . import passes as pass_svc
from . import spacecraft as sc_svc

AXES = ("x", "y", "z")
VALUE_COLUMNS = ("bx", "by", "bz")
BIAS_COLUMNS = tuple(f"{p}_{a}" for p in ("bias", "ob", "residual") for a in AXES)
#: samples per formatted chunk
CHUNK_SAMPLES = 16_384

IntArray = NDArray[np.int64]


@dataclass(frozen=True)
class _Meta:
    id: int
    epoch: float
    valid_from: float
    valid_to: float
    valid: tuple[bool, bool, bool]
    per_mode_valid: dict[str, tuple[bool, bool, bool]]

    def valid_for(self, mode: str | None, axis: int) -> bool:
        if self.valid[axis]:
            return True
        pm = self.per_mode_valid.get(mode) if mode is not None else None
        return bool(pm is not None and pm[axis])


@dataclass
class AxisTable:
    """Piecewise-constant choice for one (mode, axis): ``at_point[k]`` applies at exactly
    ``breaks[k]``, ``in_gap[k]`` in the open interval (breaks[k-1], breaks[k]) (k = 0: before
    the first break, k = K: after the last). Entries are ranks into the plan's estimates, -1
    for none; ``*_const`` marks a constant Delta(epoch) (rule 2) instead of Delta(t)."""

    breaks: FloatArray
    at_point: IntArray
    point_const: BoolArray
    in_gap: IntArray
    gap_const: BoolArray

    def lookup(self, t: FloatArray) -> tuple[IntArray, BoolArray]:
        """(rank, const) per sample time."""
        k_max = self.breaks.shape[0]
        if k_max == 0:
            return np.full(t.shape, -1, dtype=np.int64), np.zeros(t.shape, dtype=bool)
        k = np.searchsorted(self.breaks, t, side="left")
        kc = np.minimum(k, k_max - 1)
        on_point = (k < k_max) & (self.breaks[kc] == t)
        rank = np.where(on_point, self.at_point[kc], self.in_gap[k])
        const = np.where(on_point, self.point_const[kc], self.gap_const[k])
        return rank, const


def _choose(
    tau: FloatArray, vf: FloatArray, vt: FloatArray, rank: IntArray
) -> tuple[IntArray, BoolArray]:
    """Rules 1-2 at representative times ``tau`` for estimates with ranks ``rank``."""
    cover = (vf[None, :] <= tau[:, None]) & (tau[:, None] <= vt[None, :])
    best_cover = np.where(cover, rank[None, :], -1).max(axis=1, initial=-1)
    before = vt[None, :] < tau[:, None]
    best_before = np.where(before, rank[None, :], -1).max(axis=1, initial=-1)
    chosen = np.where(best_cover >= 0, best_cover, best_before)
    const = (best_cover < 0) & (best_before >= 0)
    return chosen.astype(np.int64), const


def build_table(metas: list[_Meta], ranks: list[int]) -> AxisTable:
    """The table of rules 1-2 for the (already eligible) estimates ``metas``."""
    if not metas:
        empty = np.empty(0, dtype=np.float64)
        return AxisTable(
            empty,
            np.empty(0, dtype=np.int64),
            np.empty(0, dtype=bool),
            np.full(1, -1, dtype=np.int64),
            np.zeros(1, dtype=bool),
        )
    vf = np.array([m.valid_from for m in metas], dtype=np.float64)
    vt = np.array([m.valid_to for m in metas], dtype=np.float64)
    rank = np.array(ranks, dtype=np.int64)
    breaks = np.unique(np.concatenate([vf, vt]))
    gaps = np.concatenate([[breaks[0] - 1.0], 0.5 * (breaks[:-1] + breaks[1:]), [breaks[-1] + 1.0]])
    at_point, point_const = _choose(breaks, vf, vt, rank)
    in_gap, gap_const = _choose(gaps, vf, vt, rank)
    return AxisTable(breaks, at_point, point_const, in_gap, gap_const)


@dataclass
class CorrectionPlan:
    spacecraft_id: int
    from_unix: float
    to_unix: float
    #: estimates by rank (ascending priority); only those some table refers to are loaded
    results: dict[int, EstimateResult]
    estimate_ids: dict[int, int]
    #: (mode or None when no estimate is per-mode, axis) -> table
    tables: dict[tuple[str | None, int], AxisTable]
    mode_dependent: bool
    #: (pass id, start, end) of the passes in range, in time order
    passes: list[tuple[int, float, float]]
    applied_ids: list[int] = field(default_factory=list)
    uncorrected: list[dict[str, Any]] = field(default_factory=list)
    #: the recorded uplinks, for passes without ``ob_*`` columns
    onboard: ob_svc.UplinkTimeline = field(default_factory=ob_svc.UplinkTimeline.empty)
    #: telemetry | uplinks | mixed (None: no pass)
    onboard_source: str | None = None
    #: ``estimation.correction`` of the spacecraft
    level: str = "bias"
    #: rank -> the terms that estimate applies (at ``level``)
    terms: dict[int, AppliedTerms] = field(default_factory=dict)
    #: pass id -> ranks applied as bias only there (the pass lacks a regressor column)
    bias_only: dict[int, set[int]] = field(default_factory=dict)
    #: per applied estimate: estimate_id, method, level, terms, not_applied
    applied_terms: list[dict[str, Any]] = field(default_factory=list)
    #: per (pass, estimate) lacking a regressor column: pass_id, estimate_id, columns, from, to
    regressors_missing: list[dict[str, Any]] = field(default_factory=list)

    def table(self, mode: str | None, axis: int) -> AxisTable:
        key = (mode if self.mode_dependent else None, axis)
        # a mode absent from the pass metadata has no per-mode bias: the common biases apply
        return self.tables.get(key) or self.tables[(None, axis)]

    def correct(
        self,
        t: FloatArray,
        b_nT: FloatArray,
        mode: NDArray[np.str_],
        columns: dict[str, FloatArray] | None = None,
        pass_id: int | None = None,
    ) -> FloatArray:
        """The corrected field of one chunk (N,), (N, 3), (N,); ``columns`` (the regressor
        columns of the chunk) and ``pass_id`` are needed when some applied estimate has K."""
        groups = [None] if not self.mode_dependent else [str(m) for m in np.unique(mode)]
        terms = self._terms_of(pass_id)
        # one group: its result is the output (no copy of the input to write it into)
        out = None if groups == [None] else np.array(b_nT, dtype=np.float64, copy=True)
        for g in groups:
            sel = slice(None) if g is None else (mode == g)
            tg = t[sel]
            mg = mode[sel]
            picks = [self.table(g, axis).lookup(tg) for axis in range(3)]
            v = b_nT[sel] - self._delta(tg, mg, picks)
            if terms:
                cols = {k: c[sel] for k, c in (columns or {}).items()}
                v = terms_svc.apply_terms(v, picks, terms, cols)
            if out is None:
                return np.asarray(v, dtype=np.float64)
            out[sel] = v
        assert out is not None
        return out

    def correct_pass(self, pass_id: int, tm: Telemetry, raw_nT: FloatArray) -> FloatArray:
        """:meth:`correct` of a whole pass slice whose raw field (b + ob) is ``raw_nT``."""
        return self.correct(tm.time_unix, raw_nT, tm.mode, regressor_columns(tm), pass_id)

    def has_terms(self) -> bool:
        """Some applied estimate corrects beyond the bias (regressors K, D)."""
        return bool(self._terms_of(None))

    def _terms_of(self, pass_id: int | None) -> dict[int, AppliedTerms]:
        """The estimates' terms beyond the bias, as bias only where the pass lacks a column."""
        drop = self.bias_only.get(pass_id, set()) if pass_id is not None else set()
        return {
            r: tr
            for r, tr in self.terms.items()
            if r not in drop and (tr.regressors or tr.scale_inverse is not None)
        }

    def applied_mask(self, t: FloatArray, mode: NDArray[np.str_]) -> BoolArray:
        """(N, 3): True where some estimate corrects the axis of the sample (rules 1-2)."""
        out = np.zeros((t.shape[0], 3), dtype=bool)
        groups = [None] if not self.mode_dependent else [str(m) for m in np.unique(mode)]
        for g in groups:
            sel = slice(None) if g is None else (mode == g)
            for axis in range(3):
                out[sel, axis] = self.table(g, axis).lookup(t[sel])[0] >= 0
        return out

    def _delta(
        self,
        t: FloatArray,
        mode: NDArray[np.str_],
        picks: list[tuple[IntArray, BoolArray]],
    ) -> FloatArray:
        """Delta (N, 3) from the per-axis (rank, const) choices: one evaluation of each chosen
        estimate over the samples that use it on any axis."""
        n = t.shape[0]
        d = np.zeros((n, 3), dtype=np.float64)
        (r0, c0), (r1, _), (r2, _) = picks
        if n and r0[0] >= 0 and not c0[0]:
            r = r0[0]
            if all(bool(np.all(rk == r)) and not bool(np.any(ck)) for rk, ck in picks):
                # the common case: one estimate's Delta(t) on every axis of the chunk
                return self.results[int(r)].correction_nT(t, mode)
        ranks = np.unique(np.concatenate([r0, r1, r2]))
        for r in ranks[ranks >= 0]:
            e = self.results[int(r)]
            for const in (False, True):
                use = [(rk == r) & (ck == const) for rk, ck in picks]
                anyuse = use[0] | use[1] | use[2]
                if not anyuse.any():
                    continue
                at = np.full(int(anyuse.sum()), e.epoch_unix) if const else t[anyuse]
                val = e.correction_nT(at, mode[anyuse])
                for axis in range(3):
                    mask = use[axis][anyuse]
                    d[np.flatnonzero(anyuse)[mask], axis] = val[mask, axis]
        return d


def _metas(rows: list[Estimate]) -> list[_Meta]:
    out = []
    for e in rows:
        pm = e.result.get("per_mode") or {}
        out.append(
            _Meta(
                id=e.id,
                epoch=e.epoch_unix,
                valid_from=e.valid_from_unix,
                valid_to=e.valid_to_unix,
                valid=tuple(bool(v) for v in e.valid_axes),  # type: ignore[arg-type]
                per_mode_valid={
                    str(k): tuple(bool(x) for x in v.get("valid_axes", (False,) * 3))  # type: ignore[misc]
                    for k, v in pm.items()
                },
            )
        )
    return out


#: (lo, hi, lo_closed, hi_closed)
Interval = tuple[float, float, bool, bool]


def _merge(intervals: list[Interval]) -> list[Interval]:
    """Union of intervals with open or closed ends, in time order."""
    out: list[Interval] = []
    for lo, hi, lc, hc in sorted(intervals, key=lambda iv: (iv[0], not iv[2])):
        if out:
            plo, phi, plc, phc = out[-1]
            if lo < phi or (lo == phi and (phc or lc)):
                if hi > phi or (hi == phi and hc):
                    out[-1] = (plo, hi, plc, hc if hi > phi else (phc or hc))
                continue
        out.append((lo, hi, lc, hc))
    return out


def plan_correction(
    session: Session, spacecraft_id: int, from_unix: float | None, to_unix: float | None
) -> CorrectionPlan:
    """Decide, from metadata only, how [from, to] will be corrected (module docstring)."""
    if from_unix is not None and to_unix is not None and from_unix > to_unix:
        raise InvalidInputError(
            "'from' is after 'to'",
            errors=[{"field": "query.from", "message": "must not be after 'to'"}],
        )
    sc = sc_svc.get(session, spacecraft_id)
    level = SpacecraftConfig.model_validate(sc.config).to_estimation_config().correction_level
    lo = -math.inf if from_unix is None else float(from_unix)
    hi = math.inf if to_unix is None else float(to_unix)
    pq = select(Pass.id, Pass.start_unix, Pass.end_unix, Pass.modes, Pass.columns).where(
        Pass.spacecraft_id == spacecraft_id
    )
    if from_unix is not None:
        pq = pq.where(Pass.end_unix >= lo)
    if to_unix is not None:
        pq = pq.where(Pass.start_unix <= hi)
    prow = session.execute(pq.order_by(Pass.start_unix)).all()
    passes = [(int(r.id), max(float(r.start_unix), lo), min(float(r.end_unix), hi)) for r in prow]
    modes = sorted({str(m) for r in prow for m in (r.modes or [])})
    # estimates that can apply to [lo, hi]: starting before hi (older ones matter for rule 2)
    eq = (
        select(Estimate)
        .where(Estimate.spacecraft_id == spacecraft_id, Estimate.accepted.is_(True))
        .order_by(Estimate.epoch_unix, Estimate.id)
    )
    if to_unix is not None:
        eq = eq.where(Estimate.valid_from_unix <= hi)
    rows = list(session.execute(eq).scalars())
    metas = _metas(rows)  # ascending priority: the rank is the index
    mode_dependent = any(m.per_mode_valid for m in metas)
    # per mode when some estimate is per-mode; (None, axis): the common biases alone
    keys: list[str | None] = [*modes, None] if mode_dependent else [None]
    tables: dict[tuple[str | None, int], AxisTable] = {}
    referenced: set[int] = set()
    for mode in keys:
        for axis in range(3):
            elig = [(r, m) for r, m in enumerate(metas) if m.valid_for(mode, axis)]
            # rule 2 needs only the newest estimate that ended before lo
            earlier = [(r, m) for r, m in elig if m.valid_to < lo]
            keep = [(r, m) for r, m in elig if m.valid_to >= lo] + earlier[-1:]
            keep.sort(key=lambda rm: rm[0])
            tables[(mode, axis)] = build_table([m for _, m in keep], [r for r, _ in keep])
            referenced.update(r for r, _ in keep)
    plan = CorrectionPlan(
        spacecraft_id=spacecraft_id,
        from_unix=lo,
        to_unix=hi,
        results={},
        estimate_ids={r: m.id for r, m in enumerate(metas)},
        tables=tables,
        mode_dependent=mode_dependent,
        passes=passes,
        onboard=ob_svc.timeline(session, spacecraft_id),
        onboard_source=ob_svc.source_of("onboard_bias" in (r.columns or []) for r in prow),
        level=level,
    )
    _describe(plan, {int(r.id): list(r.modes or []) for r in prow})
    plan.results = {r: EstimateResult.from_dict(rows[r].result) for r in sorted(referenced)}
    plan.terms = {r: applied_terms(res, level) for r, res in plan.results.items()}
    plan.bias_only, plan.applied_terms, plan.regressors_missing = terms_svc.describe_terms(
        plan.terms,
        {r: res.method for r, res in plan.results.items()},
        plan.estimate_ids,
        plan.applied_ids,
        plan.passes,
        [(tb.breaks, tb.lookup) for tb in plan.tables.values()],
        {int(r.id): {str(c) for c in (r.columns or [])} for r in prow},
    )
    return plan


def applied_headers(plan: CorrectionPlan) -> dict[str, str]:
    """The response headers that say what corrected data applied (docs/http.md)."""
    ids = ",".join(str(i) for i in plan.applied_ids) or "none"
    return {
        "X-Magbias-Estimate-Ids": ids,
        "X-Magbias-Correction": plan.level,
        "X-Magbias-Applied-Terms": terms_svc.terms_header(plan.applied_terms),
        "X-Magbias-Regressors-Missing": terms_svc.missing_header(plan.regressors_missing),
        "X-Magbias-Uncorrected": uncorrected_header(plan),
    }


def applied_meta(plan: CorrectionPlan) -> dict[str, Any]:
    """The same as JSON members (the JSON form, exports, series)."""
    return {
        "estimate_ids": plan.applied_ids,
        "correction": plan.level,
        "applied_terms": plan.applied_terms,
        "regressors_missing": plan.regressors_missing,
        "uncorrected": plan.uncorrected,
    }


def _ranges_mask(starts: IntArray, ends: IntArray, n: int) -> BoolArray:
    """Mask of the n indices covered by any half-open range [starts[i], ends[i])."""
    diff = np.zeros(n + 1, dtype=np.int64)
    np.add.at(diff, starts, 1)
    np.add.at(diff, ends, -1)
    out: BoolArray = np.cumsum(diff[:n]) > 0
    return out


def _describe(plan: CorrectionPlan, pass_modes: dict[int, list[str]]) -> None:
    """Fill ``applied_ids`` and ``uncorrected`` from the tables and the pass intervals: the
    table segments that intersect some pass (vectorised over passes), and for the segments
    without an estimate, their span over the data (the hull of the passes inside them)."""
    applied: set[int] = set()
    gaps: dict[tuple[str | None, int], list[Interval]] = {}
    for (mode, axis), table in plan.tables.items():
        if plan.mode_dependent and mode is None:
            continue
        spans = [
            (a, z) for pid, a, z in plan.passes if mode is None or mode in pass_modes.get(pid, [])
        ]
        if not spans:
            continue
        ps = np.array([a for a, _ in spans], dtype=np.float64)
        pe = np.array([z for _, z in spans], dtype=np.float64)
        b = table.breaks
        k_max = b.shape[0]
        # breakpoint k inside a pass: ps <= b[k] <= pe
        pt_hit = _ranges_mask(
            np.searchsorted(b, ps, "left"), np.searchsorted(b, pe, "right"), k_max
        )
        # open interval g = (b[g-1], b[g]) meeting a pass: b[g-1] < pe and b[g] > ps
        gap_hit = _ranges_mask(
            np.searchsorted(b, ps, "right"), np.searchsorted(b, pe, "left") + 1, k_max + 1
        )
        ranks = np.concatenate([table.at_point[pt_hit], table.in_gap[gap_hit]])
        applied.update(plan.estimate_ids[int(r)] for r in np.unique(ranks[ranks >= 0]))
        none: list[tuple[float, float, bool]] = [
            (float(b[k]), float(b[k]), True) for k in np.flatnonzero(pt_hit & (table.at_point < 0))
        ]
        for g in np.flatnonzero(gap_hit & (table.in_gap < 0)):
            lo = -math.inf if g == 0 else float(b[g - 1])
            hi = math.inf if g == k_max else float(b[g])
            none.append((lo, hi, False))
        for lo, hi, point in none:
            inside = (pe >= lo) & (ps <= hi) if point else (pe > lo) & (ps < hi)
            idx = np.flatnonzero(inside)
            a, z = float(ps[idx[0]]), float(pe[idx[-1]])
            iv = (max(lo, a), min(hi, z), point or a > lo, point or z < hi)
            gaps.setdefault((mode, axis), []).append(iv)
    plan.applied_ids = sorted(applied)
    out = []
    for (mode, axis), ivs in sorted(gaps.items(), key=lambda kv: (str(kv[0][0]), kv[0][1])):
        for lo, hi, lc, hc in _merge(ivs):
            out.append(
                {
                    "axis": AXES[axis],
                    "mode": mode,
                    "from": unix_to_iso(lo),
                    "to": unix_to_iso(hi),
                    "from_unix": lo,
                    "to_unix": hi,
                    "from_inclusive": lc,
                    "to_inclusive": hc,
                }
            )
    plan.uncorrected = out


def uncorrected_header(plan: CorrectionPlan) -> str:
    """``x [2026-03-20T00:00:00.000Z, 2026-03-21T00:00:00.000Z); earth:y [..., ...]`` (the
    axis, with the mode when it depends on it, and the interval with its open or closed
    ends) or ``none``."""
    if not plan.uncorrected:
        return "none"
    parts = []
    for u in plan.uncorrected:
        axis = u["axis"] if u["mode"] is None else f"{u['mode']}:{u['axis']}"
        lb = "[" if u["from_inclusive"] else "("
        rb = "]" if u["to_inclusive"] else ")"
        parts.append(f"{axis} {lb}{u['from']}, {u['to']}{rb}")
    return "; ".join(parts)


def _load(factory: sessionmaker[Session], spacecraft_id: int, pass_id: int) -> Telemetry:
    with factory() as s:
        return pass_svc.load_pass(s, spacecraft_id, pass_id)


def iter_pass_slices(
    factory: sessionmaker[Session], plan: CorrectionPlan
) -> Iterator[tuple[int, Telemetry]]:
    """(pass id, its samples within [from, to]), pass by pass, as stored (the raw field is
    ``b_nT + onboard_of(plan, tm)``). The next pass is read and
    decoded in a helper thread while this one is used: at most two in memory."""
    if not plan.passes:
        return
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="corrected-read") as pool:
        ahead = pool.submit(_load, factory, plan.spacecraft_id, plan.passes[0][0])
        for k in range(len(plan.passes)):
            tm = ahead.result()
            if k + 1 < len(plan.passes):
                ahead = pool.submit(_load, factory, plan.spacecraft_id, plan.passes[k + 1][0])
            # increasing times: the kept part is a slice
            a = int(np.searchsorted(tm.time_unix, plan.from_unix, side="left"))
            z = int(np.searchsorted(tm.time_unix, plan.to_unix, side="right"))
            if z > a:
                yield plan.passes[k][0], tm if (a, z) == (0, len(tm)) else tm.select(slice(a, z))
            del tm


def onboard_of(
    plan: CorrectionPlan, tm: Telemetry, lo: int = 0, hi: int | None = None
) -> FloatArray:
    """The on-board bias (N, 3) of samples [lo, hi) of ``tm``: its ``ob_*`` columns, else the
    recorded uplinks at those times (zero before the first)."""
    hi = len(tm) if hi is None else hi
    if tm.onboard_bias_nT is not None:
        return tm.onboard_bias_nT[lo:hi]
    return plan.onboard.at(tm.time_unix[lo:hi])


def iter_onboard_chunks(
    factory: sessionmaker[Session], plan: CorrectionPlan, chunk_samples: int = CHUNK_SAMPLES
) -> Iterator[tuple[FloatArray, FloatArray, FloatArray, NDArray[np.str_], FloatArray]]:
    """(time, raw = b + ob, corrected, mode, ob) chunk by chunk, pass by pass
    (:func:`iter_pass_slices`)."""
    for pid, tm in iter_pass_slices(factory, plan):
        columns = regressor_columns(tm)
        for lo in range(0, len(tm), chunk_samples):
            hi = min(lo + chunk_samples, len(tm))
            t, mode = tm.time_unix[lo:hi], tm.mode[lo:hi]
            ob = onboard_of(plan, tm, lo, hi)
            raw = tm.b_nT[lo:hi] + ob
            cols = {k: c[lo:hi] for k, c in columns.items()}
            yield t, raw, plan.correct(t, raw, mode, cols, pid), mode, ob


def iter_chunks(
    factory: sessionmaker[Session], plan: CorrectionPlan, chunk_samples: int = CHUNK_SAMPLES
) -> Iterator[tuple[FloatArray, FloatArray, FloatArray, NDArray[np.str_]]]:
    """(time, raw, corrected, mode) chunk by chunk (:func:`iter_onboard_chunks`)."""
    for t, raw, corr, mode, _ob in iter_onboard_chunks(factory, plan, chunk_samples):
        yield t, raw, corr, mode


Format = Literal["csv", "json"]
