"""Entry point of the estimators: one method, or every applicable method side by side."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np

from ._oem_model import Oem
from .config import AUTO_MAX_DEGREE, METHODS, EstimationConfig
from .context import NOMINAL_MODES, Context, EstimationInputError
from .igrf import thread_budget
from .result import EstimateResult
from .selection import GeomagneticIndices
from .telemetry import Telemetry
from .tle import Tle

ProgressFn = Callable[[str], None]


def _runner(method: str) -> Callable[[Context], EstimateResult]:
    if method == "orbit_geometry":
        from .orbit_geometry import estimate_orbit_geometry

        return estimate_orbit_geometry
    if method == "twostep":
        from .twostep import estimate_twostep

        return estimate_twostep
    if method == "attitude_ls":
        from .attitude_ls import estimate_attitude_ls

        return estimate_attitude_ls
    raise ValueError(f"unknown method {method!r}; use one of {list(METHODS)}")


#: estimators that fit one constant bias: their results get the split-half drift check
_CONSTANT_BIAS = ("twostep", "attitude_ls")


def _run(method: str, ctx: Context) -> EstimateResult:
    """Run a method at its ``poly_degree``; ``"auto"`` runs degrees 0, 1, ... (see
    :func:`_auto_degree`)."""
    if ctx.config.degree_for(method) == "auto":
        return _auto_degree(method, ctx)
    run = _runner(method)
    return _checked(method, ctx, run(ctx), run)


def _checked(
    method: str, ctx: Context, result: EstimateResult, run: Callable[[Context], EstimateResult]
) -> EstimateResult:
    """The split-half drift check and the latest-data check (constant-bias estimators) and the
    selection report."""
    if method in _CONSTANT_BIAS:
        from ._drift import with_drift_check, with_tail_check

        result = with_drift_check(ctx, result, run)
        result = with_tail_check(ctx, result, run)
    result.selection = ctx.selection.report
    return result


def _auto_degree(method: str, ctx: Context) -> EstimateResult:
    """``poly_degree: "auto"``: the lowest degree d that the data do not reject against d + 1.

    The test: a Wald F-test that the three degree-(d + 1) coefficients of the degree-(d + 1)
    fit are zero, with that fit's covariance (batch means for the companions, window scatter for
    orbit_geometry), at significance ``AUTO_ALPHA``; degrees up to ``AUTO_MAX_DEGREE``. Every
    degree is fitted to the same reduced data (block means or windows, made once:
    :meth:`Context.memo`); the split-half drift check, which the test does not use, runs for the
    chosen degree only.
    """
    from ._model_terms import AUTO_ALPHA

    run = _runner(method)
    tested: list[dict[str, Any]] = []
    chosen: int | None = None
    fits: dict[int, tuple[Context, EstimateResult]] = {}
    for d in range(AUTO_MAX_DEGREE + 1):
        ctx_d = ctx.with_config(ctx.config.with_degree(method, d))
        fits[d] = (ctx_d, run(ctx_d))
        ctx.adopt_all(ctx_d)  # the next degree starts from the geometry computed so far
        if d == 0:
            continue
        test = dict(fits[d][1].diagnostics.get("degree_test") or {})
        p_value = test.get("p_value")
        rejected = p_value is not None and p_value < AUTO_ALPHA
        tested.append({"degree": d, **test, "significant": bool(rejected)})
        if not rejected:
            chosen = d - 1
            break
    if chosen is None:
        chosen = AUTO_MAX_DEGREE
    result = _checked(method, *fits[chosen], run)
    if result.poly is not None:
        result.poly.degree_selection = {
            "chosen": chosen,
            "test": f"Wald F-test of the highest-degree coefficients, alpha = {AUTO_ALPHA}",
            "rule": "lowest degree d whose degree-(d + 1) terms are not significant",
            "max_degree": AUTO_MAX_DEGREE,
            "tested": tested,
        }
    return result


def applicable_methods(tm: Telemetry) -> list[str]:
    """Methods the data can support: attitude_ls needs quaternions; orbit_geometry needs EP/SP."""
    return _applicable(bool(np.any(np.isin(tm.mode, NOMINAL_MODES))), tm.has_quaternions)


def _applicable(nominal_modes: bool, quaternions: bool) -> list[str]:
    """:func:`applicable_methods` from whether EP/SP samples and quaternions are present."""
    out = ["orbit_geometry"] if nominal_modes else []
    out.append("twostep")
    if quaternions:
        out.append("attitude_ls")
    return out


def estimate(
    tm: Telemetry,
    tles: Sequence[Tle],
    config: EstimationConfig,
    method: str | None = None,
    progress: ProgressFn | None = None,
    indices: GeomagneticIndices | None = None,
    oems: Sequence[Oem] = (),
) -> EstimateResult:
    """Estimate the bias with one method (default: the configuration's); ``indices`` feed
    the quiet-time rules of ``config.selection``.

    Positions per sample: the passes' x..vz columns, else an OEM of ``oems`` covering the
    sample (first match), else SGP4 from the nearest element set of ``tles``; the result's
    ``ephemeris_sources`` says which served which stretch."""
    m = method or config.method
    if m == "all":
        raise ValueError("use estimate_all() for method 'all'")
    if m == "attitude_ls" and not tm.has_quaternions:
        raise EstimationInputError(
            "attitude_ls needs attitude quaternions (qw, qx, qy, qz columns) in the passes"
        )
    say = progress or (lambda _msg: None)
    say(f"preparing geometry for {len(tm)} samples")
    ctx = Context(tm, tles, config.with_method(m), indices, oems=oems)
    say(f"running {m}")
    result = _run(m, ctx)
    result.ephemeris_sources = ctx.ephemeris_sources
    return result


@dataclass
class Comparison:
    results: dict[str, EstimateResult]
    skipped: dict[str, str]

    def differences(self) -> list[dict[str, Any]]:
        """Pairwise differences per axis in sigma units (axes valid in both estimates only)."""
        out: list[dict[str, Any]] = []
        names = list(self.results)
        for i, a in enumerate(names):
            for b in names[i + 1 :]:
                ra, rb = self.results[a], self.results[b]
                diff = rb.bias_nT - ra.bias_nT
                comb = np.sqrt(ra.sigma_nT**2 + rb.sigma_nT**2)
                both = ra.valid_axes & rb.valid_axes
                out.append(
                    {
                        "a": a,
                        "b": b,
                        "difference_nT": [
                            float(d) if v else None for d, v in zip(diff, both, strict=True)
                        ],
                        "difference_sigma": [
                            float(d / c) if v and c > 0 else None
                            for d, c, v in zip(diff, comb, both, strict=True)
                        ],
                    }
                )
        return out

    def to_dict(self) -> dict[str, Any]:
        return {
            "method": "all",
            "results": {k: v.to_dict() for k, v in self.results.items()},
            "skipped": self.skipped,
            "comparison": self.differences(),
        }


def estimate_all(
    tm: Telemetry,
    tles: Sequence[Tle],
    config: EstimationConfig,
    progress: ProgressFn | None = None,
    indices: GeomagneticIndices | None = None,
    oems: Sequence[Oem] = (),
    threads: int | None = 1,
) -> Comparison:
    """Run every applicable method on the same data with one geometry: the ephemeris, attitude,
    Sun and IGRF-14 field are computed once and reused by every method.

    ``threads``: the methods run side by side in up to this many threads (None: the thread
    budget of :func:`calib_core.set_igrf_threads`, one per core unless a job worker limits
    it; 1, the default: one after the other). The results are the same either way, bit for
    bit: after the shared geometry is computed each method only reads it. On a 10 Hz day
    on 2 cores the threads gained nothing (the methods hold the GIL between their short
    numpy operations; ``python bench/estimate.py --all-rounds 3``), hence the default."""
    say = progress or (lambda _msg: None)
    say(f"preparing geometry for {len(tm)} samples")
    base = Context(tm, tles, config, indices, oems=oems)
    nominal = bool(base.modes_present & set(NOMINAL_MODES))  # as applicable_methods(tm)
    applicable = _applicable(nominal, base.tm.has_quaternions)
    runnable = [m for m in METHODS if m in applicable]
    n_threads = min(thread_budget() if threads is None else max(int(threads), 1), len(runnable))
    outcomes: dict[str, EstimateResult | str] = {}
    if n_threads > 1:
        _prepare_shared(base, runnable)
        contexts = {m: base.with_config(config.with_method(m)) for m in runnable}
        # the longest first: the others share the remaining threads meanwhile
        order = [m for m in _LONGEST_FIRST if m in runnable]
        order += [m for m in runnable if m not in order]
        for m in order:  # progress from the calling thread only
            say(f"running {m} (side by side, {n_threads} threads)")
        with ThreadPoolExecutor(max_workers=n_threads, thread_name_prefix="estimate") as pool:
            futures = {m: pool.submit(_run_caught, m, contexts[m]) for m in order}
            outcomes = {m: futures[m].result() for m in runnable}
    else:
        sequence = [m for m in _SEQUENTIAL if m in runnable]
        for m in sequence + [m for m in runnable if m not in sequence]:
            say(f"running {m}")
            ctx = base.with_config(config.with_method(m))
            outcomes[m] = _run_caught(m, ctx)
            base.adopt_all(ctx)  # the next method starts from the geometry computed so far
    results: dict[str, EstimateResult] = {}
    skipped: dict[str, str] = {}
    for m in METHODS:
        out = outcomes.get(m)
        if m not in applicable:
            skipped[m] = (
                "no quaternions in the data" if m == "attitude_ls" else "no earth/sun mode data"
            )
        elif isinstance(out, EstimateResult):
            results[m] = out
        else:
            skipped[m] = str(out)
    return Comparison(results=results, skipped=skipped)


#: the methods by their usual run time, the longest first (the order of the threads' work)
_LONGEST_FIRST = ("attitude_ls", "orbit_geometry", "twostep")
#: the order of the methods one after the other: ``twostep`` after ``attitude_ls``, whose block
#: means of the reference field it reuses (:meth:`Context.companion_reference`)
_SEQUENTIAL = ("orbit_geometry", "attitude_ls", "twostep")


def _run_caught(method: str, ctx: Context) -> EstimateResult | str:
    """The method's result, or why the data do not support it."""
    try:
        result = _run(method, ctx)
    except EstimationInputError as exc:
        return str(exc)
    result.ephemeris_sources = ctx.ephemeris_sources
    return result


def _prepare_shared(base: Context, methods: list[str]) -> None:
    """Compute the geometry that more than one method reads, once, before they run side by
    side (each then starts from a copy of ``base``)."""
    cfg = base.config
    try:
        _ = (base.usable_without_torquer, base.attitude_known, base.b_body_nT, base.noise_nT)
        _ = (base.mode_run, base.ephemeris_kinds)
        if "twostep" in methods or "attitude_ls" in methods:
            _ = base.igrf_field
        if "twostep" in methods:
            base.companion_blocks(cfg.twostep.max_rate_Hz, attitude=False)
        if "attitude_ls" in methods:
            base.companion_blocks(cfg.attitude_ls.max_rate_Hz, attitude=True)
    except EstimationInputError:
        pass  # each method reports it
