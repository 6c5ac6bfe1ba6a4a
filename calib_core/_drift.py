"""Split-half drift check and latest-data check of a companion estimate (``twostep``,
``attitude_ls``): model-order diagnostics of the bias polynomial.

The estimator is re-run on each half of the usable samples, at the same ``poly_degree``; the
halves' Delta(t) are compared at the cut between them (half 1 at its end, half 2 at its start,
sigma from each half's coefficient covariance). Where they differ by more than
``DRIFT_SIGNIFICANT`` sigmas on any axis, the polynomial does not describe the bias: for a
constant the drift extrapolated to the epoch is added in quadrature to sigma, for a higher
degree the difference itself. Why and how: docs/methods_derivations.md, "Split-half drift check".

The latest-data check (:func:`with_tail_check`) re-runs the estimator on the latest quarter,
eighth and sixteenth of the usable samples alone and compares each with the estimate at the
epoch (the end of the data, where both are given). A change of the bias late in the data (a
step after a reset or a heater switched on) leaves both halves mostly before it: the robust
fits reject the samples after it as outliers and the halves agree, while the bias the estimate
reports for the epoch is the one before the change. Where a latest stretch differs by more than
``TAIL_SIGNIFICANT`` sigmas on any axis, the largest such difference is added in quadrature to
sigma on every axis.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ._arrays import FloatArray
from .context import Context, EstimationInputError
from .result import BiasPolynomial, EstimateResult, ModeBias

#: the halves differ by this many sigmas of their difference: the bias is not constant
DRIFT_SIGNIFICANT = 3.0
#: fewer usable samples than this per half: no check
MIN_SAMPLES_PER_HALF = 200
#: the latest stretches re-estimated alone, as fractions of the usable samples
TAIL_FRACTIONS = (0.25, 0.125, 0.0625)
#: a latest stretch differs from the estimate by this many sigmas: the bias changed late
TAIL_SIGNIFICANT = 3.0


#: what an estimate of part of the data may raise: the check is then not possible there (the
#: estimate itself stands)
_PART_ERRORS = (EstimationInputError, ValueError, ArithmeticError, np.linalg.LinAlgError)


def _run_part(
    ctx: Context,
    part: NDArray[np.intp],
    run: Callable[[Context], EstimateResult],
    degree_of: str | None = None,
) -> EstimateResult:
    """``run`` on the samples ``part`` of ``ctx`` (``degree_of``: that method at degree 1);
    the subset's geometry is kept for the next method's run on the same samples. Raises one
    of ``_PART_ERRORS`` when the part cannot be estimated."""
    sub = ctx.subset(part)
    if degree_of is not None:
        sub = sub.with_config(sub.config.with_degree(degree_of, 1))
    out = run(sub)
    ctx.adopt_subset(part, sub)
    return out


def _mid_unix(r: EstimateResult) -> float:
    return 0.5 * (r.valid_from_unix + r.valid_to_unix)


def _at_cut(
    bias: FloatArray,
    sigma: FloatArray,
    poly: BiasPolynomial | None,
    t_cut: float,
    model_error_nT: float,
) -> tuple[FloatArray, FloatArray]:
    """A half's Delta and sigma at the cut (its constant bias for degree 0)."""
    if poly is None or poly.degree == 0 or poly.covariance_nT2 is None:
        return bias, sigma
    value = poly.evaluate(np.array([t_cut]))[0]
    sig = np.sqrt(poly.sigma_at(t_cut)[0] ** 2 + model_error_nT**2)
    return np.asarray(value, dtype=np.float64), np.asarray(sig, dtype=np.float64)


def _extra(
    full_mid: float,
    epoch: float,
    halves: tuple[tuple[FloatArray, FloatArray, NDArray[np.bool_], float], ...],
    common_nT: float,
    constant: bool = True,
) -> tuple[FloatArray, FloatArray, NDArray[np.bool_]]:
    """(extra sigma, difference in sigmas, significant) per axis from the two halves'
    (bias, sigma, valid, mid time), compared at a common time (``constant``: a constant bias,
    else the polynomials at the cut). ``common_nT``, the reference-field error both halves
    share (``model_error_nT``), cancels in their difference and is taken out of their sigma."""
    (b1, s1, v1, t1), (b2, s2, v2, t2) = halves
    both = v1 & v2
    diff = b2 - b1
    sd = np.sqrt(np.clip(s1**2 + s2**2 - 2.0 * common_nT**2, 0.0, None))
    z = np.where(both & (sd > 0), np.abs(diff) / np.where(sd > 0, sd, 1.0), 0.0)
    significant = both & (z > DRIFT_SIGNIFICANT)
    dt = t2 - t1
    rate = diff / dt if dt > 0 else np.zeros(3)
    # one significant axis shows the model is inadequate: every axis then gets its change
    change = np.abs(rate * (epoch - full_mid)) if constant else np.abs(diff)
    extra = np.where(both & bool(significant.any()), change, 0.0)
    return extra, z, significant


def with_drift_check(
    ctx: Context, result: EstimateResult, run: Callable[[Context], EstimateResult]
) -> EstimateResult:
    """Apply the split-half drift check (module docstring) to ``result`` of ``run(ctx)``."""
    idx = np.flatnonzero(ctx.usable)
    diag: dict[str, Any] = {
        "test": "first half vs second half of the usable samples, Delta compared at the cut"
    }
    result.diagnostics["drift_check"] = diag
    if idx.size < 2 * MIN_SAMPLES_PER_HALF:
        diag["checked"] = False
        diag["reason"] = "too few usable samples"
        return result
    cut = idx.size // 2
    parts = (np.arange(0, idx[cut]), np.arange(idx[cut], ctx.n))
    halves: list[EstimateResult] = []
    for part in parts:
        try:
            halves.append(_run_part(ctx, part, run))
        except _PART_ERRORS as exc:  # say why
            diag["checked"] = False
            diag["reason"] = f"a half could not be estimated: {exc}"
            return result
    max_sigma = ctx.config.max_sigma_nT
    epoch = result.epoch_unix
    me = ctx.config.model_error_nT
    constant = result.poly is None or result.poly.degree == 0
    t_cut = float(ctx.t[idx[cut]])
    at_cut = [_at_cut(h.bias_nT, h.sigma_nT, h.poly, t_cut, me) for h in halves]
    extra, z, significant = _extra(
        _mid_unix(result),
        epoch,
        tuple((v, s, h.valid_axes, _mid_unix(h)) for (v, s), h in zip(at_cut, halves, strict=True)),
        me,
        constant,
    )
    result.sigma_nT = np.sqrt(result.sigma_nT**2 + extra**2)
    result.valid_axes = result.valid_axes & (result.sigma_nT <= max_sigma)
    diag.update(
        checked=True,
        halves=[
            {
                "from_unix": h.valid_from_unix,
                "to_unix": h.valid_to_unix,
                "bias_nT": [float(x) for x in h.bias_nT],
                "sigma_nT": [float(x) for x in h.sigma_nT],
                "valid_axes": [bool(x) for x in h.valid_axes],
            }
            for h in halves
        ],
        difference_sigma=[float(x) for x in z],
        significant=[bool(x) for x in significant],
        added_to_sigma_nT=[float(x) for x in extra],
    )
    if result.per_mode:
        diag["per_mode_added_to_sigma_nT"] = _per_mode_check(
            result, halves, t_cut, me, constant, max_sigma
        )
    return result


def _per_mode_check(
    result: EstimateResult,
    halves: list[EstimateResult],
    t_cut: float,
    me: float,
    constant: bool,
    max_sigma: float,
) -> dict[str, list[float]]:
    """The check of each mode's bias (per-mode estimates); updates ``result.per_mode``."""
    assert result.per_mode is not None
    out: dict[str, list[float]] = {}
    for mode, mb in result.per_mode.items():
        got = [h.per_mode.get(mode) if h.per_mode else None for h in halves]
        if got[0] is None or got[1] is None:
            continue
        m_extra, _, _ = _extra(
            _mid_unix(result),
            result.epoch_unix,
            tuple(
                (*_at_cut(g.bias_nT, g.sigma_nT, g.poly, t_cut, me), g.valid_axes, _mid_unix(h))
                for g, h in zip(got, halves, strict=True)
                if g is not None
            ),
            me,
            constant,
        )
        sigma = np.sqrt(mb.sigma_nT**2 + m_extra**2)
        result.per_mode[mode] = ModeBias(
            bias_nT=mb.bias_nT,
            sigma_nT=sigma,
            valid_axes=mb.valid_axes & (sigma <= max_sigma),
            poly=mb.poly,
        )
        out[mode] = [float(x) for x in m_extra]
    return out


def _tail_extra(
    full: tuple[FloatArray, FloatArray, NDArray[np.bool_]],
    tail: tuple[FloatArray, FloatArray, NDArray[np.bool_]],
    common_nT: float,
    max_sigma_nT: float,
) -> tuple[FloatArray, FloatArray]:
    """(difference in sigmas, extra sigma) per axis of a latest stretch (bias, sigma, valid at
    the epoch) against the estimate's: the extra is the difference on every axis valid in the
    estimate where the stretch's sigma is at most ``max_sigma_nT``, when any such axis differs
    by more than ``TAIL_SIGNIFICANT`` sigmas, else zero. The stretch's own validity is not
    asked: a stretch of an orbit or two is too short to be an estimate of its own (too few
    batches to measure its covariance), not too short to show a change. The sigma of the
    difference is the two sigmas in quadrature without the reference-field error both share
    (``common_nT``): more than that of a stretch nested in the data, a conservative test."""
    (b0, s0, v0), (b1, s1, _) = full, tail
    both = v0 & np.isfinite(b1) & (s1 <= max_sigma_nT)
    sd = np.sqrt(np.clip(s0**2 + s1**2 - 2.0 * common_nT**2, 0.0, None))
    z = np.where(both & (sd > 0), np.abs(b1 - b0) / np.where(sd > 0, sd, 1.0), 0.0)
    changed = bool((both & (z > TAIL_SIGNIFICANT)).any())
    return z, np.where(both & changed, np.abs(b1 - b0), 0.0)


def _statistical_sigma(r: EstimateResult) -> FloatArray:
    """The sigma of a common bias without what the model check added (the bias change of the
    fit with D: the scale and alignment errors the latest stretch and the whole data absorb
    alike, and on a short stretch poorly determined); what the test of a change compares."""
    check = r.diagnostics.get("model_check") or {}
    change = check.get("bias_change_nT") if check.get("added_to_sigma") else None
    if not change or r.per_mode:
        return np.asarray(r.sigma_nT, dtype=np.float64)
    c = np.asarray(change[0], dtype=np.float64)
    return np.asarray(np.sqrt(np.clip(r.sigma_nT**2 - c**2, 0.0, None)), dtype=np.float64)


def with_tail_check(
    ctx: Context, result: EstimateResult, run: Callable[[Context], EstimateResult]
) -> EstimateResult:
    """Apply the latest-data check (module docstring) to ``result`` of ``run(ctx)``."""
    idx = np.flatnonzero(ctx.usable)
    diag: dict[str, Any] = {
        "test": "the latest quarter, eighth and sixteenth of the usable samples alone vs the "
        "estimate, at the epoch"
    }
    result.diagnostics["tail_check"] = diag
    me = ctx.config.model_error_nT
    max_sigma = ctx.config.max_sigma_nT
    constant = result.poly is None or result.poly.degree == 0
    # compared at the epoch, the end of the data, where both give Delta
    full = (result.bias_nT, _statistical_sigma(result), result.valid_axes)
    modes_full = dict(result.per_mode or {})
    extra = np.zeros(3)
    mode_extra: dict[str, FloatArray] = {m: np.zeros(3) for m in modes_full}
    stretches: list[dict[str, Any]] = []
    for frac in TAIL_FRACTIONS:
        m = int(idx.size * frac)
        if m < MIN_SAMPLES_PER_HALF:
            continue
        part = np.arange(idx[idx.size - m], ctx.n)
        try:
            # a line over the stretch for a polynomial: a drift is followed, not taken for a step
            tail = _run_part(ctx, part, run, None if constant else result.method)
        except _PART_ERRORS as exc:
            stretches.append({"fraction": frac, "checked": False, "reason": str(exc)})
            continue
        stat = _statistical_sigma(tail)
        z, add = _tail_extra(full, (tail.bias_nT, stat, tail.valid_axes), me, max_sigma)
        extra = np.maximum(extra, add)
        for mode, mb in modes_full.items():
            got = tail.per_mode.get(mode) if tail.per_mode else None
            if got is not None:
                _, m_add = _tail_extra(
                    (mb.bias_nT, mb.sigma_nT, mb.valid_axes),
                    (got.bias_nT, got.sigma_nT, got.valid_axes),
                    me,
                    max_sigma,
                )
                mode_extra[mode] = np.maximum(mode_extra[mode], m_add)
        stretches.append(
            {
                "fraction": frac,
                "checked": True,
                "from_unix": tail.valid_from_unix,
                "bias_nT": [float(x) for x in tail.bias_nT],
                "sigma_nT": [float(x) for x in tail.sigma_nT],
                "statistical_sigma_nT": [float(x) for x in stat],
                "valid_axes": [bool(x) for x in tail.valid_axes],
                "difference_sigma": [float(x) for x in z],
            }
        )
    result.sigma_nT = np.sqrt(result.sigma_nT**2 + extra**2)
    result.valid_axes = result.valid_axes & (result.sigma_nT <= max_sigma)
    for mode, mb in modes_full.items():
        sigma = np.sqrt(mb.sigma_nT**2 + mode_extra[mode] ** 2)
        assert result.per_mode is not None
        result.per_mode[mode] = ModeBias(
            bias_nT=mb.bias_nT,
            sigma_nT=sigma,
            valid_axes=mb.valid_axes & (sigma <= max_sigma),
            poly=mb.poly,
        )
    diag.update(
        checked=any(st["checked"] for st in stretches),
        stretches=stretches,
        added_to_sigma_nT=[float(x) for x in extra],
    )
    if modes_full:
        diag["per_mode_added_to_sigma_nT"] = {
            m: [float(x) for x in e] for m, e in mode_extra.items()
        }
    return result
