"""Telemetry passes: validated ingestion (idempotent, overlap-checked), listing and loading.

Ingestion is split in two: :func:`prepare_pass` (parse, validate, encode, hash; CPU only, run it
off the event loop) and :func:`store_pass` (one short database transaction). The
check-then-insert in :func:`store_pass` is serialised per spacecraft: on PostgreSQL by a row
lock on the spacecraft (``SELECT ... FOR UPDATE``), on SQLite by starting the transaction as a
writer (``BEGIN IMMEDIATE``); the unique constraint (spacecraft_id, content_hash) backs it up,
and a racing identical upload that hits it is answered with the stored pass.

An identical re-upload of the same bytes is recognised before any parsing: the route hashes the
body while reading it (:func:`upload_hasher`, BLAKE3 keyed with everything that decides the
parse: content type, validation limits, the rules' version) and :func:`pass_by_body_hash`
finds the pass stored from those bytes. The same bytes under the same key parse to the same
samples, so the answer is the one the full path would give (200 with the stored pass).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any, Protocol

import blake3
import numpy as np
from sqlalchemy import func, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session, sessionmaker

from app import telemetry_io as tio
from app.db.models import Pass, PassData, Spacecraft
from app.db.session import is_postgres, write_session
from app.errors import (
    InvalidInputError,
    NotFoundError,
    PassInvalidError,
    PassOverlapError,
    PayloadTooLargeError,
    UnsupportedMediaTypeError,
)
from app.storage.codec import (
    Runs,
    canonical_columns,
    decode_telemetry,
    encode_columns,
    hash_columns,
    mode_runs,
)
from app.text_rules import mode_label_problem
from calib_core import Telemetry, unix_to_iso

from . import summaries


@dataclass(frozen=True)
class PreparedPass:
    """A parsed, validated and encoded pass, ready to store."""

    telemetry: Telemetry
    blob: bytes
    content_hash: str
    #: :func:`upload_hasher` digest of the body it was parsed from (None: not from a body)
    body_hash: str | None = None
    #: the summary tiles of the samples (None: made by :func:`store_pass`)
    tiles: list[summaries.PassTiles] | None = None
    #: the distinct mode labels, sorted (None: found by :func:`store_pass`)
    modes: list[str] | None = None

    @property
    def start_unix(self) -> float:
        return float(self.telemetry.time_unix[0])

    @property
    def end_unix(self) -> float:
        return float(self.telemetry.time_unix[-1])


def optional_columns(tm: Telemetry) -> list[str]:
    """Names of the optional column groups present in ``tm`` (and each ``hk_*`` column: the
    corrected data check that a pass has the regressor columns an applied K needs)."""
    out = []
    if tm.quat_wxyz is not None:
        out.append("quaternion")
    if tm.r_km is not None:
        out.append("ephemeris")
    if tm.mtq is not None:
        out.append("mtq")
    if tm.temperature_C is not None:
        out.append("temperature")
    if tm.onboard_bias_nT is not None:
        out.append("onboard_bias")
    return out + sorted(tm.hk)


def prepare_pass(
    body: bytes,
    content_type: str,
    *,
    sensor_range_nT: float,
    quaternion_tolerance: float,
    max_samples: int,
    max_decoded_bytes: int = 512 << 20,
    reserve: Callable[[int], None] | None = None,
    body_hash: str | None = None,
) -> PreparedPass:
    """Parse and validate an upload body (docs/telemetry.md) and encode it for storage.
    ``body_hash``: the body's :func:`upload_hasher` digest, stored with the pass.

    Raises PassInvalidError (422, naming row/line/column), PayloadTooLargeError (413; also
    when a compressed body decodes to more than ``max_decoded_bytes``) or
    UnsupportedMediaTypeError (415). ``reserve``: see ``app.telemetry_io.parse_pass``.
    """
    unsupported = getattr(tio, "UnsupportedContentType", None)
    try:
        tm = tio.parse_pass(
            body,
            content_type,
            sensor_range_nT=sensor_range_nT,
            quaternion_tolerance=quaternion_tolerance,
            max_samples=max_samples,
            max_decoded_bytes=max_decoded_bytes,
            reserve=reserve,
        )
    except tio.PassValidationError as exc:
        raise PassInvalidError(
            str(exc),
            row=getattr(exc, "row", None),
            line=getattr(exc, "line", None),
            column=getattr(exc, "column", None),
        ) from None
    except tio.PassTooLarge as exc:
        raise PayloadTooLargeError(str(exc)) from None
    except ValueError as exc:
        if unsupported is None or isinstance(exc, unsupported):
            raise UnsupportedMediaTypeError(str(exc)) from None
        raise PassInvalidError(str(exc), row=None, line=None, column=None) from None
    if len(tm) == 0:
        raise PassInvalidError("the pass holds no samples", row=None, line=None, column=None)
    runs = mode_runs(tm.mode)
    check_mode_labels(tm, runs)
    blob, digest, tiles = encode_pass(tm, runs)
    return PreparedPass(
        telemetry=tm,
        blob=blob,
        content_hash=digest,
        body_hash=body_hash,
        tiles=tiles,
        modes=sorted(runs[0]),  # the distinct labels of the mode runs: no pass over the samples
    )


def encode_pass(tm: Telemetry, runs: Runs) -> tuple[bytes, str, list[summaries.PassTiles]]:
    """(blob, content hash, summary tiles) of a pass: the canonical columns made once (the
    copies of the (n, 3) groups' columns), the hash, the tiles and each column's encoding, all
    as tasks of two helper threads (copying, hashing, the numpy work on whole columns and the
    compression release the GIL), the blob byte for byte that of :func:`encode_telemetry`."""
    n = len(tm)
    with ThreadPoolExecutor(2, thread_name_prefix="magbias-encode") as helper:
        tiles = helper.submit(summaries.compute, tm, runs)
        cols = canonical_columns(tm, pool=helper)
        digest = helper.submit(hash_columns, n, cols, runs)
        blob = encode_columns(n, cols, runs, pool=helper)
        return blob, digest.result(), tiles.result()


#: version of the parse and validation rules in :func:`upload_hasher`'s key: bump it when a
#: change may parse the same bytes differently (then every body is parsed again once)
UPLOAD_RULES_VERSION = 1


class BodyHasher(Protocol):
    """What :func:`upload_hasher` returns: fed the body's bytes in order, then read."""

    def update(self, data: bytes, /) -> object: ...

    def hexdigest(self) -> str: ...


def upload_hasher(
    content_type: str,
    *,
    sensor_range_nT: float,
    quaternion_tolerance: float,
    max_samples: int,
    max_decoded_bytes: int,
) -> BodyHasher:
    """A BLAKE3 (256 bits) to feed the raw body chunk by chunk while it is read (about
    4.5 GB/s here: the event loop can afford it): its key (content type, validation limits,
    rules version) comes first, so equal digests mean the same bytes parsed the same way.
    Bodies stored with an earlier digest (SHA-256) are not matched: their re-upload is parsed
    and then found by its content hash, the same answer."""
    key = (
        f"magbias-upload blake3 {UPLOAD_RULES_VERSION}\n{content_type}\n{sensor_range_nT!r}\n"
        f"{quaternion_tolerance!r}\n{max_samples}\n{max_decoded_bytes}\n"
    )
    hasher: BodyHasher = blake3.blake3(key.encode("utf-8"))
    return hasher


def pass_by_body_hash(
    factory: sessionmaker[Session], spacecraft_id: int, body_hash: str
) -> Pass | None:
    """The pass of the spacecraft stored from a body with this :func:`upload_hasher` digest."""
    with factory() as s:
        return (
            s.execute(
                select(Pass).where(Pass.spacecraft_id == spacecraft_id, Pass.body_hash == body_hash)
            )
            .scalars()
            .first()
        )


def check_mode_labels(tm: Telemetry, runs: Runs | None = None) -> None:
    """Every mode label follows app.text_rules (the same rule on every database and format);
    else PassInvalidError naming the first row holding a bad label. ``runs``: see
    :func:`app.storage.codec.mode_runs`."""
    labels, codes, lengths = mode_runs(tm.mode) if runs is None else runs
    run_starts = np.cumsum(lengths) - lengths
    first = run_starts[np.unique(codes, return_index=True)[1]]  # the first run of each code
    bad = [
        (int(first[c]), lab, p)
        for c, lab in enumerate(labels)
        if (p := mode_label_problem(lab)) is not None
    ]
    if bad:
        i, lab, problem = min(bad)
        raise PassInvalidError(
            f"row {i + 1}, column 'mode': mode label {lab!r} {problem}",
            row=i + 1,
            line=None,
            column="mode",
        )


def warm_up(rows: int = 20_000) -> None:
    """Run the parse/encode/hash path once on a small synthetic pass, and parse a small pass
    of every other format, so that the first real upload does not pay for lazy initialisation
    (imports, Arrow thread and memory pools, the Parquet reader's buffers)."""
    lines = [f"{0.1 * i:.1f},{i % 97}.5,-{i % 89}.25,{i % 83}.125,earth,0" for i in range(rows)]
    body = ("time,bx,by,bz,mode,mtq\n" + "\n".join(lines) + "\n").encode()
    prepare_pass(body, "text/csv", sensor_range_nT=1e5, quaternion_tolerance=1e-3, max_samples=rows)
    tio.warm_up()


def _by_hash(session: Session, spacecraft_id: int, digest: str) -> Pass | None:
    return session.execute(
        select(Pass).where(Pass.spacecraft_id == spacecraft_id, Pass.content_hash == digest)
    ).scalar_one_or_none()


def store_pass(
    factory: sessionmaker[Session], spacecraft_id: int, prepared: PreparedPass
) -> tuple[Pass, bool]:
    """Store a prepared pass. Returns (pass, created): created is False when identical content
    was already stored (the stored pass is returned). Raises PassOverlapError (409) when the
    pass overlaps (closed intervals) a stored pass of the spacecraft with different content."""
    tm = prepared.telemetry
    tiles = summaries.compute(tm) if prepared.tiles is None else prepared.tiles
    try:
        with write_session(factory) as s:
            q = select(Spacecraft.id).where(Spacecraft.id == spacecraft_id)
            if is_postgres(s):
                q = q.with_for_update()
            if s.execute(q).scalar_one_or_none() is None:
                raise NotFoundError(f"spacecraft {spacecraft_id} not found")
            existing = _by_hash(s, spacecraft_id, prepared.content_hash)
            if existing is not None:
                return existing, False
            other = s.execute(
                select(Pass)
                .where(
                    Pass.spacecraft_id == spacecraft_id,
                    Pass.start_unix <= prepared.end_unix,
                    Pass.end_unix >= prepared.start_unix,
                )
                .order_by(Pass.start_unix)
                .limit(1)
            ).scalar_one_or_none()
            if other is not None:
                raise PassOverlapError(
                    f"the pass [{unix_to_iso(prepared.start_unix)}, "
                    f"{unix_to_iso(prepared.end_unix)}] overlaps stored pass {other.id} "
                    f"[{unix_to_iso(other.start_unix)}, {unix_to_iso(other.end_unix)}] "
                    "with different content",
                    stored_pass_id=other.id,
                )
            p = Pass(
                spacecraft_id=spacecraft_id,
                start_unix=prepared.start_unix,
                end_unix=prepared.end_unix,
                sample_count=len(tm),
                modes=tm.modes_present if prepared.modes is None else prepared.modes,
                columns=optional_columns(tm),
                content_hash=prepared.content_hash,
                body_hash=prepared.body_hash,
                stored_bytes=len(prepared.blob),
            )
            s.add(p)
            s.flush()
            s.add(PassData(pass_id=p.id, blob=prepared.blob))
            s.add_all(summaries.rows(p, tiles))
            s.commit()
            return p, True
    except IntegrityError:
        # an identical upload won the race between our check and our insert
        with factory() as s:
            existing = _by_hash(s, spacecraft_id, prepared.content_hash)
            if existing is None:
                raise
            return existing, False


def _get_spacecraft(session: Session, spacecraft_id: int) -> None:
    if session.get(Spacecraft, spacecraft_id) is None:
        raise NotFoundError(f"spacecraft {spacecraft_id} not found")


def _in_range(spacecraft_id: int, from_unix: float | None, to_unix: float | None) -> Any:
    q = select(Pass).where(Pass.spacecraft_id == spacecraft_id)
    if from_unix is not None:
        q = q.where(Pass.end_unix >= from_unix)
    if to_unix is not None:
        q = q.where(Pass.start_unix <= to_unix)
    return q


def _check_range(from_unix: float | None, to_unix: float | None) -> None:
    if from_unix is not None and to_unix is not None and from_unix > to_unix:
        raise InvalidInputError(
            "'from' is after 'to'",
            errors=[{"field": "query.from", "message": "must not be after 'to'"}],
        )


def list_passes(
    session: Session,
    spacecraft_id: int,
    *,
    from_unix: float | None = None,
    to_unix: float | None = None,
    limit: int = 100,
    offset: int = 0,
) -> tuple[list[Pass], int]:
    """Passes overlapping [from, to] (closed), oldest first, and the total count."""
    _check_range(from_unix, to_unix)
    _get_spacecraft(session, spacecraft_id)
    q = _in_range(spacecraft_id, from_unix, to_unix)
    total = session.execute(select(func.count()).select_from(q.subquery())).scalar_one()
    rows = session.execute(q.order_by(Pass.start_unix).limit(limit).offset(offset)).scalars()
    return list(rows), int(total)


def get_pass(session: Session, spacecraft_id: int, pass_id: int) -> Pass:
    p = session.get(Pass, pass_id)
    if p is None or p.spacecraft_id != spacecraft_id:
        _get_spacecraft(session, spacecraft_id)
        raise NotFoundError(f"pass {pass_id} of spacecraft {spacecraft_id} not found")
    return p


def load_pass(session: Session, spacecraft_id: int, pass_id: int) -> Telemetry:
    """The stored samples of one pass, bit-for-bit as uploaded (after validation)."""
    p = get_pass(session, spacecraft_id, pass_id)
    blob = session.execute(select(PassData.blob).where(PassData.pass_id == p.id)).scalar_one()
    return decode_telemetry(bytes(blob))


def empty_telemetry() -> Telemetry:
    return Telemetry(
        time_unix=np.empty(0, dtype=np.float64),
        b_nT=np.empty((0, 3), dtype=np.float64),
        mode=np.empty(0, dtype=np.str_),
    )


def load_samples(
    session: Session,
    spacecraft_id: int,
    from_unix: float | None,
    to_unix: float | None,
    *,
    part: Callable[[Telemetry], Telemetry] | None = None,
) -> Telemetry:
    """The samples of a spacecraft with from_unix <= t <= to_unix (None: unbounded), from every
    stored pass in the range, concatenated in time order (``part`` maps each pass's samples
    before that).

    An optional column survives only if every pass in the range has it. No samples in range
    gives an empty Telemetry (len 0). Raises NotFoundError for an unknown spacecraft.
    """
    _check_range(from_unix, to_unix)
    _get_spacecraft(session, spacecraft_id)
    sub = _in_range(spacecraft_id, from_unix, to_unix).with_only_columns(Pass.id, Pass.start_unix)
    rows = session.execute(
        select(PassData.blob)
        .join(Pass, Pass.id == PassData.pass_id)
        .where(Pass.id.in_(select(sub.subquery().c.id)))
        .order_by(Pass.start_unix)
    ).scalars()
    parts = []
    for blob in rows:
        tm = decode_telemetry(bytes(blob))
        keep = np.ones(len(tm), dtype=bool)
        if from_unix is not None:
            keep &= tm.time_unix >= from_unix
        if to_unix is not None:
            keep &= tm.time_unix <= to_unix
        if not keep.all():
            tm = tm.select(keep)
        if len(tm):
            parts.append(tm if part is None else part(tm))
    if not parts:
        return empty_telemetry()
    return parts[0] if len(parts) == 1 else Telemetry.concatenate(parts)


def samples_json(tm: Telemetry) -> bytes:
    """The samples as one columnar JSON object in the upload format (times as Unix seconds;
    floats printed with round-trip precision, so re-uploading gives the same samples)."""
    doc: dict[str, Any] = {
        "time": tm.time_unix.tolist(),
        "bx": tm.b_nT[:, 0].tolist(),
        "by": tm.b_nT[:, 1].tolist(),
        "bz": tm.b_nT[:, 2].tolist(),
        "mode": tm.mode.tolist(),
    }
    if tm.quat_wxyz is not None:
        for i, c in enumerate(("qw", "qx", "qy", "qz")):
            doc[c] = tm.quat_wxyz[:, i].tolist()
    if tm.r_km is not None and tm.v_km_s is not None:
        for i, c in enumerate(("x", "y", "z")):
            doc[c] = tm.r_km[:, i].tolist()
        for i, c in enumerate(("vx", "vy", "vz")):
            doc[c] = tm.v_km_s[:, i].tolist()
    if tm.mtq is not None:
        doc["mtq"] = tm.mtq.astype(np.int8).tolist()
    if tm.temperature_C is not None:
        doc["temperature"] = tm.temperature_C.tolist()
    if tm.onboard_bias_nT is not None:
        for i, c in enumerate(("ob_x", "ob_y", "ob_z")):
            doc[c] = tm.onboard_bias_nT[:, i].tolist()
    return json.dumps(doc, separators=(",", ":"), allow_nan=False).encode("utf-8")
