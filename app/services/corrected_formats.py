"""Corrected data as CSV and JSON streams (docs/http.md, "Corrected data"): the samples of a
:class:`~app.services.corrected.CorrectionPlan`, chunk by chunk, with ``bias=True`` also the
total, on-board and residual bias per sample."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from typing import Any

import numpy as np
from sqlalchemy.orm import Session, sessionmaker

from calib_core import FloatArray

from .corrected import (
    BIAS_COLUMNS,
    CHUNK_SAMPLES,
    VALUE_COLUMNS,
    CorrectionPlan,
    iter_onboard_chunks,
)


def _chunks(
    factory: sessionmaker[Session], plan: CorrectionPlan, bias: bool = False
) -> Iterator[tuple[FloatArray, FloatArray]]:
    """(time, corrected) chunk by chunk (:func:`iter_chunks`); with ``bias`` the values also
    hold the total, on-board and residual bias (``VALUE_COLUMNS + BIAS_COLUMNS``)."""
    for t, raw, corr, _mode, ob in iter_onboard_chunks(factory, plan):
        if not bias:
            yield t, corr
            continue
        total = raw - corr
        yield t, np.hstack([corr, total, ob, total - ob])


def iter_corrected_csv(
    factory: sessionmaker[Session], plan: CorrectionPlan, bias: bool = False
) -> Iterator[bytes]:
    """``time,bx,by,bz`` CSV (app.telemetry_io.iter_samples_csv formats), with ``bias`` also
    the ``BIAS_COLUMNS``."""
    from app.telemetry_io import iter_samples_csv

    names = VALUE_COLUMNS + (BIAS_COLUMNS if bias else ())
    header = True
    for t, values in _chunks(factory, plan, bias):
        yield from iter_samples_csv(
            t, values, header=header, chunk_rows=CHUNK_SAMPLES, columns=names
        )
        header = False
    if header:
        yield (",".join(("time", *names)) + "\n").encode()


def _json_columns(t: FloatArray, values: FloatArray, names: tuple[str, ...]) -> list[bytes]:
    """The column bodies (comma-separated values) of one chunk, time first, formatted by
    app.telemetry_io.iter_samples_json (``{"time":[...],"bx":[...],...}``)."""
    from app.telemetry_io import iter_samples_json

    doc = b"".join(iter_samples_json(t, values, chunk_rows=max(1, t.shape[0]), columns=names))
    splits = [b'{"time":[', *(f'],"{n}":['.encode() for n in names), b"]}"]
    out = []
    pos = len(splits[0])
    for sep in splits[1:]:
        end = doc.index(sep, pos)
        out.append(doc[pos:end])
        pos = end + len(sep)
    return out


def iter_corrected_json(
    factory: sessionmaker[Session], plan: CorrectionPlan, meta: dict[str, Any], bias: bool = False
) -> Iterator[bytes]:
    """One JSON object: ``meta`` members, then the columns ``time``, ``bx``, ``by``, ``bz``
    (with ``bias``, then the ``BIAS_COLUMNS``).

    Columnar output needs each column whole before the next: in one pass over the data the
    ``time`` column is streamed while the others are spooled to temporary files
    (memory beyond one pass stays bounded), then those are streamed in turn."""
    import json
    import tempfile

    names = VALUE_COLUMNS + (BIAS_COLUMNS if bias else ())
    head = json.dumps(meta, separators=(",", ":"))[:-1]
    yield head.encode() + (b"," if len(meta) else b"") + b'"time":['
    with contextlib.ExitStack() as stack:
        spools = [
            stack.enter_context(tempfile.SpooledTemporaryFile(max_size=_SPOOL_MEMORY_BYTES))
            for _ in names
        ]
        first = True
        for t, values in _chunks(factory, plan, bias):
            cols = _json_columns(t, values, names)
            if not cols[0]:
                continue
            sep = b"" if first else b","
            yield sep + cols[0]
            for f, body in zip(spools, cols[1:], strict=True):
                f.write(sep + body)
            first = False
        for f, name in zip(spools, names, strict=True):
            yield f'],"{name}":['.encode()
            f.seek(0)
            while block := f.read(_SPOOL_READ_BYTES):
                yield block
            f.close()
        yield b"]}"


#: spooled columns stay in memory up to this size, then go to a temporary file
_SPOOL_MEMORY_BYTES = 8 << 20
_SPOOL_READ_BYTES = 1 << 20
