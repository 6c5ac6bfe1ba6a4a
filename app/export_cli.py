"""``magbias export``: the corrected samples of a spacecraft from the database to a file."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from sqlalchemy import select

from app.api.params import parse_time
from app.db.models import Spacecraft
from app.errors import ServiceError
from app.products.http import meta_for, write_product
from app.services import corrected as corr
from app.services import corrected_formats as corr_fmt


def export_command(args: argparse.Namespace) -> int:
    from app.db.session import make_engine, make_sessionmaker
    from app.settings import get_settings

    engine = make_engine(get_settings().database_url)
    factory = make_sessionmaker(engine)
    out = Path(args.out)
    try:
        with factory() as s:
            sc_id = s.execute(
                select(Spacecraft.id).where(Spacecraft.name == args.spacecraft)
            ).scalar_one_or_none()
            if sc_id is None:
                print(f"magbias export: no spacecraft named {args.spacecraft!r}", file=sys.stderr)
                return 2
            plan = corr.plan_correction(
                s, sc_id, parse_time(args.from_, "from"), parse_time(args.to, "to")
            )
            meta = meta_for(s, plan)
        if args.format in ("parquet", "cdf"):
            n = write_product(args.format, out, factory, plan, meta, bias=args.bias)
        else:
            doc = {
                "spacecraft_id": sc_id,
                "frame": "magnetometer",
                "unit": "nT",
                **corr.applied_meta(plan),
            }
            parts = (
                corr_fmt.iter_corrected_csv(factory, plan, args.bias)
                if args.format == "csv"
                else corr_fmt.iter_corrected_json(factory, plan, doc, args.bias)
            )
            with out.open("wb") as f:
                for block in parts:
                    f.write(block)
            n = -1  # streamed text: reported in bytes
    except (ServiceError, ValueError, OSError) as exc:
        print(f"magbias export: {exc}", file=sys.stderr)
        return 2
    finally:
        engine.dispose()
    ids = ",".join(map(str, plan.applied_ids)) or "none"
    what = f"{n} samples" if n >= 0 else f"{out.stat().st_size} bytes"
    terms = corr.applied_headers(plan)["X-Magbias-Applied-Terms"]
    print(f"wrote {what} to {out} (estimates applied: {ids}; terms: {terms})", file=sys.stderr)
    summary = {"out": str(out), "format": args.format, **corr.applied_meta(plan)}
    summary.pop("uncorrected")
    print(json.dumps(summary))
    return 0
