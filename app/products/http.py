"""Products as HTTP answers and files: Parquet and CDF through a temporary file."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Literal

from sqlalchemy.orm import Session, sessionmaker

from app.services import spacecraft as sc_svc
from app.services.corrected import CorrectionPlan

from .cdf import write_cdf
from .common import ProductMeta, product_chunks, product_meta, spooled_file
from .parquet import write_parquet

ProductFormat = Literal["parquet", "cdf"]
MEDIA_TYPES: dict[str, str] = {
    "parquet": "application/vnd.apache.parquet",
    "cdf": "application/x-cdf",
}
SUFFIXES: dict[str, str] = {"parquet": ".parquet", "cdf": ".cdf"}


def meta_for(session: Session, plan: CorrectionPlan) -> ProductMeta:
    sc = sc_svc.get(session, plan.spacecraft_id)
    return product_meta(
        plan,
        name=sc.name,
        norad_id=sc.norad_id,
        sensor_range_nT=float(sc.config.get("sensor_range_nT", 100_000.0)),
    )


def write_product(
    fmt: ProductFormat,
    path: Path,
    factory: sessionmaker[Session],
    plan: CorrectionPlan,
    meta: ProductMeta,
    *,
    bias: bool = False,
) -> int:
    """Write the product; ``bias``: with the per-sample total, on-board and residual bias."""
    writer = write_parquet if fmt == "parquet" else write_cdf
    return writer(path, product_chunks(factory, plan), meta, bias=bias)


def stream_product(
    fmt: ProductFormat,
    factory: sessionmaker[Session],
    plan: CorrectionPlan,
    meta: ProductMeta,
    *,
    bias: bool = False,
) -> Iterator[bytes]:
    return spooled_file(
        lambda p: write_product(fmt, p, factory, plan, meta, bias=bias), suffix=SUFFIXES[fmt]
    )
