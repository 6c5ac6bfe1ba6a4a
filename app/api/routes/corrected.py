"""Corrected samples, streamed (docs/http.md: ``GET /spacecraft/{id}/corrected``)."""

from __future__ import annotations

from typing import Annotated, Literal

from fastapi import APIRouter, Query
from fastapi.responses import StreamingResponse

from app.api.deps import SessionDep, SessionFactoryDep, Viewer
from app.api.params import parse_time
from app.api.problems import problem_responses
from app.ids import Id
from app.products import http as products
from app.services import corrected as svc
from app.services import corrected_formats as fmt_svc
from calib_core import unix_to_iso

router = APIRouter(prefix="/spacecraft/{spacecraft_id}/corrected", tags=["corrected"])

_CSV_EXAMPLE = (
    "time,bx,by,bz\n"
    "2026-03-20T00:00:00.000Z,-13050.113,3040.870,24401.402\n"
    "2026-03-20T00:00:10.000Z,-13310.520,3038.118,24290.007\n"
)


@router.get(
    "",
    summary="Corrected samples",
    description=(
        "Streams `time,bx,by,bz` (magnetometer frame, nT; times ISO 8601 UTC to the "
        "millisecond, values to 3 decimals) for the stored samples with from <= time <= to: "
        "corrected = (I + D)^-1 (raw - Delta(t) - K (h - h_ref)) with the terms the "
        "spacecraft's `estimation.correction` asks for (`bias`: raw - Delta(t); "
        "`bias+regressors`: also K; `full`: also D), only the determined ones. "
        "Per sample and axis the newest accepted estimate valid "
        "on that axis whose validity covers the sample applies (its polynomial; per-mode "
        "estimates by the sample's mode); after a validity range, the newest earlier one at "
        "its constant `bias_nT`; with none, the axis is left uncorrected. Decided from "
        "metadata before streaming: `X-Magbias-Estimate-Ids` (comma-separated, or `none`) "
        "names the estimates applied and `X-Magbias-Uncorrected` the uncorrected intervals "
        "per axis (`x START/END; earth:y START/END`, or `none`); the JSON form has them as "
        "`estimate_ids` and `uncorrected` next to the columns `time`, `bx`, `by`, `bz`. "
        "`X-Magbias-Correction` (JSON `correction`) is the level, `X-Magbias-Applied-Terms` "
        "(`applied_terms`) the terms applied per estimate (`12=bias,regressors:temperature,"
        "scale`), `X-Magbias-Regressors-Missing` (`regressors_missing`) the passes lacking a "
        "regressor column an applied K needs: there that estimate's bias only applies. "
        "`format=parquet` (pyarrow) and `format=cdf` (ISTP attributes, Epoch TT2000) carry the "
        "raw and corrected vectors and the applied estimates' ids, methods and validity "
        "(docs/formats.md). "
        "The raw field is b + ob, ob the bias already subtracted on board (the passes' "
        "`ob_*` columns, else the recorded uplinks): `X-Magbias-Onboard-Source` is "
        "`telemetry`, `uplinks`, `mixed` or `none`; with `bias=true` every format adds "
        "per sample the total bias applied `bias_x..z`, the on-board bias `ob_x..z` and the "
        "residual still to remove `residual_x..z` = bias - ob (Parquet: columns of those "
        "names; CDF: the vectors `B_bias`, `B_onboard`, `B_residual`). "
        "Role: viewer."
    ),
    response_class=StreamingResponse,
    responses={
        200: {
            "content": {
                "text/csv": {"example": _CSV_EXAMPLE},
                "application/json": {
                    "example": {
                        "spacecraft_id": 1,
                        "estimate_ids": [12],
                        "correction": "bias",
                        "applied_terms": [
                            {
                                "estimate_id": 12,
                                "method": "attitude_ls",
                                "level": "bias",
                                "terms": ["bias"],
                                "not_applied": {},
                            }
                        ],
                        "regressors_missing": [],
                        "uncorrected": [],
                        "time": ["2026-03-20T00:00:00.000Z"],
                        "bx": [-13050.113],
                        "by": [3040.87],
                        "bz": [24401.402],
                    }
                },
                "application/vnd.apache.parquet": {},
                "application/x-cdf": {},
            }
        },
        **problem_responses(401, 404, 422),
    },
)
def corrected_samples(
    spacecraft_id: Id,
    session: SessionDep,
    factory: SessionFactoryDep,
    _: Viewer,
    from_: Annotated[str | None, Query(alias="from", description="ISO 8601 or Unix s")] = None,
    to: Annotated[str | None, Query(description="ISO 8601 or Unix seconds")] = None,
    format: Annotated[
        Literal["csv", "json", "parquet", "cdf"], Query(description="csv, json, parquet or cdf")
    ] = "csv",
    bias: Annotated[
        bool, Query(description="add the total, on-board and residual bias per sample")
    ] = False,
) -> StreamingResponse:
    plan = svc.plan_correction(
        session, spacecraft_id, parse_time(from_, "from"), parse_time(to, "to")
    )
    meta = products.meta_for(session, plan) if format in ("parquet", "cdf") else None
    session.close()
    headers = {
        **svc.applied_headers(plan),
        "X-Magbias-Onboard-Source": plan.onboard_source or "none",
        "Cache-Control": "no-store",
    }
    if meta is not None:
        fmt: products.ProductFormat = "parquet" if format == "parquet" else "cdf"
        name = f"{meta.spacecraft_name}_corrected{products.SUFFIXES[fmt]}"
        headers["Content-Disposition"] = f'attachment; filename="{name}"'
        return StreamingResponse(
            products.stream_product(fmt, factory, plan, meta, bias=bias),
            media_type=products.MEDIA_TYPES[fmt],
            headers=headers,
        )
    if format == "json":
        meta_json = {
            "spacecraft_id": spacecraft_id,
            "from": None if from_ is None else unix_to_iso(plan.from_unix),
            "to": None if to is None else unix_to_iso(plan.to_unix),
            "frame": "magnetometer",
            "unit": "nT",
            **svc.applied_meta(plan),
            "onboard_source": plan.onboard_source,
        }
        return StreamingResponse(
            fmt_svc.iter_corrected_json(factory, plan, meta_json, bias),
            media_type="application/json",
            headers=headers,
        )
    return StreamingResponse(
        fmt_svc.iter_corrected_csv(factory, plan, bias), media_type="text/csv", headers=headers
    )
