"""The two encodings of a CCSDS OEM: KVN (keyword = value lines, data lines) and NDM/XML.

Errors name the KVN line (1-based) and the keyword or column, or, for XML, the element path
(``segment[1].stateVector[12].X_DOT``).
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ._oem_model import (
    BadEpochError,
    Oem,
    OemError,
    OemSegment,
    _check_order,
    _check_segment,
    _epoch_strings_to_unix,
    metadata_problem,
)

_HEADER_KEYS = ("CCSDS_OEM_VERS", "CREATION_DATE", "ORIGINATOR", "MESSAGE_ID")
_META_REQUIRED = (
    "OBJECT_NAME",
    "OBJECT_ID",
    "CENTER_NAME",
    "REF_FRAME",
    "TIME_SYSTEM",
    "START_TIME",
    "STOP_TIME",
)
_META_OPTIONAL = (
    "REF_FRAME_EPOCH",
    "USEABLE_START_TIME",
    "USEABLE_STOP_TIME",
    "INTERPOLATION",
    "INTERPOLATION_DEGREE",
)
_COLUMNS = ("X", "Y", "Z", "X_DOT", "Y_DOT", "Z_DOT", "X_DDOT", "Y_DDOT", "Z_DDOT")


@dataclass
class _RawSegment:
    """A segment as read: metadata values and where they stood, state rows as text."""

    meta: dict[str, str] = field(default_factory=dict)
    meta_where: dict[str, int | None] = field(default_factory=dict)
    line: int | None = None
    epochs: list[str] = field(default_factory=list)
    rows: list[list[str]] = field(default_factory=list)
    row_lines: list[int | None] = field(default_factory=list)


def _meta_value(raw: _RawSegment, key: str, label: Callable[[str], str]) -> str:
    value = raw.meta.get(key, "").strip()
    if not value:
        raise OemError(f"metadata {key} is missing", line=raw.line, field=label(key))
    return value


def _meta_epoch(raw: _RawSegment, key: str, time_system: str, label: Callable[[str], str]) -> float:
    from ._oem_frames import to_utc_unix

    try:
        t = _epoch_strings_to_unix([raw.meta[key]])
    except BadEpochError as exc:
        raise OemError(f"{key}: {exc}", line=raw.meta_where.get(key), field=label(key)) from None
    return float(to_utc_unix(t, time_system)[0])


def _numbers(raw: _RawSegment, row_label: Callable[[int, str], str]) -> np.ndarray:
    width = {len(r) for r in raw.rows}
    if not raw.rows:
        raise OemError("the segment has no states", line=raw.line, field=row_label(-1, "data"))
    try:
        if len(width) == 1:
            out = np.array(raw.rows, dtype=np.float64)
            if np.isfinite(out).all():
                return out
    except ValueError:
        pass
    for i, row in enumerate(raw.rows):
        for name, tok in zip(_COLUMNS, row, strict=False):
            try:
                ok = math.isfinite(float(tok))
            except ValueError:
                ok = False
            if not ok:
                raise OemError(
                    f"{name} {tok!r} is not a finite number",
                    line=raw.row_lines[i],
                    field=row_label(i, name),
                )
    # mixed widths: the accelerations are dropped (they are optional per line)
    return np.array([r[:6] for r in raw.rows], dtype=np.float64)


def _segment(
    raw: _RawSegment, label: Callable[[str], str], row_label: Callable[[int, str], str]
) -> OemSegment:
    from ._oem_frames import to_utc_unix

    for key in _META_REQUIRED:
        _meta_value(raw, key, label)
    ts = raw.meta["TIME_SYSTEM"].strip().upper()
    frame = raw.meta["REF_FRAME"].strip().upper()
    interp = (raw.meta.get("INTERPOLATION") or "LAGRANGE").strip().upper()
    degree_text = (raw.meta.get("INTERPOLATION_DEGREE") or "7").strip()
    try:
        degree = int(degree_text)
    except ValueError:
        raise OemError(
            f"INTERPOLATION_DEGREE {degree_text!r} is not an integer",
            line=raw.meta_where.get("INTERPOLATION_DEGREE"),
            field=label("INTERPOLATION_DEGREE"),
        ) from None
    center = raw.meta["CENTER_NAME"].strip()
    problem = metadata_problem(center, frame, ts, interp, degree)
    if problem is not None:
        key, message = problem
        raise OemError(message, line=raw.meta_where.get(key, raw.line), field=label(key))
    values = _numbers(raw, row_label)
    try:
        t = to_utc_unix(_epoch_strings_to_unix(raw.epochs), ts)
    except BadEpochError as exc:
        raise OemError(
            f"EPOCH: {exc}", line=raw.row_lines[exc.index], field=row_label(exc.index, "EPOCH")
        ) from None
    _check_order(t, raw.row_lines)
    opt = {
        k: _meta_epoch(raw, k, ts, label)
        for k in ("USEABLE_START_TIME", "USEABLE_STOP_TIME")
        if raw.meta.get(k)
    }
    seg = OemSegment(
        object_name=raw.meta["OBJECT_NAME"].strip(),
        object_id=raw.meta["OBJECT_ID"].strip(),
        ref_frame=frame,
        time_system=ts,
        start_unix=_meta_epoch(raw, "START_TIME", ts, label),
        stop_unix=_meta_epoch(raw, "STOP_TIME", ts, label),
        t_unix=t,
        r_km=np.ascontiguousarray(values[:, 0:3]),
        v_km_s=np.ascontiguousarray(values[:, 3:6]),
        center_name=raw.meta["CENTER_NAME"].strip().upper(),
        useable_start_unix=opt.get("USEABLE_START_TIME"),
        useable_stop_unix=opt.get("USEABLE_STOP_TIME"),
        interpolation=interp,
        interpolation_degree=degree,
        a_km_s2=np.ascontiguousarray(values[:, 6:9]) if values.shape[1] == 9 else None,
    )
    _check_segment(seg, raw.line)
    if seg.use_to_unix < seg.use_from_unix:
        raise OemError(
            "no state lies in the segment's (useable) time span",
            line=raw.line,
            field=label("START_TIME"),
        )
    return seg


# --------------------------------------------------------------------------- KVN


def _key_value(s: str, lineno: int, block: str) -> tuple[str, str]:
    if "=" not in s:
        hint = " (META_STOP missing?)" if block == "META_STOP" else " (META_START missing?)"
        raise OemError(f"expected KEYWORD = value, got {s[:40]!r}{hint}", line=lineno, field=block)
    key, _, value = s.partition("=")
    return key.strip().upper(), value.strip()


def _kvn_state(raw: _RawSegment, s: str, lineno: int) -> None:
    tokens = s.split()
    if len(tokens) not in (7, 10):
        raise OemError(
            f"a state line holds an epoch and 6 (or 9) numbers, got {len(tokens) - 1} numbers",
            line=lineno,
            field="data",
        )
    raw.epochs.append(tokens[0])
    raw.rows.append(tokens[1:])
    raw.row_lines.append(lineno)


def parse_kvn(text: str, *, source: str = "oem") -> Oem:
    header: dict[str, str] = {}
    comments: list[str] = []
    raws: list[_RawSegment] = []
    state = "header"
    for lineno, line in enumerate(text.splitlines(), 1):
        s = line.strip()
        if not s:
            continue
        if s.startswith("COMMENT"):
            if state == "header":
                comments.append(s[7:].strip())
            continue
        if state == "cov":
            state = "data" if s == "COVARIANCE_STOP" else "cov"
        elif s == "META_START":
            if state == "meta":
                raise OemError("META_START inside a metadata block", line=lineno, field=None)
            if "CCSDS_OEM_VERS" not in header:
                raise OemError(
                    "the header lacks CCSDS_OEM_VERS", line=lineno, field="CCSDS_OEM_VERS"
                )
            raws.append(_RawSegment(line=lineno))
            state = "meta"
        elif s == "META_STOP":
            if state != "meta":
                raise OemError("META_STOP without META_START", line=lineno, field=None)
            state = "data"
        elif s == "COVARIANCE_START":
            if state != "data":
                raise OemError("COVARIANCE_START outside a data block", line=lineno, field=None)
            state = "cov"
        elif state == "header":
            key, value = _key_value(s, lineno, "META_START")
            if key not in _HEADER_KEYS:
                raise OemError(f"unknown header keyword {key}", line=lineno, field=key)
            header[key] = value
        elif state == "meta":
            key, value = _key_value(s, lineno, "META_STOP")
            if key not in (*_META_REQUIRED, *_META_OPTIONAL):
                raise OemError(f"unknown metadata keyword {key}", line=lineno, field=key)
            raws[-1].meta[key] = value
            raws[-1].meta_where[key] = lineno
        else:
            _kvn_state(raws[-1], s, lineno)
    if state in ("meta", "cov"):
        what = "META_STOP" if state == "meta" else "COVARIANCE_STOP"
        raise OemError(f"the message ends before {what}", field=what)
    if not raws:
        raise OemError(
            "the message holds no segment (META_START ... META_STOP)", field="META_START"
        )
    segments = tuple(_segment(r, lambda k: k, lambda _i, c: c) for r in raws)
    return Oem(
        segments=segments,
        originator=header.get("ORIGINATOR", ""),
        creation_date=header.get("CREATION_DATE", ""),
        version=header["CCSDS_OEM_VERS"],
        source=source,
        comments=tuple(comments),
    )


# --------------------------------------------------------------------------- XML


def _local(tag: str) -> str:
    return tag.rsplit("}", 1)[-1]


def _children(el: ET.Element, name: str) -> list[ET.Element]:
    return [c for c in el if _local(c.tag) == name]


def _xml_segment(i: int, seg_el: ET.Element) -> OemSegment:
    where = f"segment[{i + 1}]"
    meta_el = next(iter(_children(seg_el, "metadata")), None)
    data_el = next(iter(_children(seg_el, "data")), None)
    if meta_el is None or data_el is None:
        raise OemError(f"{where} needs metadata and data", field=where)
    raw = _RawSegment()
    for c in meta_el:
        if _local(c.tag) != "COMMENT":
            raw.meta[_local(c.tag).upper()] = (c.text or "").strip()
    for j, sv in enumerate(_children(data_el, "stateVector")):
        values = {_local(c.tag).upper(): (c.text or "").strip() for c in sv}
        raw.epochs.append(values.get("EPOCH", ""))
        cols = _COLUMNS if "X_DDOT" in values else _COLUMNS[:6]
        missing = [c for c in cols if c not in values]
        if missing:
            raise OemError(
                f"{missing[0]} is missing", field=f"{where}.stateVector[{j + 1}].{missing[0]}"
            )
        raw.rows.append([values[c] for c in cols])
        raw.row_lines.append(None)
    return _segment(
        raw,
        lambda k: f"{where}.metadata.{k}",
        lambda j, c: f"{where}.stateVector[{j + 1}].{c}" if j >= 0 else f"{where}.data",
    )


def parse_xml(text: str, *, source: str = "oem") -> Oem:
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        line = exc.position[0] if exc.position else None
        raise OemError(f"XML is not well formed: {exc}", line=line, field="body") from None
    oem_el = root if _local(root.tag) == "oem" else next(iter(_children(root, "oem")), None)
    if oem_el is None:
        raise OemError("no <oem> element", field="oem")
    header_el = next(iter(_children(oem_el, "header")), None)
    header = {} if header_el is None else {_local(c.tag): (c.text or "").strip() for c in header_el}
    body = next(iter(_children(oem_el, "body")), None)
    seg_els = [] if body is None else _children(body, "segment")
    if not seg_els:
        raise OemError("the message holds no <segment>", field="body.segment")
    return Oem(
        segments=tuple(_xml_segment(i, s) for i, s in enumerate(seg_els)),
        originator=header.get("ORIGINATOR", ""),
        creation_date=header.get("CREATION_DATE", ""),
        version=oem_el.get("version", "2.0"),
        source=source,
    )
