"""The applied vector calibration: which determined terms of an estimate correct raw samples.

    corrected = (I + D)^-1 · (raw − Δ(t) − K · (h − h_ref))      (magnetometer frame, nT)

``estimation.correction`` chooses the terms: ``bias`` applies Δ(t) only, ``bias+regressors``
also K · (h − h_ref) (the ``regressors`` result field), ``full`` also the scale matrix D (the
``scale`` result field). Only determined parts are applied: a K coefficient or a term of D
whose ``valid`` is false is taken as zero, and an estimate without regressors or scale applies
what it has. :func:`applied_terms` says, per estimate, what is applied and what is not (and why);
:func:`calibrate` does it on samples, vectorised.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .config import CORRECTIONS
from .result import EstimateResult
from .telemetry import Telemetry

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class AppliedTerms:
    """What one estimate applies at one correction level."""

    level: str
    #: regressor columns whose K is applied (some valid coefficient), in the estimate's order
    regressors: tuple[str, ...] = ()
    #: (3, m) K in nT per unit, invalid coefficients zero; m = len(regressors)
    k_nT: FloatArray = field(default_factory=lambda: np.zeros((3, 0)))
    #: (m,) h_ref of each applied regressor
    h_ref: FloatArray = field(default_factory=lambda: np.zeros(0))
    #: (3, 3) (I + D)^-1 with the determined terms of D, or None when no D is applied
    scale_inverse: FloatArray | None = None
    #: term -> why it is not applied (requested by the level but undetermined or absent)
    not_applied: dict[str, str] = field(default_factory=dict)

    @property
    def terms(self) -> list[str]:
        """``bias`` (Δ(t)), ``regressors:<column>`` per applied column, ``scale``."""
        out = ["bias", *(f"regressors:{n}" for n in self.regressors)]
        return out + (["scale"] if self.scale_inverse is not None else [])

    def bias_only(self) -> AppliedTerms:
        return AppliedTerms(level="bias", not_applied=dict(self.not_applied))

    def describe(self) -> dict[str, Any]:
        return {"level": self.level, "terms": self.terms, "not_applied": dict(self.not_applied)}


def applied_terms(result: EstimateResult, level: str) -> AppliedTerms:
    """The terms of ``result`` applied at correction ``level`` (module docstring)."""
    if level not in CORRECTIONS:
        raise ValueError(f"correction must be one of {list(CORRECTIONS)}, not {level!r}")
    not_applied: dict[str, str] = {}
    names: list[str] = []
    ks: list[FloatArray] = []
    refs: list[float] = []
    if level in ("bias+regressors", "full"):
        regs = result.regressors or {}
        if not regs:
            not_applied["regressors"] = "the estimate has no regressors"
        for name, entry in regs.items():
            valid = np.asarray(entry.get("valid", [False] * 3), dtype=bool)
            if not valid.any():
                not_applied[f"regressors:{name}"] = "no coefficient determined (valid false)"
                continue
            coef = np.asarray(entry["coefficients"], dtype=np.float64)
            names.append(str(name))
            ks.append(np.where(valid, coef, 0.0))
            refs.append(float(entry["reference"]))
            if not valid.all():
                axes = ",".join(a for a, v in zip("xyz", valid, strict=True) if not v)
                not_applied[f"regressors:{name}"] = f"axes {axes} undetermined (valid false)"
    scale_inverse = None
    if level == "full":
        scale_inverse, why = _scale_inverse(result.scale)
        if why:
            not_applied["scale"] = why
    k = np.stack(ks, axis=1) if ks else np.zeros((3, 0))
    return AppliedTerms(
        level=level,
        regressors=tuple(names),
        k_nT=k,
        h_ref=np.asarray(refs, dtype=np.float64),
        scale_inverse=scale_inverse,
        not_applied=not_applied,
    )


def _scale_inverse(scale: Mapping[str, Any] | None) -> tuple[FloatArray | None, str]:
    """(I + D)^-1 from the determined terms of D, or None and why not."""
    if not scale:
        return None, "the estimate has no scale matrix D (full: false)"
    valid = np.asarray(scale["valid"], dtype=bool)
    if not valid.any():
        return None, "no term of D determined (valid false)"
    d = np.where(valid, np.asarray(scale["matrix"], dtype=np.float64), 0.0)
    why = "" if valid.all() else f"{int((~valid).sum())} of 9 terms of D undetermined, taken as 0"
    return np.asarray(np.linalg.inv(np.eye(3) + d), dtype=np.float64), why


def regressor_columns(tm: Telemetry) -> dict[str, FloatArray]:
    """The regressor columns a pass has: ``temperature`` (degC) and its ``hk_*`` columns."""
    out = dict(tm.hk)
    if tm.temperature_C is not None:
        out["temperature"] = tm.temperature_C
    return out


def regressor_part_nT(terms: AppliedTerms, columns: Mapping[str, FloatArray]) -> FloatArray:
    """K · (h − h_ref) (N, 3) at the samples of ``columns``; KeyError names a missing column."""
    if not terms.regressors:
        n = len(next(iter(columns.values()))) if columns else 0
        return np.zeros((n, 3))
    h = np.stack([np.asarray(columns[n], dtype=np.float64) for n in terms.regressors], axis=1)
    return np.asarray((h - terms.h_ref[None, :]) @ terms.k_nT.T, dtype=np.float64)


def calibrate(
    raw_nT: FloatArray,
    delta_nT: FloatArray,
    terms: AppliedTerms,
    columns: Mapping[str, FloatArray],
) -> FloatArray:
    """(I + D)^-1 · (raw − Δ − K · (h − h_ref)) for (N, 3) samples with their Δ(t)."""
    out = raw_nT - delta_nT
    if terms.regressors:
        out = out - regressor_part_nT(terms, columns)
    if terms.scale_inverse is not None:
        out = out @ terms.scale_inverse.T
    return np.asarray(out, dtype=np.float64)
