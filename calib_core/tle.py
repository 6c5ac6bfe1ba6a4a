"""Two-line element sets, parsed and checked with ``sgp4`` (OMM records: :mod:`calib_core.omm`)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import ClassVar

from sgp4.api import WGS72, Satrec

from .constants import SECONDS_PER_DAY, TWO_PI
from .timeutil import unix_to_iso

_JD_UNIX_EPOCH = 2440587.5


class TleError(ValueError):
    """A malformed TLE or OMM record; the message says which line and what is wrong."""


def tle_checksum(line: str) -> int:
    """Modulo-10 checksum of the first 68 characters (digits count, '-' counts 1)."""
    total = 0
    for ch in line[:68]:
        if ch.isdigit():
            total += int(ch)
        elif ch == "-":
            total += 1
    return total % 10


@dataclass(frozen=True)
class Tle:
    """One element set. ``epoch_unix`` is the element epoch (UTC, Unix seconds)."""

    line1: str
    line2: str
    satrec: Satrec
    name: str | None = None
    #: how results name this element set in ``ephemeris_sources`` (e.g. ``tle:12``, the
    #: service's record id); without it, ``<kind>:<catalogue number>@<epoch>``
    source: str | None = None

    KIND: ClassVar[str] = "tle"

    @property
    def label(self) -> str:
        return self.source or f"{self.KIND}:{self.norad_id}@{self.epoch_iso}"

    @property
    def norad_id(self) -> int:
        return int(self.satrec.satnum)

    @property
    def epoch_unix(self) -> float:
        # whole and fractional parts converted separately: their sum loses ~40 us
        whole = (self.satrec.jdsatepoch - _JD_UNIX_EPOCH) * SECONDS_PER_DAY
        return float(whole + self.satrec.jdsatepochF * SECONDS_PER_DAY)

    @property
    def epoch_iso(self) -> str:
        return unix_to_iso(self.epoch_unix)

    @property
    def mean_motion_rad_s(self) -> float:
        return float(self.satrec.no_kozai) / 60.0  # sgp4 stores rad/min

    @property
    def period_s(self) -> float:
        return TWO_PI / self.mean_motion_rad_s

    @property
    def inclination_deg(self) -> float:
        return float(self.satrec.inclo) * 180.0 / 3.141592653589793

    @property
    def eccentricity(self) -> float:
        return float(self.satrec.ecco)


def _check_line(line: str, number: int) -> str:
    s = line.rstrip("\r\n").rstrip()
    if len(s) != 69:
        raise TleError(f"TLE line {number} must be 69 characters, got {len(s)}")
    if not s.startswith(f"{number} "):
        raise TleError(f"TLE line {number} must start with '{number} '")
    if not s[68].isdigit():
        raise TleError(f"TLE line {number}: checksum character {s[68]!r} is not a digit")
    want = tle_checksum(s)
    if int(s[68]) != want:
        raise TleError(f"TLE line {number}: bad checksum {s[68]} (computed {want})")
    return s


def parse_tle(line1: str, line2: str, name: str | None = None) -> Tle:
    """Parse and validate a TLE (length, line numbers, checksums, catalogue numbers, fields)."""
    l1 = _check_line(line1, 1)
    l2 = _check_line(line2, 2)
    if l1[2:7] != l2[2:7]:
        raise TleError(
            f"TLE lines disagree on the catalogue number ({l1[2:7].strip()} vs {l2[2:7].strip()})"
        )
    try:
        sat = Satrec.twoline2rv(l1, l2, WGS72)
    except Exception as exc:  # sgp4 raises ValueError with a field description
        raise TleError(f"TLE could not be parsed: {exc}") from exc
    if sat.error != 0:
        raise TleError(f"TLE elements rejected by SGP4 (error code {sat.error})")
    if not (0.0 <= sat.ecco < 1.0) or sat.no_kozai <= 0:
        raise TleError("TLE elements out of range (eccentricity or mean motion)")
    return Tle(line1=l1, line2=l2, satrec=sat, name=name)


def parse_tle_text(text: str) -> list[Tle]:
    """All element sets in a TLE file (2-line or 3-line with a name line), in file order."""
    lines = [ln.rstrip() for ln in text.splitlines() if ln.strip()]
    out: list[Tle] = []
    i = 0
    name: str | None = None
    while i < len(lines):
        ln = lines[i]
        if ln.startswith("1 ") and i + 1 < len(lines) and lines[i + 1].startswith("2 "):
            out.append(parse_tle(ln, lines[i + 1], name))
            name = None
            i += 2
        elif not ln.startswith(("1 ", "2 ")):
            name = ln[2:].strip() if ln.startswith("0 ") else ln.strip()
            i += 1
        else:
            raise TleError(f"TLE file: line {i + 1} is not part of a complete line-1/line-2 pair")
    if not out:
        raise TleError("TLE file holds no element set")
    return out


def select_nearest(tles: Sequence[Tle], t_unix: float) -> Tle:
    """The element set whose epoch is nearest ``t_unix``."""
    if not tles:
        raise ValueError("no TLE given")
    return min(tles, key=lambda e: abs(e.epoch_unix - t_unix))
