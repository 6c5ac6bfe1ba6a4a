"""Housekeeping regressors of ``orbit_geometry``: b(t) = Delta(t) + K (h(t) - h_ref).

Each window row averages h exactly as it averages the field (the window mean of h minus the
harmonic part of h that the window subtracts, :mod:`calib_core._orbit_harmonics`), so what is
left to determine K is the orbit-to-orbit variation of h: an orbital cycle of h cancels (its
term goes with the field's harmonics and leaves the bias alone), a variation of the orbit mean
over days determines K where the drift polynomial does not absorb it. h_ref is the mean of the
window values (weighted by samples); a regressor whose window values vary by less than
``regressor_min_std`` gets a zero column and is reported invalid, never fitted to noise.
K in nT per unit, magnetometer frame (docs/methods.md, "The full sensor model").
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ._arrays import BoolArray, FloatArray
from ._model_terms import MODEL_ERROR_FRACTION
from ._orbit_windows import Rows, Window
from .context import Context


@dataclass(frozen=True)
class WindowRegressors:
    names: tuple[str, ...]
    h_ref: FloatArray  # (m,) its unit
    h_std: FloatArray  # (m,) std of the window values
    h_dev_max: FloatArray  # (m,) largest |h - h_ref| of the samples in the windows
    fitted: BoolArray  # (m,)
    u: FloatArray  # (rows, m) normalised (window value - h_ref) / std, 0 where not fitted


def window_regressors(ctx: Context, windows: list[Window], rows: Rows) -> WindowRegressors | None:
    """The regressor values of each row (None without ``estimation.regressors``)."""
    names = tuple(ctx.config.regressors)
    if not names or not len(rows):
        return None
    h_all = ctx.regressor_values
    m = len(names)
    values = np.zeros((len(windows), 3, m))
    fits = {id(w.harmonic): w.harmonic for w in windows if w.harmonic is not None}
    parts = {
        key: [fit.parts([np.repeat(h_all[fit.index, r][:, None], 3, axis=1)])[0] for r in range(m)]
        for key, fit in fits.items()
    }
    for i, w in enumerate(windows):
        mean = np.nanmean(h_all[w.sample_index], axis=0) if w.sample_index.size else np.zeros(m)
        values[i] = mean[None, :]
        pos = w.grid_position
        if w.harmonic is not None and pos is not None and pos.size:
            for r in range(m):
                values[i, :, r] -= parts[id(w.harmonic)][r][pos].mean(axis=0)
    h = values[rows.window, rows.comp]  # (rows, m)
    n = np.array([windows[int(i)].samples for i in rows.window], dtype=np.float64)
    h_ref = np.sum(n[:, None] * h, axis=0) / np.sum(n)
    dev = h - h_ref
    h_std = np.sqrt(np.sum(n[:, None] * dev**2, axis=0) / np.sum(n))
    min_std = np.array([ctx.config.min_std_for(x) for x in names])
    fitted = np.asarray(h_std >= np.maximum(min_std, 1e-12), dtype=bool)
    u = np.where(fitted, dev / np.where(fitted, h_std, 1.0), 0.0)
    # the term is applied per sample: its validity is judged over the samples' range of h
    used = np.zeros(h_all.shape[0], dtype=bool)  # a mask: np.unique of the indices is slow
    for i in set(rows.window.tolist()):
        used[windows[int(i)].sample_index] = True
    dev_max = np.nanmax(np.abs(h_all[used] - h_ref), axis=0) if used.any() else np.zeros(m)
    return WindowRegressors(names, h_ref, h_std, dev_max, fitted, u)


def regressors_report(
    ctx: Context,
    terms: WindowRegressors,
    k_body: FloatArray,
    cov_body: FloatArray,
    usable: bool,
) -> dict[str, Any]:
    """``regressors`` {column: coefficients, sigma, valid, reference, ...} from the solve's
    normalised K (m, 3) in the body frame and its (3 m, 3 m) covariance, as the companions
    report it (sigma statistical (+) the model-error floor 0.5 model_error_nT / std)."""
    M = ctx.mount  # v_mag = M.T v_body
    cfg = ctx.config
    out: dict[str, Any] = {}
    for r, name in enumerate(terms.names):
        s = float(terms.h_std[r]) if terms.fitted[r] else 1.0
        sl = slice(3 * r, 3 * r + 3)
        k = M.T @ k_body[r] / s
        cov = M.T @ cov_body[sl, sl] @ M
        floor2 = (MODEL_ERROR_FRACTION * cfg.model_error_nT) ** 2
        sig = np.sqrt(np.clip(np.diag(cov), 0.0, None) + floor2) / s
        valid = (
            np.full(3, bool(terms.fitted[r]) and usable)
            & (sig * s < 0.5 * cfg.bias_prior_nT)
            & (sig * terms.h_dev_max[r] <= cfg.max_sigma_nT)
        )
        entry: dict[str, Any] = {
            "coefficients": [float(v) for v in k],
            "sigma": [float(v) for v in sig],
            "valid": [bool(v) for v in valid],
            "reference": float(terms.h_ref[r]),
            "std": float(terms.h_std[r]),
            "unit": "nT per unit of the column (temperature: degC)",
        }
        if not terms.fitted[r]:
            entry["coefficients"] = [0.0, 0.0, 0.0]
            entry["reason"] = (
                f"too little variation after orbit averaging: std of the window means "
                f"{terms.h_std[r]:.3g} below regressor_min_std {cfg.min_std_for(name):.3g} "
                "(an orbital cycle cancels in whole-orbit windows); not fitted"
            )
        elif not bool(valid.all()):
            entry["reason"] = (
                "not determined to max_sigma_nT by the orbit-to-orbit variation of the "
                "regressor (confounded with the drift polynomial or the window scatter)"
            )
        out[name] = entry
    return out


def undetermined_report(ctx: Context, reason: str) -> dict[str, Any]:
    """Every configured regressor reported invalid (no window, or no row kept to fit K on);
    the reference is the mean of h over the usable samples."""
    h = ctx.regressor_values[ctx.usable_without_torquer]
    prior = float(ctx.config.bias_prior_nT)
    out: dict[str, Any] = {}
    for r, name in enumerate(ctx.config.regressors):
        col = h[:, r] if h.size else np.zeros(0)
        ok = col[np.isfinite(col)]
        out[name] = {
            "coefficients": [0.0, 0.0, 0.0],
            "sigma": [prior, prior, prior],
            "valid": [False, False, False],
            "reference": float(np.mean(ok)) if ok.size else 0.0,
            "std": float(np.std(ok)) if ok.size else 0.0,
            "unit": "nT per unit of the column (temperature: degC)",
            "reason": reason,
        }
    return out
