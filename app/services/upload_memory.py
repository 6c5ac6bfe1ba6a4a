"""The process-wide budget of concurrent upload memory (``MAGBIAS_UPLOAD_MEMORY_BYTES``).

Every upload holds a :class:`Reservation` of its worst-case memory (the bound of
:func:`app.telemetry_io.memory_bound`: the body times the measured per-format multiple, or the
declared decoded size of a compressed body) for as long as it runs. A reservation that does not
fit next to the others is refused with 503 and ``Retry-After`` (:class:`UploadMemoryBusyError`)
instead of letting concurrent parses drive the process into an out-of-memory kill; one that
exceeds the whole budget can never fit and is refused with 413. Reservations only grow (a body
of unknown length reserves as it arrives) and are released in one step, in ``finally``.
"""

from __future__ import annotations

import contextlib
import os
import threading
from pathlib import Path
from types import TracebackType

from app.errors import PayloadTooLargeError, UploadMemoryBusyError

#: The default budget: 2 GiB, or half the memory the process may use when that is less.
DEFAULT_BUDGET_BYTES = 2 << 30
#: ``Retry-After`` of a refused upload (seconds): about the time a 10 Hz day takes to parse.
RETRY_AFTER_S = 5


def _memory_limit_bytes() -> int | None:
    """Physical memory, or the cgroup (v2) limit of the process when that is lower."""
    limits: list[int] = []
    with contextlib.suppress(ValueError, OSError, AttributeError):
        limits.append(os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    try:
        text = Path("/sys/fs/cgroup/memory.max").read_text().strip()
        if text.isdigit():
            limits.append(int(text))
    except OSError:
        pass
    return min(limits) if limits else None


def default_budget_bytes() -> int:
    """2 GiB, or half of :func:`_memory_limit_bytes` when that is smaller."""
    limit = _memory_limit_bytes()
    return DEFAULT_BUDGET_BYTES if limit is None else min(DEFAULT_BUDGET_BYTES, limit // 2)


class UploadMemoryBudget:
    """``total_bytes`` shared by the reservations of concurrent uploads (thread-safe)."""

    def __init__(self, total_bytes: int, *, retry_after_s: int = RETRY_AFTER_S) -> None:
        if total_bytes <= 0:
            raise ValueError("the upload memory budget must be positive")
        self.total_bytes = int(total_bytes)
        self.retry_after_s = retry_after_s
        self._held = 0
        self._lock = threading.Lock()

    @property
    def available_bytes(self) -> int:
        with self._lock:
            return self.total_bytes - self._held

    def reservation(self) -> Reservation:
        """An empty reservation; grow it with :meth:`Reservation.ensure`."""
        return Reservation(self)

    def _take(self, nbytes: int) -> None:
        with self._lock:
            if self._held + nbytes > self.total_bytes:
                free = self.total_bytes - self._held
                raise UploadMemoryBusyError(
                    f"concurrent uploads hold the upload memory budget: this upload needs "
                    f"{nbytes} more bytes, {max(free, 0)} of {self.total_bytes} are free "
                    "(MAGBIAS_UPLOAD_MEMORY_BYTES); retry later",
                    retry_after_s=self.retry_after_s,
                )
            self._held += nbytes

    def _give(self, nbytes: int) -> None:
        with self._lock:
            self._held -= nbytes


class Reservation:
    """The memory one upload holds from its budget; a context manager that releases it."""

    def __init__(self, budget: UploadMemoryBudget) -> None:
        self.budget = budget
        self.held_bytes = 0

    def ensure(self, nbytes: int) -> None:
        """Hold at least ``nbytes`` in all. Raises PayloadTooLargeError (413) when that exceeds
        the whole budget, UploadMemoryBusyError (503) when it does not fit now; the bytes held
        before stay held either way."""
        more = nbytes - self.held_bytes
        if more <= 0:
            return
        if nbytes > self.budget.total_bytes:
            raise PayloadTooLargeError(
                f"parsing this upload may take {nbytes} bytes of memory, more than the whole "
                f"upload memory budget of {self.budget.total_bytes} bytes "
                "(MAGBIAS_UPLOAD_MEMORY_BYTES); send a smaller pass"
            )
        self.budget._take(more)
        self.held_bytes = nbytes

    def release(self) -> None:
        held, self.held_bytes = self.held_bytes, 0
        if held:
            self.budget._give(held)

    def __enter__(self) -> Reservation:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.release()
