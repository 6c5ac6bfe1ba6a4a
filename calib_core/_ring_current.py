"""The uniform ring-current field co-estimated by ``twostep`` and ``attitude_ls``.

Model: ``q * d``, one scalar q (nT) per estimate along the geomagnetic dipole axis d (TEME unit
vector to the north geomagnetic pole, from the IGRF-14 degree-1 coefficients), with a weak
physical prior ``RING_CURRENT_PRIOR_NT``. Why it is needed and when it is separable from the
bias: docs/methods_derivations.md, "The ring-current field".
"""

from __future__ import annotations

import numpy as np

from ._arrays import FloatArray
from ._blocks import Blocks
from .frames import ecef_to_teme
from .igrf import dipole_axis_ecef

#: a-priori 1-sigma of the co-estimated ring-current field q (nT): weak but physical. Quiet
#: time gives about -10 to -30 nT; storms reach Dst ~ -100 to -300 nT (Gonzalez et al. 1994,
#: J. Geophys. Res. 99(A4), 5771). It only bounds q where the data cannot separate it.
RING_CURRENT_PRIOR_NT = 100.0


def ring_current_axis_teme(t_unix: FloatArray, epoch_unix: float) -> FloatArray:
    """Unit vectors (N, 3), TEME, of the geomagnetic dipole axis (to the north geomagnetic pole).

    The axis is taken in ECEF from the IGRF-14 degree-1 coefficients at ``epoch_unix`` (it moves
    ~0.05 deg/yr) and rotated to TEME at each time by the GMST angle. The co-estimated uniform
    ring-current field is ``q * axis``: q < 0 (nT) for a ring current, whose field at LEO is
    nearly uniform and points along the dipole moment, i.e. southward (the field the Dst index
    measures at low-latitude observatories; Olsen et al. 2005, Geophys. J. Int. 163(3), 1094).
    """
    axis = dipole_axis_ecef(epoch_unix)
    return np.asarray(ecef_to_teme(axis, t_unix), dtype=np.float64).reshape(-1, 3)


def ring_current_axis_by_block(blocks: Blocks) -> FloatArray:
    """(K, 3) dipole axis (TEME) at each block's mean time, at the epoch of the data's mid-time,
    taken for every sample of the block: in a 5 s block the axis turns by < 0.004 deg, so a block
    mean of a product with it changes by < 1e-3 nT."""
    if len(blocks) == 0:
        return np.zeros((0, 3))
    epoch = 0.5 * (blocks.first_unix + blocks.last_unix)
    return ring_current_axis_teme(blocks.t_unix, epoch)
