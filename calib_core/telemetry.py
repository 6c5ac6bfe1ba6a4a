"""In-memory telemetry container shared by the estimators, the simulator and the service.

Conventions (docs/methods.md, "Units, frames and conventions"):

- ``time_unix``: float64 Unix seconds, UTC, strictly increasing.
- ``b_nT``: (N, 3) field in the **magnetometer** frame, nT.
- ``mode``: (N,) attitude-mode labels (``"earth"``, ``"sun"`` or any other label).
- ``quat_wxyz``: optional (N, 4) attitude quaternion (w, x, y, z) of the rotation R that takes
  body components to ECI (TEME) components, ``v_eci = R @ v_body``.
- ``r_km`` / ``v_km_s``: optional (N, 3) ECI (TEME) position and velocity.
- ``mtq``: optional (N,) bool, magnetorquer active (sample kept but never used to estimate).
- ``temperature_C``: optional (N,) sensor temperature, degC.
- ``hk``: optional housekeeping columns ``hk_<name>`` -> (N,) float, units in the name
  (``hk_mtq_x_A``: ampere); regressors when configured.
- ``onboard_bias_nT``: optional (N, 3) bias already subtracted on board (columns ``ob_x, ob_y,
  ob_z``), magnetometer frame: the raw field is ``b_nT + onboard_bias_nT`` (:meth:`raw`), and
  the estimators always work on it, so an estimate is of the total bias.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, fields

import numpy as np
from numpy.typing import NDArray

from ._arrays import BoolArray, FloatArray

StrArray = NDArray[np.str_]

#: Column names of the pass format, in canonical order.
REQUIRED_COLUMNS: tuple[str, ...] = ("time", "bx", "by", "bz", "mode")
QUATERNION_COLUMNS: tuple[str, ...] = ("qw", "qx", "qy", "qz")
EPHEMERIS_COLUMNS: tuple[str, ...] = ("x", "y", "z", "vx", "vy", "vz")
OPTIONAL_SCALAR_COLUMNS: tuple[str, ...] = ("mtq", "temperature")
#: prefix of the housekeeping columns (any number of them)
HK_PREFIX = "hk_"
ONBOARD_COLUMNS: tuple[str, ...] = ("ob_x", "ob_y", "ob_z")
ALL_COLUMNS: tuple[str, ...] = (
    REQUIRED_COLUMNS
    + QUATERNION_COLUMNS
    + EPHEMERIS_COLUMNS
    + OPTIONAL_SCALAR_COLUMNS
    + ONBOARD_COLUMNS
)


@dataclass
class Telemetry:
    """Columnar magnetometer samples of one or more passes (see module docstring)."""

    time_unix: FloatArray
    b_nT: FloatArray
    mode: StrArray
    quat_wxyz: FloatArray | None = None
    r_km: FloatArray | None = None
    v_km_s: FloatArray | None = None
    mtq: BoolArray | None = None
    temperature_C: FloatArray | None = None
    hk: dict[str, FloatArray] = field(default_factory=dict)
    onboard_bias_nT: FloatArray | None = None
    extra: dict[str, object] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.time_unix = np.ascontiguousarray(self.time_unix, dtype=np.float64)
        self.b_nT = np.ascontiguousarray(self.b_nT, dtype=np.float64)
        self.mode = np.asarray(self.mode, dtype=np.str_)
        n = self.time_unix.shape[0]
        if self.time_unix.ndim != 1:
            raise ValueError("time_unix must be 1-D")
        if self.b_nT.shape != (n, 3):
            raise ValueError(f"b_nT must have shape ({n}, 3), got {self.b_nT.shape}")
        if self.mode.shape != (n,):
            raise ValueError(f"mode must have shape ({n},), got {self.mode.shape}")
        if self.quat_wxyz is not None:
            self.quat_wxyz = np.ascontiguousarray(self.quat_wxyz, dtype=np.float64)
            if self.quat_wxyz.shape != (n, 4):
                raise ValueError(f"quat_wxyz must have shape ({n}, 4)")
        if (self.r_km is None) != (self.v_km_s is None):
            raise ValueError("give both r_km and v_km_s, or neither")
        if self.r_km is not None and self.v_km_s is not None:
            self.r_km = np.ascontiguousarray(self.r_km, dtype=np.float64)
            self.v_km_s = np.ascontiguousarray(self.v_km_s, dtype=np.float64)
            if self.r_km.shape != (n, 3) or self.v_km_s.shape != (n, 3):
                raise ValueError(f"r_km and v_km_s must have shape ({n}, 3)")
        if self.mtq is not None:
            self.mtq = np.asarray(self.mtq, dtype=np.bool_)
            if self.mtq.shape != (n,):
                raise ValueError(f"mtq must have shape ({n},)")
        if self.temperature_C is not None:
            self.temperature_C = np.ascontiguousarray(self.temperature_C, dtype=np.float64)
            if self.temperature_C.shape != (n,):
                raise ValueError(f"temperature_C must have shape ({n},)")
        hk: dict[str, FloatArray] = {}
        for name, col in self.hk.items():
            if not name.startswith(HK_PREFIX) or len(name) <= len(HK_PREFIX):
                raise ValueError(f"housekeeping column {name!r} must be named hk_<name>")
            hk[name] = np.ascontiguousarray(col, dtype=np.float64)
            if hk[name].shape != (n,):
                raise ValueError(f"{name} must have shape ({n},)")
        self.hk = hk
        if self.onboard_bias_nT is not None:
            self.onboard_bias_nT = np.ascontiguousarray(self.onboard_bias_nT, dtype=np.float64)
            if self.onboard_bias_nT.shape != (n, 3):
                raise ValueError(f"onboard_bias_nT must have shape ({n}, 3)")

    def __len__(self) -> int:
        return int(self.time_unix.shape[0])

    @property
    def has_quaternions(self) -> bool:
        return self.quat_wxyz is not None

    @property
    def has_ephemeris(self) -> bool:
        return self.r_km is not None

    def raw(self) -> Telemetry:
        """The raw field ``b_nT + onboard_bias_nT`` (self when nothing was subtracted on board);
        the result has no ``onboard_bias_nT``."""
        if self.onboard_bias_nT is None:
            return self
        out = self.select(slice(None))
        out.b_nT = self.b_nT + self.onboard_bias_nT
        out.onboard_bias_nT = None
        return out

    @property
    def modes_present(self) -> list[str]:
        """The distinct mode labels, sorted (found from the label runs: modes change
        rarely, so this reads each label once per run rather than sorting every sample)."""
        m = self.mode
        if m.shape[0] == 0:
            return []
        starts = np.flatnonzero(np.concatenate([[True], m[1:] != m[:-1]]))
        return sorted({str(v) for v in np.unique(m[starts])})

    def select(self, index: NDArray[np.bool_] | NDArray[np.intp] | slice) -> Telemetry:
        """A new Telemetry with the samples selected by a mask, an index array or a slice."""

        def pick(a: NDArray[np.generic] | None) -> NDArray[np.generic] | None:
            return None if a is None else a[index]

        return Telemetry(
            time_unix=self.time_unix[index],
            b_nT=self.b_nT[index],
            mode=self.mode[index],
            quat_wxyz=pick(self.quat_wxyz),  # type: ignore[arg-type]
            r_km=pick(self.r_km),  # type: ignore[arg-type]
            v_km_s=pick(self.v_km_s),  # type: ignore[arg-type]
            mtq=pick(self.mtq),  # type: ignore[arg-type]
            temperature_C=pick(self.temperature_C),  # type: ignore[arg-type]
            hk={k: v[index] for k, v in self.hk.items()},
            extra=dict(self.extra),
            onboard_bias_nT=pick(self.onboard_bias_nT),  # type: ignore[arg-type]
        )

    @staticmethod
    def concatenate(parts: Sequence[Telemetry]) -> Telemetry:
        """Concatenate passes in time order. Optional columns survive only if every part has them.

        Raises ValueError if the result's times are not strictly increasing (overlapping passes).
        """
        if not parts:
            raise ValueError("no telemetry to concatenate")
        ordered = sorted(parts, key=lambda p: float(p.time_unix[0]) if len(p) else np.inf)
        ordered = [p for p in ordered if len(p)]
        if not ordered:
            return parts[0]

        def cat(name: str) -> NDArray[np.generic] | None:
            arrays = [getattr(p, name) for p in ordered]
            if any(a is None for a in arrays):
                return None
            return np.concatenate(arrays)

        out = Telemetry(
            time_unix=np.concatenate([p.time_unix for p in ordered]),
            b_nT=np.concatenate([p.b_nT for p in ordered]),
            mode=np.concatenate([p.mode.astype(object) for p in ordered]).astype(np.str_),
            quat_wxyz=cat("quat_wxyz"),  # type: ignore[arg-type]
            r_km=cat("r_km"),  # type: ignore[arg-type]
            v_km_s=cat("v_km_s"),  # type: ignore[arg-type]
            mtq=cat("mtq"),  # type: ignore[arg-type]
            temperature_C=cat("temperature_C"),  # type: ignore[arg-type]
            hk=_common_hk(ordered),
            onboard_bias_nT=cat("onboard_bias_nT"),  # type: ignore[arg-type]
        )
        partial = _partial_columns(ordered)
        if partial:
            out.extra["partial_columns"] = partial
        if len(out) > 1 and not bool(np.all(np.diff(out.time_unix) > 0)):
            raise ValueError("passes overlap in time: times are not strictly increasing")
        return out

    def equals(self, other: Telemetry) -> bool:
        """Bit-for-bit equality of every column (NaN-safe, dtype-sensitive)."""
        if sorted(self.hk) != sorted(other.hk):
            return False
        if any(self.hk[k].tobytes() != other.hk[k].tobytes() for k in self.hk):
            return False
        for f in fields(self):
            if f.name in ("extra", "hk"):
                continue
            a, b = getattr(self, f.name), getattr(other, f.name)
            if (a is None) != (b is None):
                return False
            if a is None:
                continue
            if a.dtype != b.dtype or a.shape != b.shape:
                return False
            if a.dtype.kind == "U":
                if not np.array_equal(a, b):
                    return False
            elif a.tobytes() != b.tobytes():
                return False
        return True


def _common_hk(parts: Sequence[Telemetry]) -> dict[str, FloatArray]:
    """Housekeeping columns every part has, concatenated."""
    names = set(parts[0].hk).intersection(*(set(p.hk) for p in parts[1:]))
    return {k: np.concatenate([p.hk[k] for p in parts]) for k in sorted(names)}


def _partial_columns(parts: Sequence[Telemetry]) -> dict[str, int]:
    """Optional columns (temperature, hk_*) some parts have and others lack: name -> number of
    parts without it (such a column is dropped from the concatenation)."""
    out: dict[str, int] = {}
    temp = sum(p.temperature_C is None for p in parts)
    if 0 < temp < len(parts):
        out["temperature"] = temp
    for name in sorted(set().union(*(set(p.hk) for p in parts))):
        missing = sum(name not in p.hk for p in parts)
        if missing:
            out[name] = missing
    return out
