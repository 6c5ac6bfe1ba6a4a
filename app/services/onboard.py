"""The bias subtracted on board, per sample: the raw field is ``b + ob`` (docs/telemetry.md).

Where a pass carries ``ob_x, ob_y, ob_z`` those columns apply (source ``telemetry``);
elsewhere the recorded uplinks do (source ``uplinks``): at time t, the bias of the uplinked
approval with the latest effective time not after t (ties: the later approval), zeros before
the first. A span of passes of both kinds is ``mixed``. Estimation and corrected data work on
the raw field, so an estimate is of the total bias; the residual still to remove is the
total minus the on-board bias.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from sqlalchemy import select
from sqlalchemy.orm import Session

from app.db.models import Pass
from app.db.oploop_models import BiasApproval
from calib_core import FloatArray, Telemetry, unix_to_iso

from . import passes as pass_svc

SOURCE_TELEMETRY = "telemetry"
SOURCE_UPLINKS = "uplinks"
SOURCE_MIXED = "mixed"


@dataclass(frozen=True)
class UplinkTimeline:
    """The recorded uplinks of one spacecraft, by effective time."""

    effective_unix: FloatArray
    bias_nT: FloatArray
    approval_ids: tuple[int, ...]

    @staticmethod
    def empty() -> UplinkTimeline:
        return UplinkTimeline(np.empty(0), np.empty((0, 3)), ())

    def index_at(self, t_unix: FloatArray) -> NDArray[np.intp]:
        """Index of the uplink on board at each time (-1: before the first)."""
        return np.searchsorted(self.effective_unix, t_unix, side="right") - 1

    def at(self, t_unix: FloatArray) -> FloatArray:
        """The on-board bias (N, 3) at the times ``t_unix`` (N,)."""
        k = self.index_at(np.asarray(t_unix, dtype=np.float64))
        table = np.vstack([np.zeros((1, 3)), self.bias_nT])
        out: FloatArray = table[k + 1]
        return out


def uplinks(session: Session, spacecraft_id: int) -> list[BiasApproval]:
    """Recorded uplinks, oldest effective time first."""
    q = select(BiasApproval).where(
        BiasApproval.spacecraft_id == spacecraft_id, BiasApproval.effective_unix.is_not(None)
    )
    return list(session.execute(q.order_by(BiasApproval.effective_unix, BiasApproval.id)).scalars())


def timeline(session: Session, spacecraft_id: int) -> UplinkTimeline:
    rows = uplinks(session, spacecraft_id)
    return UplinkTimeline(
        effective_unix=np.array([float(r.effective_unix or 0.0) for r in rows], dtype=np.float64),
        bias_nT=np.array([[float(b) for b in r.bias_nT] for r in rows], dtype=np.float64).reshape(
            -1, 3
        ),
        approval_ids=tuple(int(r.id) for r in rows),
    )


def fill(tm: Telemetry, tl: UplinkTimeline) -> Telemetry:
    """``tm`` with its on-board bias: its own ``ob_*`` columns, else the recorded uplinks."""
    if tm.onboard_bias_nT is not None:
        return tm
    out = tm.select(slice(None))
    out.onboard_bias_nT = tl.at(tm.time_unix)
    return out


def source_of(kinds: Iterable[bool]) -> str | None:
    """``telemetry``, ``uplinks`` or ``mixed`` from whether each pass carried ``ob_*``
    (None: no pass)."""
    seen = set(kinds)
    if not seen:
        return None
    if seen == {True}:
        return SOURCE_TELEMETRY
    return SOURCE_UPLINKS if seen == {False} else SOURCE_MIXED


def load_samples(
    session: Session, spacecraft_id: int, from_unix: float | None, to_unix: float | None
) -> tuple[Telemetry, str | None]:
    """The samples in range with their on-board bias filled in (:func:`fill`, pass by pass),
    and its source (:func:`source_of`)."""
    tl = timeline(session, spacecraft_id)
    kinds: list[bool] = []

    def part(tm: Telemetry) -> Telemetry:
        kinds.append(tm.onboard_bias_nT is not None)
        return fill(tm, tl)

    tm = pass_svc.load_samples(session, spacecraft_id, from_unix, to_unix, part=part)
    return tm, source_of(kinds)


def _uplink_at(
    session: Session, spacecraft_id: int, t_unix: float, exclude_id: int | None
) -> BiasApproval | None:
    q = select(BiasApproval).where(
        BiasApproval.spacecraft_id == spacecraft_id,
        BiasApproval.effective_unix.is_not(None),
        BiasApproval.effective_unix <= t_unix,
    )
    if exclude_id is not None:
        q = q.where(BiasApproval.id != exclude_id)
    return session.execute(
        q.order_by(BiasApproval.effective_unix.desc(), BiasApproval.id.desc()).limit(1)
    ).scalar()


def _telemetry_at(
    session: Session, spacecraft_id: int, t_unix: float
) -> tuple[list[float], int, float] | None:
    """The ``ob_*`` of the last stored sample at or before ``t_unix`` when its pass has them:
    (bias, pass id, sample time)."""
    pid = session.execute(
        select(Pass.id)
        .where(Pass.spacecraft_id == spacecraft_id, Pass.start_unix <= t_unix)
        .order_by(Pass.start_unix.desc())
        .limit(1)
    ).scalar()
    if pid is None:
        return None
    tm = pass_svc.load_pass(session, spacecraft_id, int(pid))
    k = int(np.searchsorted(tm.time_unix, t_unix, side="right")) - 1
    if tm.onboard_bias_nT is None or k < 0:
        return None
    return [float(v) for v in tm.onboard_bias_nT[k]], int(pid), float(tm.time_unix[k])


def onboard_at(
    session: Session, spacecraft_id: int, t_unix: float, *, exclude_id: int | None = None
) -> tuple[list[float], dict[str, object]]:
    """The bias on board at ``t_unix`` and where it comes from: the ``ob_*`` of the last
    sample at or before it (``{"kind": "telemetry", "pass_id", "time"}``) unless a recorded
    uplink (other than ``exclude_id``) took effect after that sample (``{"kind": "uplinks",
    "approval_id"}``); zeros with ``{"kind": "none"}`` when neither tells."""
    ap = _uplink_at(session, spacecraft_id, t_unix, exclude_id)
    seen = _telemetry_at(session, spacecraft_id, t_unix)
    if seen is not None and (ap is None or float(ap.effective_unix or 0.0) <= seen[2]):
        bias, pid, t_seen = seen
        return bias, {"kind": SOURCE_TELEMETRY, "pass_id": pid, "time": unix_to_iso(t_seen)}
    if ap is None:
        return [0.0, 0.0, 0.0], {"kind": "none"}
    return [float(b) for b in ap.bias_nT], {"kind": SOURCE_UPLINKS, "approval_id": ap.id}
