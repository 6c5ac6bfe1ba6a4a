"""Geometry shared by the estimators: ephemeris, attitude, Sun and the IGRF-14 reference field.

Everything is computed once per estimation, vectorised over all samples, and cached:

- ephemeris per sample from the pass's own x..vz columns, else an OEM covering the sample,
  else SGP4 from the TLE nearest in epoch (:mod:`calib_core._ephemeris_sources`);
- attitude (rows = body axes in ECI, ``v_body = rows @ v_eci``) from the measured quaternions
  when present, else the nominal attitude of each sample's mode (EP: LVLH; SP: docs/methods.md);
- the IGRF-14 field in ECI, evaluated on a decimated grid (<= 10 s spacing) and interpolated
  with a cubic spline per contiguous stretch (:mod:`calib_core._block_reference`): the field seen
  from LEO varies on the scale of minutes, so at 10 s spacing the interpolation error is below
  0.01 nT while a day of 10 Hz data needs 100x fewer field syntheses. The companion estimators
  evaluate the splines at their block means only (:meth:`Context.block_reference`);
  ``orbit_geometry``'s checks (field-proportional errors, residual RMS) at their samples
  (:meth:`Context.b_ref_mag_at`), so ``estimate_all`` synthesises the field once.

Degree-independent reductions (block means, windows) are kept in :meth:`Context.memo`, shared by
the contexts :meth:`Context.with_config` makes, so ``poly_degree: "auto"`` reduces the data once.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable, Sequence
from functools import cached_property
from typing import Any, TypeVar

import numpy as np
from numpy.typing import NDArray

from ._arrays import BoolArray, FloatArray
from ._block_reference import BlockReference, IgrfSplines, block_reference, igrf_splines
from ._blocks import Blocks, cluster_ids, make_blocks
from ._ephemeris_sources import ephemeris_states, source_spans
from ._oem_model import Oem
from .config import EstimationConfig
from .frames import (
    lvlh_rows,
    matvec,
    quat_to_rows_body_to_eci,
    sun_pointing_rows,
)
from .selection import GeomagneticIndices, Selection, select_quiet
from .sun import sun_unit_teme
from .telemetry import Telemetry
from .tle import Tle

_T = TypeVar("_T")
#: the noise estimate uses at most this many blocks of this many consecutive samples
_NOISE_BLOCKS, _NOISE_BLOCK = 8, 8192
#: modes with a nominal attitude (docs/methods.md)
NOMINAL_MODES = ("earth", "sun")


class EstimationInputError(ValueError):
    """The telemetry cannot be estimated as given (the message says why and how to fix it)."""


class Context:
    """Per-estimation geometry; arrays are (N, ...) aligned with the telemetry samples."""

    def __init__(
        self,
        tm: Telemetry,
        tles: Sequence[Tle],
        config: EstimationConfig,
        indices: GeomagneticIndices | None = None,
        oems: Sequence[Oem] = (),
    ) -> None:
        if len(tm) == 0:
            raise EstimationInputError("no samples to estimate from")
        self.tm = tm.raw()  # the raw field b + ob: estimates are of the total bias
        self.tles = list(tles)
        self.oems = list(oems)
        self.config = config
        self.indices = indices
        self.mount = config.mount_matrix
        self.t: FloatArray = tm.time_unix
        #: degree-independent reductions (:meth:`memo`), shared with :meth:`with_config` copies
        self._memo: dict[tuple[Any, ...], Any] = {}
        if not tm.has_ephemeris and not self.tles and not self.oems:
            raise EstimationInputError(
                "no ephemeris: give the spacecraft a TLE or an OEM, or upload passes with "
                "x..vz columns"
            )

    def with_config(self, config: EstimationConfig) -> Context:
        """A context for another method on the same data, sharing the computed geometry."""
        other = Context.__new__(Context)
        other.__dict__.update(self.__dict__)
        other.config = config
        if not np.array_equal(config.mount_matrix, self.mount):
            other.mount = config.mount_matrix
            for key in ("b_body_nT", "b_ref_mag_nT"):
                other.__dict__.pop(key, None)
        return other

    def memo(self, key: tuple[Any, ...], build: Callable[[], _T]) -> _T:
        """``build()``, computed once per ``key`` for these samples: for reductions that do not
        depend on the polynomial degree (``key`` names everything else they depend on, e.g.
        with :meth:`config_key`). Shared by the contexts :meth:`with_config` makes."""
        if key not in self._memo:
            value = build()
            self._memo.setdefault(key, value)  # the first stored wins (threads, estimate_all)
        return self._memo[key]  # type: ignore[no-any-return]

    def for_blocks(self, blocks: Blocks, name: str, build: Callable[[], _T]) -> _T:
        """``build()`` for this ``blocks`` object, once (:meth:`memo`): reductions of the block
        plan that ``twostep`` and ``attitude_ls`` share (block means of the field, the drift
        and regressor basis, the orbit period). The entry holds ``blocks``, so its id stays
        unique while the entry lives."""
        held, value = self.memo(("for_blocks", id(blocks), name), lambda: (blocks, build()))
        return value if held is blocks else build()

    def batch_ids(self, blocks: Blocks, period_s: float) -> NDArray[np.intp]:
        """(K,) orbit-long batch of each block (:func:`calib_core._blocks.cluster_ids`), once
        per block plan and period (:meth:`for_blocks`); read-only."""

        def build() -> NDArray[np.intp]:
            ids = cluster_ids(blocks.t_unix, period_s)
            ids.setflags(write=False)  # shared by the fits of both companion estimators
            return ids

        return self.for_blocks(blocks, f"batches {float(period_s)!r}", build)

    def config_key(self, method: str) -> str:
        """The configuration of ``method`` without its polynomial degree (a :meth:`memo` key)."""
        cfg = self.config.with_degree(method, 0).with_method(method)
        return json.dumps(cfg.to_dict(), sort_keys=True)

    def adopt_all(self, other: Context) -> None:
        """Keep everything ``other`` (made by :meth:`with_config` from this context with a
        configuration that differs by the method or the polynomial degree only) has computed:
        no cached value depends on them (the selection, the torquer rule, the regressors and
        the mounting are common settings)."""
        if other.tm is not self.tm:
            raise ValueError("adopt_all needs a context of the same telemetry")
        for key, value in other.__dict__.items():
            if key != "config":
                self.__dict__.setdefault(key, value)

    #: cached per-sample geometry that a subset can slice instead of recomputing
    _PER_SAMPLE = (
        "b_body_nT",
        "sun_unit",
        "lvlh_rows",
        "sp_rows",
        "attitude_rows",
        "attitude_known",
        "usable",
        "b_ref_eci_nT",
        "b_ref_body_nT",
        "b_ref_mag_nT",
        "b_ref_norm_nT",
        "regressor_values",
    )

    def subset(self, index: NDArray[np.intp]) -> Context:
        """A context for some of the samples (sorted indices), sharing the geometry computed
        so far (sliced) and the measured white noise of the whole data. A contiguous range is
        made once (:meth:`memo`): the split-half check of every degree reuses its reductions."""
        contiguous = index.size > 0 and int(index[-1]) - int(index[0]) + 1 == index.size
        if not contiguous:
            return self._subset(index)
        key = ("subset", int(index[0]), int(index.size))
        span = slice(int(index[0]), int(index[-1]) + 1)  # views instead of copies
        return self.memo(key, lambda: self._subset(span)).with_config(self.config)

    def adopt_subset(self, index: NDArray[np.intp], sub: Context) -> None:
        """After a method ran on ``sub`` = :meth:`subset` (index): keep what it computed (the
        geometry of those samples) for the next method's subset of the same samples."""
        if index.size == 0:
            return
        shared = self._memo.get(("subset", int(index[0]), int(index.size)))
        if isinstance(shared, Context) and shared.tm is sub.tm:
            shared.adopt_all(sub)

    def _subset(self, index: NDArray[np.intp] | slice) -> Context:
        other = Context(self.tm.select(index), self.tles, self.config, self.indices, oems=self.oems)
        other.mount = self.mount
        cached = self.__dict__
        for key in self._PER_SAMPLE:
            if key in cached:
                other.__dict__[key] = cached[key][index]
        if "_ephemeris" in cached:
            r, v, ok, src, labels = cached["_ephemeris"]
            other.__dict__["_ephemeris"] = (r[index], v[index], ok[index], src[index], labels)
        if "noise_nT" in cached:
            other.__dict__["noise_nT"] = cached["noise_nT"]
        if "igrf_field" in cached:  # splines of time: valid for any of the samples
            other.__dict__["igrf_field"] = cached["igrf_field"]
        if "selection" in cached:
            whole: Selection = cached["selection"]
            other.__dict__["selection"] = Selection(keep=whole.keep[index], report=whole.report)
        return other

    @property
    def n(self) -> int:
        return len(self.tm)

    @cached_property
    def b_body_nT(self) -> FloatArray:
        """Measured field in the body frame (v_body = mount @ v_mag)."""
        if np.array_equal(self.mount, np.eye(3)):
            return self.tm.b_nT
        return np.asarray(np.einsum("ij,nj->ni", self.mount, self.tm.b_nT), dtype=np.float64)

    @cached_property
    def _ephemeris(
        self,
    ) -> tuple[FloatArray, FloatArray, BoolArray, NDArray[np.intp], list[str]]:
        return ephemeris_states(self.tm, self.tles, self.oems)

    @cached_property
    def ephemeris_kinds(self) -> str:
        """The kinds of ephemeris used, joined by '+' (``telemetry``, ``oem``, ``tle``, ...)."""
        _, _, _, src, labels = self._ephemeris
        seen = np.flatnonzero(np.bincount(src[src >= 0], minlength=len(labels)))
        used = [labels[int(i)].split(":", 1)[0] for i in seen]
        return "+".join(dict.fromkeys(used)) or "none"

    @property
    def ephemeris_sources(self) -> list[dict[str, str]]:
        """``[{from, to, source}]``: which ephemeris served each stretch of samples (a new list
        each time, of the spans made once)."""
        return [dict(span) for span in self._source_spans]

    @cached_property
    def _source_spans(self) -> list[dict[str, str]]:
        _, _, _, src, labels = self._ephemeris
        return source_spans(self.t, src, labels)

    @property
    def r_km(self) -> FloatArray:
        return self._ephemeris[0]

    @property
    def v_km_s(self) -> FloatArray:
        return self._ephemeris[1]

    @property
    def ephemeris_ok(self) -> BoolArray:
        return self._ephemeris[2]

    @cached_property
    def sun_unit(self) -> FloatArray:
        return sun_unit_teme(self.t)

    @cached_property
    def lvlh_rows(self) -> FloatArray:
        return lvlh_rows(self.r_km, self.v_km_s)

    @cached_property
    def sp_rows(self) -> FloatArray:
        return sun_pointing_rows(self.r_km, self.v_km_s, self.sun_unit)

    @cached_property
    def attitude_rows(self) -> FloatArray:
        """ECI -> body rotation per sample (NaN for a non-nominal mode without quaternions)."""
        if self.tm.quat_wxyz is not None:
            return np.ascontiguousarray(
                np.transpose(quat_to_rows_body_to_eci(self.tm.quat_wxyz), (0, 2, 1))
            )
        rows = np.full((self.n, 3, 3), np.nan)
        ep = self.tm.mode == "earth"
        sp = self.tm.mode == "sun"
        rows[ep] = self.lvlh_rows[ep]
        rows[sp] = self.sp_rows[sp]
        return rows

    @cached_property
    def mode_run(self) -> NDArray[np.int64]:
        """(N,) the number of mode changes up to each sample: equal for the samples of one
        run of a mode (between mode changes)."""
        mode = self.tm.mode
        change = np.zeros(self.n, dtype=np.int64)
        change[1:] = mode[1:] != mode[:-1]
        return np.cumsum(change)

    @cached_property
    def modes_present(self) -> frozenset[str]:
        """The mode labels of the samples (one look per run of a mode, :attr:`mode_run`)."""
        mode_run = self.mode_run
        starts = np.flatnonzero(np.r_[True, mode_run[1:] != mode_run[:-1]])
        return frozenset(str(m) for m in self.tm.mode[starts].tolist())

    @cached_property
    def attitude_known(self) -> BoolArray:
        """Samples with an attitude: all with quaternions, else those of a nominal mode."""
        if self.tm.quat_wxyz is not None:
            return np.asarray(np.isfinite(self.tm.quat_wxyz).all(axis=1), dtype=bool)
        return np.asarray((self.tm.mode == "earth") | (self.tm.mode == "sun"), dtype=bool)

    @cached_property
    def usable(self) -> BoolArray:
        """Samples any estimator may use: quiet (``estimation.selection``), finite, ephemeris
        ok, magnetorquer off."""
        ok = self.selection.keep & self.ephemeris_ok & np.isfinite(self.tm.b_nT).all(axis=1)
        if self.tm.mtq is not None and self.config.mtq == "exclude":
            ok &= ~self.tm.mtq
        if self.config.regressors:
            ok &= np.isfinite(self.regressor_values).all(axis=1)
        return np.asarray(ok, dtype=bool)

    @cached_property
    def selection(self) -> Selection:
        """Quiet-time selection over all samples (keep-mask and report; docs/methods.md)."""
        sel_cfg = self.config.selection
        r = self.r_km if sel_cfg.exclude_abs_mlat_above_deg is not None else None
        ok = self.ephemeris_ok if r is not None else None
        return select_quiet(self.t, r, sel_cfg, self.indices, position_ok=ok)

    @cached_property
    def usable_without_torquer(self) -> BoolArray:
        """:attr:`usable` without magnetorquer samples even with ``mtq: regress``: for an
        estimator that fits no K (``orbit_geometry``), a kept torquer sample is pure error."""
        if self.tm.mtq is None:
            return self.usable
        return np.asarray(self.usable & ~self.tm.mtq, dtype=bool)

    @cached_property
    def regressor_values(self) -> FloatArray:
        """(N, m) the configured regressor columns (``estimation.regressors``), in their units.

        Raises EstimationInputError naming a column that the passes lack (or only some have).
        """
        names = self.config.regressors
        out = np.empty((self.n, len(names)))
        partial = dict(self.tm.extra.get("partial_columns") or {})  # type: ignore[call-overload]
        for i, name in enumerate(names):
            col = self.tm.temperature_C if name == "temperature" else self.tm.hk.get(name)
            if col is None:
                where = (
                    f"{partial[name]} of the passes used lack it"
                    if name in partial
                    else "the passes used do not have it"
                )
                raise EstimationInputError(
                    f"regressor column {name!r} (estimation.regressors) is missing: {where}; "
                    "upload passes with that column or remove it from estimation.regressors"
                )
            out[:, i] = col
        return out

    @cached_property
    def noise_nT(self) -> FloatArray:
        """White-noise 1-sigma per magnetometer axis (nT), from third differences of evenly
        spaced usable samples (robust: median absolute deviation). The field's own third
        difference is negligible at LEO cadences (< 0.1 nT at 10 s)."""
        idx = np.flatnonzero(self.usable)
        if idx.size < 8:
            return np.full(3, np.nan)
        if idx.size > _NOISE_BLOCKS * _NOISE_BLOCK:
            # a stationary statistic: evenly spread blocks of consecutive samples suffice
            starts = np.linspace(0, idx.size - _NOISE_BLOCK, _NOISE_BLOCKS).astype(np.intp)
            idx = idx[(starts[:, None] + np.arange(_NOISE_BLOCK)[None, :]).ravel()]
        t = self.t[idx]
        b = self.tm.b_nT[idx]
        d3 = b[3:] - 3 * b[2:-1] + 3 * b[1:-2] - b[:-3]
        dt = np.diff(t)
        even = (np.abs(dt[2:] - dt[:-2]) < 1e-6 * dt[:-2]) & (
            np.abs(dt[1:-1] - dt[:-2]) < 1e-6 * dt[:-2]
        )
        even &= dt[:-2] <= 60.0
        if np.count_nonzero(even) < 8:
            return np.full(3, np.nan)
        d3 = d3[even]
        mad = np.median(np.abs(d3 - np.median(d3, axis=0)), axis=0)
        return np.asarray(1.4826 * mad / np.sqrt(20.0), dtype=np.float64)

    @cached_property
    def igrf_field(self) -> IgrfSplines:
        """IGRF-14 (ECI) along the ephemeris of the samples with one, as splines of time."""
        idx = np.flatnonzero(self.ephemeris_ok)
        return _igrf_splines(self.t[idx], self.r_km[idx])

    @cached_property
    def b_ref_eci_nT(self) -> FloatArray:
        """IGRF-14 at each sample's position, ECI (TEME) components, nT (NaN where no ephemeris)."""
        out = np.full((self.n, 3), np.nan)
        idx = np.flatnonzero(self.ephemeris_ok)
        if idx.size == 0:
            return out
        out[idx] = self.igrf_field.at(self.t[idx], self.r_km[idx])
        return out

    def companion_blocks(self, max_rate_Hz: float, attitude: bool) -> Blocks:
        """Block means plan (:func:`calib_core._blocks.make_blocks`) of the usable samples, with
        an attitude when ``attitude``; made once per rate (``twostep`` and ``attitude_ls``
        share it when every sample has an attitude)."""
        attitude = attitude and not bool(np.all(self.attitude_known))

        def build() -> Blocks:
            candidate = self.usable & self.attitude_known if attitude else self.usable
            return make_blocks(self.t, self.tm.mode, candidate, max_rate_Hz, self.mode_run)

        return self.memo(("blocks", float(max_rate_Hz), attitude), build)

    def companion_reference(self, blocks: Blocks, attitude: bool) -> BlockReference:
        """:meth:`block_reference` of a block plan, once per plan (:meth:`for_blocks`). Without
        ``attitude``, the reference with attitude of the same plan serves when one was made
        (its ECI field and |B|^2 are the same numbers: ``estimate_all`` runs ``attitude_ls``
        before ``twostep``)."""
        if not attitude:
            held = self._memo.get(("for_blocks", id(blocks), "reference:attitude"))
            if held is not None and held[0] is blocks:
                full: BlockReference = held[1]
                return dataclasses.replace(full, rows=None, b_body_nT=None)
        name = "reference:attitude" if attitude else "reference"
        return self.for_blocks(blocks, name, lambda: self.block_reference(blocks, attitude))

    def block_reference(self, blocks: Blocks, attitude: bool) -> BlockReference:
        """Block means of IGRF-14 (ECI), of its square and, with ``attitude`` (quaternions),
        of the rotation and the field in the body frame (:mod:`calib_core._block_reference`).
        The blocks' samples must have an ephemeris."""
        q = self.tm.quat_wxyz if attitude else None
        if attitude and q is None:
            raise ValueError("block_reference with attitude needs quaternions")
        return block_reference(blocks, self.t, self.r_km, self.igrf_field, q)

    @cached_property
    def b_ref_body_nT(self) -> FloatArray:
        return matvec(self.attitude_rows, self.b_ref_eci_nT)

    def b_ref_mag_at(
        self, idx: NDArray[np.intp], eci: FloatArray | None = None, rows: FloatArray | None = None
    ) -> FloatArray:
        """IGRF-14 in the magnetometer frame at a subset of samples (from :attr:`igrf_field`,
        the splines the companions share: within 0.01 nT of a synthesis at each sample;
        ``eci`` and ``rows``: the field in ECI and :meth:`attitude_rows_at` at them, when
        already computed)."""
        if eci is None:
            eci = self.igrf_field.at(self.t[idx], self.r_km[idx])
        body = matvec(self.attitude_rows_at(idx) if rows is None else rows, eci)
        return np.asarray(body @ self.mount, dtype=np.float64)

    def attitude_rows_at(self, idx: NDArray[np.intp]) -> FloatArray:
        """ECI -> body rows at a subset of samples (see :attr:`attitude_rows`)."""
        if "attitude_rows" in self.__dict__:
            return np.asarray(self.attitude_rows[idx], dtype=np.float64)
        if self.tm.quat_wxyz is not None:
            R = quat_to_rows_body_to_eci(self.tm.quat_wxyz[idx])
            return np.ascontiguousarray(np.transpose(R, (0, 2, 1)))
        return self.nominal_rows_at(idx)

    def nominal_rows_at(self, idx: NDArray[np.intp]) -> FloatArray:
        """ECI -> nominal frame rows of each sample's mode at a subset of samples: LVLH for
        ``earth``, the Sun-pointing frame for ``sun``, NaN for any other mode. These are the
        nominal attitudes and the transformation frames of ``orbit_geometry``."""
        rows = np.full((idx.size, 3, 3), np.nan)
        mode = self.tm.mode[idx]
        r, v = self.r_km[idx], self.v_km_s[idx]
        ep, sp = mode == "earth", mode == "sun"
        rows[ep] = lvlh_rows(r[ep], v[ep])
        rows[sp] = sun_pointing_rows(r[sp], v[sp], sun_unit_teme(self.t[idx][sp]))
        return rows

    @cached_property
    def b_ref_mag_nT(self) -> FloatArray:
        """IGRF-14 in the magnetometer frame (v_mag = mount.T @ v_body)."""
        if np.array_equal(self.mount, np.eye(3)):
            return self.b_ref_body_nT
        return np.asarray(np.einsum("ji,nj->ni", self.mount, self.b_ref_body_nT), dtype=np.float64)

    @cached_property
    def b_ref_norm_nT(self) -> FloatArray:
        return np.asarray(np.linalg.norm(self.b_ref_eci_nT, axis=1), dtype=np.float64)


def _igrf_splines(t: FloatArray, r_km: FloatArray) -> IgrfSplines:
    """IGRF-14 along (t, r) as splines (one synthesis of the <= 10 s grid)."""
    return igrf_splines(t, r_km)


def _igrf_interpolated(t: FloatArray, r_km: FloatArray) -> FloatArray:
    """IGRF at (t, r) via a <= 10 s grid and cubic splines per contiguous stretch."""
    return igrf_splines(t, r_km).at(t, r_km)


def reference_field_mag_nT(
    tm: Telemetry, tles: Sequence[Tle], mount: NDArray[np.float64], oems: Sequence[Oem] = ()
) -> FloatArray:
    """IGRF-14 (N, 3) in the magnetometer frame at each sample, from the measured attitude
    (quaternions) and the ephemeris of :class:`Context` (x..vz columns, else an OEM, else
    SGP4 from the TLEs); NaN where none serves. ``mount``: v_body = mount @ v_mag. The field
    is evaluated as in :class:`Context` (<= 10 s grid and cubic splines)."""
    if tm.quat_wxyz is None:
        raise EstimationInputError("the reference field in the magnetometer frame needs qw..qz")
    if tm.r_km is None and not tles and not oems:
        raise EstimationInputError("no ephemeris: give the spacecraft a TLE or x..vz columns")
    r, _v, ok, _src, _labels = ephemeris_states(tm, tles, oems)
    out = np.full((len(tm), 3), np.nan)
    idx = np.flatnonzero(ok & np.isfinite(tm.quat_wxyz).all(axis=1))
    if idx.size == 0:
        return out
    eci = _igrf_interpolated(tm.time_unix[idx], r[idx])
    eci_to_body = np.transpose(quat_to_rows_body_to_eci(tm.quat_wxyz[idx]), (0, 2, 1))
    out[idx] = matvec(eci_to_body, eci) @ np.asarray(mount, dtype=np.float64)
    return out
