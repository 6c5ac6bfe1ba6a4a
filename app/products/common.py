"""What every product says about itself: the spacecraft, the span, the estimates applied."""

from __future__ import annotations

import datetime as dt
import os
import tempfile
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from sqlalchemy.orm import Session, sessionmaker

from app.services.corrected import CorrectionPlan, iter_onboard_chunks
from calib_core import unix_to_iso

#: samples per chunk read from the store and written to a product (bounded memory)
PRODUCT_CHUNK_SAMPLES = 65_536

#: (time, raw = b + ob, corrected, mode, on-board bias ob) of one block of samples
Chunk = tuple[
    NDArray[np.float64],
    NDArray[np.float64],
    NDArray[np.float64],
    NDArray[np.str_],
    NDArray[np.float64],
]
#: with ``bias``: (name prefix, description) of the per-sample bias vectors, as the CSV's
#: ``bias_*``, ``ob_*`` and ``residual_*`` columns (docs/formats.md)
BIAS_QUANTITIES: tuple[tuple[str, str], ...] = (
    ("bias", "total bias applied (raw - corrected)"),
    ("ob", "bias already subtracted on board"),
    ("residual", "residual bias still to remove (bias - ob)"),
)


@dataclass
class ProductMeta:
    spacecraft_id: int
    spacecraft_name: str
    norad_id: int
    sensor_range_nT: float
    from_unix: float
    to_unix: float
    #: per applied estimate: id, method, epoch, valid_from, valid_to, valid_axes
    estimates: list[dict[str, Any]] = field(default_factory=list)
    uncorrected: list[dict[str, Any]] = field(default_factory=list)
    #: ``estimation.correction``, and the passes lacking a regressor column (bias only there)
    correction: str = "bias"
    regressors_missing: list[dict[str, Any]] = field(default_factory=list)
    generated: str = field(
        default_factory=lambda: dt.datetime.now(dt.UTC).isoformat(timespec="seconds")
    )

    @property
    def estimate_ids(self) -> list[int]:
        return [int(e["id"]) for e in self.estimates]

    @property
    def methods(self) -> list[str]:
        return sorted({str(e["method"]) for e in self.estimates})


def product_meta(
    plan: CorrectionPlan, *, name: str, norad_id: int, sensor_range_nT: float
) -> ProductMeta:
    """The plan's applied estimates with their method and validity."""
    rank_of = {eid: r for r, eid in plan.estimate_ids.items()}
    terms = {a["estimate_id"]: a for a in plan.applied_terms}
    estimates = []
    for eid in plan.applied_ids:
        res = plan.results[rank_of[eid]]
        estimates.append(
            {
                "id": eid,
                "method": res.method,
                "epoch": unix_to_iso(res.epoch_unix),
                "valid_from": unix_to_iso(res.valid_from_unix),
                "valid_to": unix_to_iso(res.valid_to_unix),
                "valid_axes": [bool(v) for v in res.valid_axes],
                "bias_nT": [float(v) for v in res.bias_nT],
                "terms": terms[eid]["terms"],
                "not_applied": terms[eid]["not_applied"],
            }
        )
    return ProductMeta(
        spacecraft_id=plan.spacecraft_id,
        spacecraft_name=name,
        norad_id=norad_id,
        sensor_range_nT=sensor_range_nT,
        from_unix=plan.from_unix,
        to_unix=plan.to_unix,
        estimates=estimates,
        uncorrected=plan.uncorrected,
        correction=plan.level,
        regressors_missing=plan.regressors_missing,
    )


def product_chunks(factory: sessionmaker[Session], plan: CorrectionPlan) -> Iterator[Chunk]:
    return iter_onboard_chunks(factory, plan, PRODUCT_CHUNK_SAMPLES)


def bias_vectors(chunk: Chunk) -> tuple[NDArray[np.float64], ...]:
    """(total, on-board, residual) bias (N, 3) of a chunk, in the order of
    ``BIAS_QUANTITIES``: the same arithmetic as the CSV's ``bias=true`` columns."""
    _t, raw, corr, _mode, ob = chunk
    total = raw - corr
    return total, np.asarray(ob, dtype=np.float64), total - ob


def unix_to_ns(t_unix: NDArray[np.float64]) -> NDArray[np.int64]:
    """Unix seconds to integer nanoseconds, whole and fractional seconds apart (a float64
    product t·1e9 would lose up to 256 ns), rounded to the microsecond: float64 Unix times
    near 2026 resolve 0.24 us, so finer digits are representation noise."""
    whole = np.floor(t_unix)
    frac_ns = np.rint((t_unix - whole) * 1e6).astype(np.int64) * 1000
    out: NDArray[np.int64] = whole.astype(np.int64) * 1_000_000_000 + frac_ns
    return out


def spooled_file(
    write: Callable[[Path], object], suffix: str, block_bytes: int = 1 << 20
) -> Iterator[bytes]:
    """Write a product to a temporary file (the formats need their footer or index written
    last), then stream it in blocks and delete it."""
    fd, name = tempfile.mkstemp(prefix="magbias-", suffix=suffix)
    os.close(fd)
    path = Path(name)
    try:
        write(path)
        with path.open("rb") as f:
            while block := f.read(block_bytes):
                yield block
    finally:
        path.unlink(missing_ok=True)
