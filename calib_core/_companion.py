"""The parameter layout and fit record shared by the companion estimators.

``twostep`` and ``attitude_ls`` estimate one bias (3, magnetometer frame, nT) per group, the
symmetric scale matrix D (six terms, dimensionless), a small rotation omega (rad, model check
of ``attitude_ls`` only) and the ring-current field q (nT); :class:`Layout` orders them and
:class:`Fit` carries a solution to :func:`calib_core._assemble.assemble_result`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ._arrays import BoolArray, FloatArray
from ._blocks import Blocks
from ._covariance import Covariance
from ._ring_current import RING_CURRENT_PRIOR_NT

IntArray = NDArray[np.intp]

#: order of the six independent terms of a symmetric 3x3 matrix D
D_TERMS = ("xx", "yy", "zz", "xy", "xz", "yz")
_D_INDEX = ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))
#: a-priori 1-sigma of each term of D (dimensionless): a weak bound (fluxgate scale and
#: non-orthogonality errors are typically below 1e-2) that only regularises undetermined terms
D_PRIOR = 0.1


def d_matrix(d: FloatArray) -> FloatArray:
    """Symmetric 3x3 matrix from its six terms (xx, yy, zz, xy, xz, yz)."""
    out = np.zeros((3, 3))
    for k, (i, j) in enumerate(_D_INDEX):
        out[i, j] = out[j, i] = d[k]
    return out


def d_sigma_matrix(cov_d: FloatArray) -> FloatArray:
    """1-sigma of each term of D as a symmetric 3x3 matrix, from the (6, 6) covariance."""
    return d_matrix(np.sqrt(np.clip(np.diag(cov_d), 0.0, None)))


def robust_keep(z: FloatArray, clip_sigma: float) -> BoolArray:
    """Rows whose standardised residuals (K,) or (K, q) all lie within ``clip_sigma`` robust
    sigmas (1.4826 x median absolute deviation, per column) of the column median."""
    zz = z.reshape(z.shape[0], -1)
    med = np.median(zz, axis=0)
    dev = np.abs(zz - med)
    robust = 1.4826 * np.median(dev, axis=0)
    return np.asarray(np.all(dev <= clip_sigma * robust, axis=1), dtype=bool)


@dataclass(frozen=True)
class Layout:
    """Unknowns, in this order: one bias offset (3) per group (a mode label, or ``all``); the
    drift polynomial's higher terms (3 per degree j = 1..``degree``, shared by the groups); the
    regressor coefficients (3 per regressor, normalised, :mod:`calib_core._model_terms`); D's six
    terms (with ``full``); a small rotation omega (3, rad, with ``rotation``: a misaligned mounting
    or attitude, B_m = (I + D) R + omega x R + b; only in the model check of ``attitude_ls``, as a
    rotation leaves |B| unchanged); the time shift dt (with ``time_shift``, s); the
    ring-current field q (nT, with ``external``). The sizes and slices are computed once per
    layout (it is immutable)."""

    groups: tuple[str, ...]
    full: bool
    external: bool = False
    rotation: bool = False
    degree: int = 0
    regressors: int = 0
    time_shift: bool = False

    @staticmethod
    def for_blocks(
        blocks: Blocks,
        per_mode: bool,
        full: bool,
        external: bool = False,
        degree: int = 0,
        regressors: int = 0,
        time_shift: bool = False,
    ) -> Layout:
        groups = tuple(sorted({str(m) for m in blocks.mode})) if per_mode else ("all",)
        return Layout(
            groups=groups or ("all",),
            full=full,
            external=external,
            degree=degree,
            regressors=regressors,
            time_shift=time_shift,
        )

    def with_full(self, rotation: bool = False) -> Layout:
        """The same unknowns plus D, and omega with ``rotation`` (the model check's fit)."""
        return dataclasses.replace(self, full=True, rotation=rotation)

    @cached_property
    def n_offsets(self) -> int:
        return 3 * len(self.groups)

    @cached_property
    def drift(self) -> slice:
        """Drift terms, degree-major: (j = 1: x, y, z), (j = 2: x, y, z), ..."""
        return slice(self.n_offsets, self.n_offsets + 3 * self.degree)

    @cached_property
    def reg(self) -> slice:
        """Regressor coefficients, regressor-major: (regressor 0: x, y, z), ..."""
        return slice(self.drift.stop, self.drift.stop + 3 * self.regressors)

    @cached_property
    def n_bias_terms(self) -> int:
        """Offsets, drift and regressor terms: every parameter of b(t)."""
        return int(self.reg.stop)

    @cached_property
    def p(self) -> int:
        return (
            self.n_bias_terms
            + (6 if self.full else 0)
            + (3 if self.rotation else 0)
            + (1 if self.time_shift else 0)
            + (1 if self.external else 0)
        )

    def bias(self, g: int) -> slice:
        return slice(3 * g, 3 * g + 3)

    @cached_property
    def d(self) -> slice:
        return slice(self.n_bias_terms, self.n_bias_terms + 6)

    @property
    def omega(self) -> slice:
        """The rotation terms (only with ``rotation``)."""
        if not self.rotation:
            raise ValueError("this layout has no rotation terms")
        start = self.n_bias_terms + (6 if self.full else 0)
        return slice(start, start + 3)

    @property
    def dt(self) -> int:
        """Index of the time shift (only with ``time_shift``)."""
        if not self.time_shift:
            raise ValueError("this layout has no time-shift term")
        return self.n_bias_terms + (6 if self.full else 0) + (3 if self.rotation else 0)

    @property
    def q(self) -> int:
        """Index of the ring-current field q (only with ``external``)."""
        if not self.external:
            raise ValueError("this layout has no external-field term")
        return self.p - 1

    def group_of(self, mode: NDArray[np.str_]) -> IntArray:
        if self.groups == ("all",):
            return np.zeros(mode.shape, dtype=np.intp)
        labels = np.asarray(self.groups, dtype=np.str_)  # sorted by construction
        return np.asarray(np.searchsorted(labels, mode), dtype=np.intp)

    def prior_sigma(self, bias_prior_nT: float) -> FloatArray:
        """A-priori 1-sigma of each unknown; drift and (normalised) regressor terms share the
        bias prior: each may move the bias by that much over the data span or one regressor
        standard deviation."""
        ps = np.full(self.p, float(bias_prior_nT))
        if self.full:
            ps[self.d] = D_PRIOR
        if self.rotation:
            ps[self.omega] = D_PRIOR
        if self.time_shift:
            ps[self.dt] = TIME_SHIFT_PRIOR_S
        if self.external:
            ps[self.q] = RING_CURRENT_PRIOR_NT
        return ps


#: a-priori 1-sigma of the time-tag shift (s): a weak bound (missions find tenths of a second)
TIME_SHIFT_PRIOR_S = 10.0


@dataclass
class Fit:
    """What an estimator hands to :func:`assemble_result`."""

    method: str
    blocks: Blocks
    used: BoolArray  # (K,) blocks used in the final fit (False: clipped as outliers)
    layout: Layout
    x: FloatArray  # (p,) solution: biases (magnetometer frame, nT) then D's terms
    covariance: Covariance
    period_s: float
    residual_rms_nT: float | None
    diagnostics: dict[str, Any]
    failure: str | None = None  # the fit itself failed (e.g. no convergence): nothing valid
    reference_max_nT: float | None = None  # largest |B_IGRF| of the blocks (scale validity)


#: a term of D this many sigmas from zero means a bias-only model is inadequate
D_SIGNIFICANT = 3.0


def with_model_check(fit: Fit, full: Fit) -> Fit:
    """Model-adequacy check of a bias-only fit against the same fit with D.

    The change of each bias component between the two fits is added in quadrature to its
    variance (a wrong model must not report the precision of a right one). A real sensor
    always has some scale/non-orthogonality (and alignment) error, which a bias-only fit
    absorbs into its bias; the change is that error as the fuller fit sees it. When D is well
    determined and small the change is small too; when the data cannot determine D (a short
    arc, a poor attitude spread), D is not shown to be absent merely because no term of it is
    significant, and the change, however large, is the honest measure of what the bias-only
    fit may err by. ``max_D_over_sigma`` (any term of D, or of the rotation omega when the
    check fits one, more than ``D_SIGNIFICANT`` sigmas from zero: ``D_significant``) says
    whether the data show the omitted terms directly. Nothing is added when the fit with D
    failed.
    """
    lay = full.layout
    d = full.x[lay.d]
    terms = np.r_[np.arange(lay.p)[lay.d], np.arange(lay.p)[lay.omega] if lay.rotation else []]
    terms = terms.astype(np.intp)
    t_sig = np.sqrt(np.clip(np.diag(full.covariance.cov)[terms], 1e-30, None))
    z = float(np.max(np.abs(full.x[terms]) / t_sig))
    k = 3 * len(fit.layout.groups)
    change = fit.x[:k] - full.x[:k]
    added = full.failure is None
    cov = fit.covariance.cov.copy()
    if added:
        cov[:k, :k] += np.diag(change**2)
    fit.covariance = dataclasses.replace(fit.covariance, cov=cov)
    fit.diagnostics["model_check"] = {
        "test": "bias-only vs bias + D fit of the same data",
        "max_D_over_sigma": z,
        "D": d_matrix(d).tolist(),
        "rotation_deg": np.degrees(full.x[lay.omega]).tolist() if lay.rotation else None,
        "D_significant": bool(z > D_SIGNIFICANT),
        "bias_change_nT": change.reshape(-1, 3).tolist(),
        "added_to_sigma": added,
    }
    return fit


def empty_fit(
    method: str, blocks: Blocks, layout: Layout, period_s: float, prior: FloatArray, reason: str
) -> Fit:
    """A fit with no information (too few usable blocks): every axis invalid, sigma = prior."""
    cov = Covariance(
        cov=np.diag(prior**2),
        cov_white=np.diag(prior**2),
        scale2=1.0,
        inflation=1.0,
        student=1.0,
        clusters=0,
        measured=False,
        reason=reason,
    )
    return Fit(
        method=method,
        blocks=blocks,
        used=np.zeros(len(blocks), dtype=bool),
        layout=layout,
        x=np.zeros(layout.p),
        covariance=cov,
        period_s=period_s,
        residual_rms_nT=None,
        diagnostics={},
    )
