"""Regressor and scale terms of the corrected samples (docs/methods.md, "Applied calibration").

The bias part Δ(t) is chosen per (mode, axis) by :mod:`app.services.corrected`; this module adds
what ``estimation.correction`` asks of the same estimates: on each axis the K · (h − h_ref) of the
estimate whose Δ(t) corrects that axis, and the scale matrix D of an estimate only on samples it
corrects on all three axes (D mixes the axes). A pass that lacks a regressor column used by an
estimate's applied K gets that estimate's bias only (no K, no D): reported, never a silent zero.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import NDArray

from calib_core import AppliedTerms, regressor_part_nT, unix_to_iso

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]
Picks = list[tuple[IntArray, BoolArray]]


def apply_terms(
    v: FloatArray,
    picks: Picks,
    terms: Mapping[int, AppliedTerms],
    columns: Mapping[str, FloatArray],
) -> FloatArray:
    """``v`` = raw − Δ (N, 3) with the per-axis (rank, const) choices ``picks``: subtract each
    chosen estimate's K · (h − h_ref) on the axes it corrects, then apply its (I + D)^-1 to the
    samples it corrects on every axis."""
    ranks = np.unique(np.concatenate([rk for rk, _ in picks]))
    out = v.copy()
    for r in ranks[ranks >= 0]:
        tr = terms.get(int(r))
        if tr is None or not tr.regressors:
            continue
        use = np.stack([rk == r for rk, _ in picks], axis=1)  # (N, 3)
        rows = np.flatnonzero(use.any(axis=1))
        part = regressor_part_nT(tr, {n: columns[n][rows] for n in tr.regressors})
        out[rows] -= np.where(use[rows], part, 0.0)
    for r in ranks[ranks >= 0]:
        tr = terms.get(int(r))
        if tr is None or tr.scale_inverse is None:
            continue
        every = (picks[0][0] == r) & (picks[1][0] == r) & (picks[2][0] == r)
        out[every] = out[every] @ tr.scale_inverse.T
    return out


def ranks_over(breaks: FloatArray, lookup: Any, a: float, z: float) -> set[int]:
    """Ranks a piecewise-constant table (``breaks``, ``lookup(t) -> (rank, const)``) chooses
    anywhere in [a, z]: at a, z, the breaks inside and the midpoints between them."""
    inner = breaks[(breaks >= a) & (breaks <= z)]
    pts = np.unique(np.concatenate([[a, z], inner]))
    pts = np.concatenate([pts, 0.5 * (pts[:-1] + pts[1:])])
    rank, _ = lookup(pts)
    return {int(r) for r in np.unique(rank) if r >= 0}


def missing_columns(
    pass_id: int,
    span: tuple[float, float],
    columns: set[str],
    ranks: set[int],
    terms: Mapping[int, AppliedTerms],
    estimate_ids: Mapping[int, int],
) -> tuple[set[int], list[dict[str, Any]]]:
    """Ranks whose applied K needs a column this pass lacks, and the report entries."""
    bias_only: set[int] = set()
    report = []
    for r in sorted(ranks):
        tr = terms.get(r)
        lacking = [] if tr is None else [n for n in tr.regressors if n not in columns]
        if not lacking:
            continue
        bias_only.add(r)
        report.append(
            {
                "pass_id": pass_id,
                "estimate_id": estimate_ids[r],
                "columns": lacking,
                "from": unix_to_iso(span[0]),
                "to": unix_to_iso(span[1]),
                "applied": ["bias"],
            }
        )
    return bias_only, report


def describe_terms(
    terms: Mapping[int, AppliedTerms],
    methods: Mapping[int, str],
    estimate_ids: Mapping[int, int],
    applied_ids: list[int],
    passes: list[tuple[int, float, float]],
    tables: list[tuple[FloatArray, Any]],
    pass_columns: Mapping[int, set[str]],
) -> tuple[dict[int, set[int]], list[dict[str, Any]], list[dict[str, Any]]]:
    """(pass id -> ranks applied as bias only there, the applied terms per applied estimate,
    the passes lacking a column) for a correction plan's estimates (ranks), passes and
    per-(mode, axis) tables (breaks, lookup)."""
    with_k = {r for r, tr in terms.items() if tr.regressors}
    bias_only: dict[int, set[int]] = {}
    missing: list[dict[str, Any]] = []
    for pid, a, z in passes if with_k else []:
        ranks: set[int] = set()
        for breaks, lookup in tables:
            ranks |= ranks_over(breaks, lookup, a, z)
        drop, report = missing_columns(
            pid, (a, z), set(pass_columns.get(pid, set())), ranks & with_k, terms, estimate_ids
        )
        if drop:
            bias_only[pid] = drop
            missing.extend(report)
    rank_of = {eid: r for r, eid in estimate_ids.items()}
    applied = [
        {"estimate_id": eid, "method": methods[rank_of[eid]], **terms[rank_of[eid]].describe()}
        for eid in applied_ids
    ]
    return bias_only, applied, missing


def terms_header(applied: list[dict[str, Any]]) -> str:
    """``12=bias,regressors:temperature,scale; 13=bias`` or ``none``."""
    if not applied:
        return "none"
    return "; ".join(f"{a['estimate_id']}={','.join(a['terms'])}" for a in applied)


def missing_header(missing: list[dict[str, Any]]) -> str:
    """``pass 7: estimate 12 lacks hk_battery_A (bias only)`` entries, or ``none``."""
    if not missing:
        return "none"
    return "; ".join(
        f"pass {m['pass_id']}: estimate {m['estimate_id']} needs {','.join(m['columns'])} "
        "(bias only)"
        for m in missing
    )
