"""CCSDS Orbit Ephemeris Messages (OEM 2.0, CCSDS 502.0-B-2): read (KVN and XML), evaluate in
TEME, write (KVN). The model and its rules: :mod:`calib_core._oem_model`; the encodings:
:mod:`calib_core._oem_text`; frames and time systems: :mod:`calib_core._oem_frames`;
interpolation: :mod:`calib_core._oem_interp`.
"""

from __future__ import annotations

import time

import numpy as np
from numpy.typing import ArrayLike

from ._oem_frames import from_teme
from ._oem_model import Oem, OemError, OemSegment, _check_segment, format_epoch
from ._oem_text import parse_kvn, parse_xml

__all__ = ["Oem", "OemError", "OemSegment", "oem_from_teme", "parse_oem", "write_oem_kvn"]


def oem_from_teme(
    t_unix: ArrayLike,
    r_km: ArrayLike,
    v_km_s: ArrayLike,
    *,
    object_name: str,
    object_id: str,
    ref_frame: str = "TEME",
    time_system: str = "UTC",
    interpolation: str = "LAGRANGE",
    interpolation_degree: int = 7,
) -> Oem:
    """A one-segment OEM of TEME states (N,), (N, 3), (N, 3), written in ``ref_frame``."""
    t = np.asarray(t_unix, dtype=np.float64)
    r, v = from_teme(ref_frame, t, np.asarray(r_km, np.float64), np.asarray(v_km_s, np.float64))
    seg = OemSegment(
        object_name=object_name,
        object_id=object_id,
        ref_frame=ref_frame,
        time_system=time_system,
        start_unix=float(t[0]),
        stop_unix=float(t[-1]),
        t_unix=t,
        r_km=r,
        v_km_s=v,
        interpolation=interpolation,
        interpolation_degree=interpolation_degree,
    )
    _check_segment(seg, None)
    return Oem(segments=(seg,))


# --------------------------------------------------------------------------- reading


def parse_oem(text: str, *, source: str = "oem") -> Oem:
    """Parse an OEM in KVN or XML (detected from the first character)."""
    stripped = text.lstrip("\ufeff \t\r\n")
    if not stripped:
        raise OemError("the message is empty", field="body")
    if stripped.startswith("<"):
        return parse_xml(stripped, source=source)
    return parse_kvn(text, source=source)


def write_oem_kvn(oem: Oem, *, digits: int = 9) -> str:
    """The OEM as KVN text (states with ``digits`` decimals: 1e-9 km = 1 um, 1e-9 km/s);
    CREATION_DATE is the message's, else now."""
    out = [
        f"CCSDS_OEM_VERS = {oem.version}",
        *(f"COMMENT {c}" for c in oem.comments),
        f"CREATION_DATE = {oem.creation_date or format_epoch(np.array([time.time()]), 'UTC')[0]}",
        f"ORIGINATOR = {oem.originator}",
    ]
    for seg in oem.segments:
        out += ["", "META_START", f"OBJECT_NAME = {seg.object_name}"]
        out += [f"OBJECT_ID = {seg.object_id}", f"CENTER_NAME = {seg.center_name}"]
        out += [f"REF_FRAME = {seg.ref_frame}", f"TIME_SYSTEM = {seg.time_system}"]
        ts = seg.time_system
        epochs = format_epoch(np.array([seg.start_unix, seg.stop_unix]), ts)
        out.append(f"START_TIME = {epochs[0]}")
        if seg.useable_start_unix is not None:
            out.append(
                f"USEABLE_START_TIME = {format_epoch(np.array([seg.useable_start_unix]), ts)[0]}"
            )
        if seg.useable_stop_unix is not None:
            out.append(
                f"USEABLE_STOP_TIME = {format_epoch(np.array([seg.useable_stop_unix]), ts)[0]}"
            )
        out.append(f"STOP_TIME = {epochs[1]}")
        out.append(f"INTERPOLATION = {seg.interpolation}")
        out.append(f"INTERPOLATION_DEGREE = {seg.interpolation_degree}")
        out += ["META_STOP", ""]
        cols = [seg.r_km, seg.v_km_s] + ([] if seg.a_km_s2 is None else [seg.a_km_s2])
        table = np.concatenate(cols, axis=1)
        fmt = " ".join([f"%.{digits}f"] * table.shape[1])
        for ep, row in zip(format_epoch(seg.t_unix, ts), table, strict=True):
            out.append(f"{ep} {fmt % tuple(row)}")
    return "\n".join(out) + "\n"
