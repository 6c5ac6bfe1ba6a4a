"""The column converter shared by the JSON, NPZ and Parquet readers.

A reader wraps its decoded columns in a :class:`ColumnSource` (how to turn one named column
into times, a mode dictionary or float64 numbers); :func:`convert_columns` runs the
conversions in column order, reports the row-major first cell problem of any column, then the
value checks (``checks.build``), naming the 1-based row and the column. The columns of a group
(``bx,by,bz``, the quaternion, the ephemeris, the onboard bias) are copied one at a time into
their (n, k) array as they are converted, so a source may free each column once it is read.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence

import numpy as np
from numpy.typing import NDArray

from calib_core import Telemetry

from .allocation import release
from .checks import Mode, Options, build, first_cell_error, stack_for
from .errors import CellError, PassValidationError


class ColumnSource(ABC):
    """One format's decoded columns, converted one at a time by name."""

    #: converters run side by side in this many threads (a source whose decoding releases
    #: the GIL, e.g. Parquet's reader; each converter reads only its own column)
    threads: int = 1

    @abstractmethod
    def time(self) -> NDArray[np.float64]:
        """The ``time`` column as float64 Unix seconds (raises CellError)."""

    @abstractmethod
    def mode(self) -> Mode:
        """The ``mode`` column as labels and codes (raises CellError)."""

    @abstractmethod
    def number(self, name: str) -> NDArray[np.float64]:
        """A numeric column (every other column) as float64 (raises CellError)."""


def convert_columns(names: Sequence[str], source: ColumnSource, opts: Options, n: int) -> Telemetry:
    """The Telemetry of ``n`` rows from the columns ``names`` of ``source``; raises
    PassValidationError naming the row (1-based) and the column of the first problem."""
    cols: dict[str, NDArray[np.float64]] = {}
    modes: list[Mode] = []
    stacks: dict[tuple[str, ...], NDArray[np.float64]] = {}

    def conv(name: str) -> Callable[[], None]:
        def run() -> None:
            if name == "time":
                cols["time"] = source.time()
            elif name == "mode":
                modes.append(source.mode())
            else:
                # a column of a group (bx, by, bz, ...) goes straight into its (n, k) array
                dest = stack_for(name, n, stacks)
                if dest is None:
                    cols[name] = source.number(name)
                else:
                    dest[:] = source.number(name)
                    cols[name] = dest
            release()

        return run

    threads = source.threads
    if threads > 1:  # the group arrays made before the converters run side by side
        for name in names:
            stack_for(name, n, stacks)
    try:
        first_cell_error([conv(name) for name in names], threads)
        return build(cols, modes[0], opts, n)
    except CellError as e:
        raise PassValidationError(e.message, row=e.index + 1, column=e.column) from None
