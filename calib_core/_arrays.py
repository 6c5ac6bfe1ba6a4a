"""The array type aliases used throughout: vectors are (N, 3) float64, masks (N,) bool."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

#: float64 arrays (times in Unix s, fields in nT, positions in km, ...)
FloatArray = NDArray[np.float64]
#: boolean masks and validity flags
BoolArray = NDArray[np.bool_]
