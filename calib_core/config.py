"""Estimator configuration: the one schema of the numerical part of a spacecraft's ``config``.

Pydantic models (frozen; unknown keys are errors) with the fields, defaults and checks of the
configuration reference (docs/configuration.md, "Spacecraft configuration"). The service's
spacecraft configuration (``app/spacecraft_config.py``) extends :class:`SpacecraftSettings`
and :class:`EstimationSettings` with its scheduling keys and validates API input through
them; :func:`EstimationConfig.from_dict` builds the flat configuration the estimators use.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Annotated, Any, Literal

import numpy as np
from numpy.typing import NDArray
from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    ValidatorFunctionWrapHandler,
    field_validator,
)
from pydantic_core import PydanticCustomError

METHODS: tuple[str, ...] = ("orbit_geometry", "twostep", "attitude_ls")
GAIN_PRESETS: dict[str, dict[str, tuple[bool, bool, bool]]] = {
    # every component of both frames; rows kept or dropped by their geometric residual
    "physics": {"earth": (True, True, True), "sun": (True, True, True)},
    # claim 2 of KR 10-0666160: x, y bias from EP data, z from SP data
    "patent-claims": {"earth": (True, True, False), "sun": (False, False, True)},
    # the patent description's gain matrices: D_e = diag(0,0,1), D_s = diag(1,1,0)
    "patent-description": {"earth": (False, False, True), "sun": (True, True, False)},
}
REFERENCE_MEANS: tuple[str, ...] = ("zero", "igrf")
#: external-field term co-estimated by twostep and attitude_ls: none, or a uniform
#: ring-current field q along the geomagnetic dipole axis (one scalar q per estimate, nT)
EXTERNAL_FIELDS: tuple[str, ...] = ("none", "ring_current")

#: ``poly_degree`` values: a degree, or ``"auto"`` (chosen by a significance test; docs/methods.md)
PolyDegree = Literal["auto"] | int
#: highest degree ``"auto"`` considers, and of ``estimation.poly_degree``
AUTO_MAX_DEGREE = 3


def _degree_validator(highest: int) -> Any:
    """A ``poly_degree`` check whose error names the field itself (not a union member)."""

    def check(v: Any) -> Any:
        if v is None or v == "auto":
            return v
        if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= highest:
            raise PydanticCustomError(
                "poly_degree",
                "poly_degree must be an integer 0-{highest} or 'auto', got {got}",
                {"highest": highest, "got": repr(v)},
            )
        return v

    return BeforeValidator(check)


_Degree3 = Annotated[Literal["auto"] | int, _degree_validator(AUTO_MAX_DEGREE)]
_Degree5 = Annotated[Literal["auto"] | int, _degree_validator(5)]
#: correction levels of ``estimation.correction`` (docs/configuration.md)
CORRECTIONS: tuple[str, ...] = ("bias", "bias+regressors", "full")
#: default minimum standard deviation (in the column's unit) of a regressor over the data before
#: its coefficients are fitted; below it the regressor is reported invalid, not fitted to noise
DEFAULT_REGRESSOR_MIN_STD: dict[str, float] = {"temperature": 0.5}
HK_DEFAULT_MIN_STD = 1e-3

IDENTITY_MOUNT: list[list[float]] = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
GainVector = list[int]


def mount_matrix(value: Any) -> NDArray[np.float64]:
    """Validate a magnetometer-to-body rotation (v_body = mount @ v_mag)."""
    m = np.asarray(value, dtype=np.float64)
    if m.shape != (3, 3) or not np.all(np.isfinite(m)):
        raise ValueError("mount must be a 3x3 matrix of finite numbers")
    if not np.allclose(m @ m.T, np.eye(3), atol=1e-6) or np.linalg.det(m) < 0:
        raise ValueError("mount must be a proper rotation (orthonormal, determinant +1, 1e-6)")
    return m


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class OrbitGeometryConfig(_Section):
    gains: (
        Literal["physics", "patent-claims", "patent-description"]
        | dict[Literal["earth", "sun"], GainVector]
    ) = "physics"
    reference_mean: Literal["zero", "igrf"] = "zero"
    #: None: ``estimation.poly_degree`` applies
    poly_degree: _Degree5 | None = None
    max_geometric_residual_nT: float = Field(50.0, gt=0)
    max_gap_s: float = Field(120.0, gt=0, description="a gap longer than this splits a stretch (s)")

    @field_validator("gains")
    @classmethod
    def _gains01(cls, v: Any) -> Any:
        if isinstance(v, dict):
            for mode, g in v.items():
                if len(g) != 3 or any(x not in (0, 1) for x in g):
                    raise ValueError(f"gains.{mode} must be three 0/1 values")
        return v

    @property
    def gain_table(self) -> dict[str, tuple[bool, bool, bool]]:
        """Per mode, which components of its transformation frame give rows."""
        if isinstance(self.gains, str):
            return dict(GAIN_PRESETS[self.gains])
        out = {str(m): (bool(g[0]), bool(g[1]), bool(g[2])) for m, g in self.gains.items()}
        for mode in ("earth", "sun"):
            out.setdefault(mode, (False, False, False))
        return out


class CompanionConfig(_Section):
    """Settings shared by the companion estimators ``twostep`` and ``attitude_ls``."""

    #: also estimate the symmetric scale/non-orthogonality matrix D
    full: bool = False
    #: decimate to at most this sample rate before estimating (Hz); the field varies slowly
    max_rate_Hz: float = Field(0.2, gt=0)
    #: degree of the bias polynomial Delta(t); None: ``estimation.poly_degree`` applies
    poly_degree: _Degree3 | None = None
    #: residuals beyond this many robust sigmas get weight 0
    clip_sigma: float = Field(4.0, gt=1)
    external_field: Literal["none", "ring_current"] = Field(
        "ring_current",
        description="co-estimate a uniform ring-current field along the dipole axis",
    )

    @field_validator("external_field", mode="wrap")
    @classmethod
    def _external_field(cls, v: Any, handler: ValidatorFunctionWrapHandler) -> Any:
        if v not in EXTERNAL_FIELDS:
            raise PydanticCustomError(
                "literal_error",
                "external_field must be one of {expected}, got {got}",
                {"expected": list(EXTERNAL_FIELDS), "got": repr(v)},
            )
        return handler(v)


class TwostepConfig(CompanionConfig):
    """``twostep``: attitude-independent bias (and D) from field magnitudes."""


class AttitudeLsConfig(CompanionConfig):
    """``attitude_ls``: bias (and D) by least squares with the measured attitude."""

    #: co-estimate a constant time-tag offset dt (s) of the magnetometer against the attitude
    #: and ephemeris: the sample tagged t was measured at t + dt
    time_shift: bool = False


class SelectionConfig(_Section):
    """``estimation.selection``: quiet-time thresholds; null turns a rule off
    (calib_core.selection, docs/methods.md "Quiet-time selection")."""

    #: keep samples with Kp <= kp_max (Kp in 0-9, thirds as decimals: 2o = 2.0, 2+ = 2.333)
    kp_max: float | None = Field(None, ge=0, le=9)
    #: keep samples with |Dst| <= this (nT)
    dst_abs_max_nT: float | None = Field(None, gt=0)
    #: keep samples with |dDst/dt| <= this (nT/h; hour minus previous hour)
    ddst_dt_max_nT_per_h: float | None = Field(None, gt=0)
    #: drop samples whose |dipole latitude| exceeds this (deg)
    exclude_abs_mlat_above_deg: float | None = Field(None, gt=0, le=90)

    @property
    def active(self) -> bool:
        """Whether any rule is configured."""
        return any(v is not None for v in self.model_dump().values())


class EstimationSettings(_Section):
    """The numerical keys of the ``estimation`` object."""

    method: Literal["orbit_geometry", "twostep", "attitude_ls", "all"] = "orbit_geometry"
    per_mode: bool = False
    orbit_geometry: OrbitGeometryConfig = Field(default_factory=OrbitGeometryConfig)
    twostep: TwostepConfig = Field(default_factory=TwostepConfig)
    attitude_ls: AttitudeLsConfig = Field(default_factory=AttitudeLsConfig)
    max_sigma_nT: float = Field(200.0, gt=0)
    #: degree (0-3) of the bias polynomial Delta(t) of every method, or "auto"; a method's own
    #: ``poly_degree`` overrides it
    poly_degree: _Degree3 = 0
    #: telemetry columns (``temperature``, ``hk_*``) whose coefficients K are estimated
    regressors: list[str] = Field(default_factory=list)
    #: minimum std of a regressor over the data (its unit) before it is fitted
    regressor_min_std: dict[str, float] = Field(default_factory=dict)
    #: quiet-time selection by geomagnetic indices and dipole latitude (rules off by default)
    selection: SelectionConfig = Field(default_factory=SelectionConfig)
    #: magnetorquer-flagged samples: excluded, or kept when torquer currents are regressors
    mtq: Literal["exclude", "regress"] = "exclude"
    #: which determined terms corrected data apply; None: bias+regressors with regressors
    correction: Literal["bias", "bias+regressors", "full"] | None = None
    #: a-priori 1-sigma bound on each bias component (nT); it regularises directions the data do
    #: not determine, which then come out with sigma ~ this value and are reported invalid
    bias_prior_nT: float = Field(
        1.0e4, gt=0, description="a-priori 1-sigma bound of each bias component (nT)"
    )
    #: 1-sigma error of the reference field in window/batch averages (IGRF-14 omissions and the
    #: unmodelled external field, quiet conditions), added in quadrature to the sigma of every
    #: estimate that uses the field model; it does not average down with more data
    model_error_nT: float = Field(
        10.0,
        ge=0,
        description="1-sigma reference-field error added to field-model-based sigmas (nT)",
    )

    @field_validator("regressors")
    @classmethod
    def _regressor_names(cls, v: list[str]) -> list[str]:
        for name in v:
            if name != "temperature" and not (name.startswith("hk_") and len(name) > 3):
                raise ValueError(f"regressor {name!r} must be 'temperature' or an hk_<name> column")
        if len(set(v)) != len(v):
            raise ValueError("regressors must not repeat a column")
        return v

    @field_validator("mtq")
    @classmethod
    def _mtq_needs_current(cls, v: str, info: Any) -> str:
        regs = info.data.get("regressors") or []
        if v == "regress" and not any(str(r).startswith("hk_mtq") for r in regs):
            raise ValueError("mtq 'regress' needs an hk_mtq* torquer-current column in regressors")
        return v

    def degree_for(self, method: str) -> PolyDegree:
        """The ``poly_degree`` of a method: its own when set, else ``estimation.poly_degree``."""
        own = getattr(self, method).poly_degree if method in METHODS else None
        return self.poly_degree if own is None else own

    def min_std_for(self, column: str) -> float:
        if column in self.regressor_min_std:
            return float(self.regressor_min_std[column])
        return DEFAULT_REGRESSOR_MIN_STD.get(column, HK_DEFAULT_MIN_STD)

    @property
    def correction_level(self) -> str:
        """``correction``, with its default: bias+regressors when regressors are configured."""
        if self.correction is not None:
            return self.correction
        return "bias+regressors" if self.regressors else "bias"


class SensorSettings(_Section):
    """The magnetometer's mounting and range."""

    mount: list[list[float]] = Field(
        default_factory=lambda: [list(r) for r in IDENTITY_MOUNT],
        description="magnetometer-to-body rotation, v_body = mount @ v_mag",
    )
    sensor_range_nT: float = Field(100_000.0, gt=0)

    @field_validator("mount")
    @classmethod
    def _mount(cls, v: list[list[float]]) -> list[list[float]]:
        mount_matrix(v)
        return v

    @property
    def mount_matrix(self) -> NDArray[np.float64]:
        return np.asarray(self.mount, dtype=np.float64)


class SpacecraftSettings(SensorSettings):
    """The numerical part of a spacecraft's ``config`` object (nested as in the API)."""

    estimation: EstimationSettings = Field(default_factory=EstimationSettings)


class EstimationConfig(SensorSettings, EstimationSettings):
    """What the estimators read: the ``estimation`` keys and the sensor's, in one flat object."""

    @staticmethod
    def from_dict(cfg: Mapping[str, Any] | None) -> EstimationConfig:
        """Build from a spacecraft ``config`` object; keys the estimators do not use (the
        service's scheduling keys, unknown ones) are ignored."""
        cfg = dict(cfg or {})
        est = dict(cfg.get("estimation") or {})
        data: dict[str, Any] = {}
        for key, field in EstimationSettings.model_fields.items():
            if key not in est:
                continue
            section = field.annotation if isinstance(field.annotation, type) else None
            if section is not None and issubclass(section, _Section):
                known = section.model_fields
                data[key] = {k: v for k, v in dict(est[key] or {}).items() if k in known}
            else:
                data[key] = est[key]
        if "mount" in cfg:
            data["mount"] = [[float(x) for x in row] for row in cfg["mount"]]
        if "sensor_range_nT" in cfg:
            data["sensor_range_nT"] = float(cfg["sensor_range_nT"])
        return EstimationConfig.model_validate(data)

    def to_dict(self) -> dict[str, Any]:
        """The configuration as JSON-ready data (echoed in every result)."""
        return self.model_dump(mode="json")

    def with_method(self, method: str) -> EstimationConfig:
        return EstimationConfig.model_validate({**self.model_dump(), "method": method})

    def with_degree(self, method: str, degree: int) -> EstimationConfig:
        """The same configuration with the method's ``poly_degree`` set to ``degree``."""
        data = self.model_dump()
        data[method] = {**data[method], "poly_degree": int(degree)}
        return EstimationConfig.model_validate(data)
