"""The estimate every estimator returns (docs/methods.md, "Result fields and diagnostics").

All vectors are in the **magnetometer** frame (the frame of the uploaded bx, by, bz), nT.
The slowly varying bias is Delta(t) = sum_j coefficients_nT[axis][j] * (t - t0)**j with t in
Unix seconds; ``bias_nT`` is Delta(epoch) and ``epoch`` == ``valid_to``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .timeutil import unix_to_iso


@dataclass
class BiasPolynomial:
    """Delta(t) per magnetometer axis: coefficients in ascending powers of (t - t0), t in s."""

    degree: int
    coefficients_nT: NDArray[np.float64]  # (3, degree + 1), nT / s**j
    t0_unix: float
    #: (3, degree + 1, degree + 1) covariance of each axis's coefficients, (nT / s**j)^2
    covariance_nT2: NDArray[np.float64] | None = None
    #: how the degree was chosen (``poly_degree: "auto"``)
    degree_selection: dict[str, Any] | None = None

    def sigma_at(self, t_unix: ArrayLike) -> NDArray[np.float64]:
        """1-sigma of Delta(t) per axis (N, 3) from the coefficients' covariance (NaN without)."""
        dt = np.atleast_1d(np.asarray(t_unix, dtype=np.float64)) - self.t0_unix
        if self.covariance_nT2 is None:
            return np.full((dt.size, 3), np.nan)
        phi = dt[:, None] ** np.arange(self.degree + 1)[None, :]
        var = np.einsum("nj,ajk,nk->na", phi, self.covariance_nT2, phi)
        return np.asarray(np.sqrt(np.clip(var, 0.0, None)), dtype=np.float64)

    def evaluate(self, t_unix: ArrayLike) -> NDArray[np.float64]:
        """Delta(t) as an (N, 3) array (Horner's rule)."""
        dt = np.asarray(t_unix, dtype=np.float64) - self.t0_unix
        c = self.coefficients_nT
        out = np.broadcast_to(c[:, -1], (*dt.shape, 3)).copy()
        for j in range(self.degree - 1, -1, -1):
            out = out * dt[..., None] + c[:, j]
        return out

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {
            "degree": int(self.degree),
            "coefficients_nT": [[float(x) for x in row] for row in self.coefficients_nT],
            "t0": unix_to_iso(self.t0_unix),
            "t0_unix": float(self.t0_unix),
            "time_unit": "s",
        }
        if self.covariance_nT2 is not None:
            d["sigma_coefficients_nT"] = [
                [float(np.sqrt(max(v, 0.0))) for v in np.diag(c)] for c in self.covariance_nT2
            ]
            d["covariance_nT2"] = self.covariance_nT2.tolist()
        if self.degree_selection is not None:
            d["degree_selection"] = self.degree_selection
        return d

    @staticmethod
    def from_dict(d: dict[str, Any]) -> BiasPolynomial:
        from .timeutil import iso_to_unix

        t0 = float(d["t0_unix"]) if "t0_unix" in d else iso_to_unix(str(d["t0"]))
        coeffs = np.asarray(d["coefficients_nT"], dtype=np.float64).reshape(3, -1)
        cov = d.get("covariance_nT2")
        return BiasPolynomial(
            degree=int(d["degree"]),
            coefficients_nT=coeffs,
            t0_unix=t0,
            covariance_nT2=None if cov is None else np.asarray(cov, dtype=np.float64),
            degree_selection=d.get("degree_selection"),
        )

    @staticmethod
    def constant(bias_nT: ArrayLike, t0_unix: float) -> BiasPolynomial:
        b = np.asarray(bias_nT, dtype=np.float64).reshape(3, 1)
        return BiasPolynomial(degree=0, coefficients_nT=b, t0_unix=t0_unix)


@dataclass
class ModeBias:
    bias_nT: NDArray[np.float64]
    sigma_nT: NDArray[np.float64]
    valid_axes: NDArray[np.bool_]
    poly: BiasPolynomial | None = None

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {
            "bias_nT": _floats(self.bias_nT),
            "sigma_nT": _floats(self.sigma_nT),
            "valid_axes": [bool(x) for x in self.valid_axes],
        }
        if self.poly is not None:
            d["poly"] = self.poly.to_dict()
        return d


@dataclass
class EstimateResult:
    """One bias estimate, with the diagnostics docs/methods.md describes."""

    method: str
    bias_nT: NDArray[np.float64]
    sigma_nT: NDArray[np.float64]
    valid_axes: NDArray[np.bool_]
    valid_from_unix: float
    valid_to_unix: float
    samples_used: int
    samples_rejected: int
    windows: int
    config: dict[str, Any]
    geometric_residual_nT: NDArray[np.float64] | None = None
    per_mode: dict[str, ModeBias] | None = None
    poly: BiasPolynomial | None = None
    residual_rms_nT: float | None = None
    samples_total: int = 0
    diagnostics: dict[str, Any] = field(default_factory=dict)
    #: contract v2: {column: {coefficients, sigma, valid, reference}} (K in nT per unit)
    regressors: dict[str, Any] | None = None
    #: contract v2: {matrix, sigma, valid} of D
    scale: dict[str, Any] | None = None
    #: contract v2: {value, sigma, valid} (s)
    time_shift_s: dict[str, Any] | None = None
    #: contract v2: {rule: {samples_removed, applied}}
    selection: dict[str, Any] | None = None
    #: contract v2: [{from, to, source}] per stretch of samples, source ``telemetry``,
    #: ``oem:<id>``, ``tle:<id>`` or ``omm:<id>`` (calib_core.context)
    ephemeris_sources: list[dict[str, str]] = field(default_factory=list)

    @property
    def epoch_unix(self) -> float:
        return self.valid_to_unix

    def correction_nT(
        self, t_unix: ArrayLike, mode: ArrayLike | None = None
    ) -> NDArray[np.float64]:
        """Delta(t) (N, 3) to subtract from raw magnetometer samples; invalid axes give 0.

        With per-mode estimates and ``mode`` given, each sample uses its own mode's bias (modes
        without a valid estimate fall back to the common bias).
        """
        t = np.asarray(t_unix, dtype=np.float64)
        delta = self._common_delta(t)
        if self.per_mode and mode is not None:
            m = np.asarray(mode)
            for label, mb in self.per_mode.items():
                sel = m == label
                if not np.any(sel):
                    continue
                if mb.poly is not None:
                    d = mb.poly.evaluate(t[sel])
                else:
                    d = np.broadcast_to(mb.bias_nT, (int(sel.sum()), 3))
                use = np.asarray(mb.valid_axes, dtype=bool)
                delta[sel] = np.where(use, np.where(np.isfinite(d), d, 0.0), delta[sel])
        return delta

    def _common_delta(self, t: NDArray[np.float64]) -> NDArray[np.float64]:
        valid = np.asarray(self.valid_axes, dtype=bool)
        if self.poly is not None:
            d = self.poly.evaluate(t)
            return np.where(valid & np.isfinite(d), d, 0.0)
        # a constant: the row once, then filled (no per-sample isfinite and where)
        row = np.where(valid & np.isfinite(self.bias_nT), self.bias_nT, 0.0)
        return np.broadcast_to(row, (*t.shape, 3)).copy()

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict with every result field of docs/methods.md (plus a few extras)."""
        return {
            "method": self.method,
            "bias_nT": _floats(self.bias_nT),
            "sigma_nT": _floats(self.sigma_nT),
            "valid_axes": [bool(x) for x in self.valid_axes],
            "geometric_residual_nT": None
            if self.geometric_residual_nT is None
            else _floats(self.geometric_residual_nT),
            "per_mode": None
            if self.per_mode is None
            else {k: v.to_dict() for k, v in self.per_mode.items()},
            "epoch": unix_to_iso(self.valid_to_unix),
            "valid_from": unix_to_iso(self.valid_from_unix),
            "valid_to": unix_to_iso(self.valid_to_unix),
            "poly": None if self.poly is None else self.poly.to_dict(),
            "samples_used": int(self.samples_used),
            "samples_rejected": int(self.samples_rejected),
            "samples_total": int(self.samples_total),
            "windows": int(self.windows),
            "residual_rms_nT": None
            if self.residual_rms_nT is None
            else float(self.residual_rms_nT),
            "config": self.config,
            "regressors": self.regressors,
            "scale": self.scale,
            "time_shift_s": self.time_shift_s,
            "selection": self.selection,
            "ephemeris_sources": list(self.ephemeris_sources),
            "diagnostics": self.diagnostics,
        }

    @staticmethod
    def from_dict(d: dict[str, Any]) -> EstimateResult:
        """Rebuild from :meth:`to_dict` output (as stored by the service)."""
        from .timeutil import iso_to_unix

        def arr(x: Any) -> NDArray[np.float64]:
            return np.array([np.nan if v is None else v for v in x], dtype=np.float64)

        per_mode = None
        if d.get("per_mode"):
            per_mode = {
                k: ModeBias(
                    bias_nT=arr(v["bias_nT"]),
                    sigma_nT=arr(v["sigma_nT"]),
                    valid_axes=np.asarray(v["valid_axes"], dtype=bool),
                    poly=BiasPolynomial.from_dict(v["poly"]) if v.get("poly") else None,
                )
                for k, v in d["per_mode"].items()
            }
        gr = d.get("geometric_residual_nT")
        return EstimateResult(
            method=str(d["method"]),
            bias_nT=arr(d["bias_nT"]),
            sigma_nT=arr(d["sigma_nT"]),
            valid_axes=np.asarray(d["valid_axes"], dtype=bool),
            valid_from_unix=iso_to_unix(d["valid_from"]),
            valid_to_unix=iso_to_unix(d["valid_to"]),
            samples_used=int(d.get("samples_used", 0)),
            samples_rejected=int(d.get("samples_rejected", 0)),
            windows=int(d.get("windows", 0)),
            config=dict(d.get("config") or {}),
            geometric_residual_nT=None if gr is None else arr(gr),
            per_mode=per_mode,
            poly=BiasPolynomial.from_dict(d["poly"]) if d.get("poly") else None,
            residual_rms_nT=d.get("residual_rms_nT"),
            samples_total=int(d.get("samples_total", 0)),
            diagnostics=dict(d.get("diagnostics") or {}),
            regressors=d.get("regressors"),
            scale=d.get("scale"),
            time_shift_s=d.get("time_shift_s"),
            selection=d.get("selection"),
            ephemeris_sources=list(d.get("ephemeris_sources") or []),
        )


def _floats(a: ArrayLike) -> list[float | None]:
    """Floats for JSON; a non-finite entry (no information at all) becomes null."""
    return [float(x) if np.isfinite(x) else None for x in np.asarray(a, dtype=np.float64)]
