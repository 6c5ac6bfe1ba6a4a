"""Block means for the companion estimators (``twostep``, ``attitude_ls``) and orbit-long batches.

Candidate samples are split into single-mode, gap-free *stretches*; inside each, samples are
averaged over consecutive cells of ``1 / max_rate_Hz`` seconds, so a block never spans a gap or
a mode change. Why this leaves the estimate unchanged: docs/methods_derivations.md,
"Decimation by block averaging". Times are Unix seconds; arrays are indexed by sample (N) or by
block (K).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ._arrays import BoolArray, FloatArray
from .ephemeris import orbital_period_s

IntArray = NDArray[np.intp]


@dataclass(frozen=True)
class Blocks:
    """Block-averaging plan over the candidate samples (see this module's docstring)."""

    index: IntArray  # (M,) candidate samples in time order
    starts: IntArray  # (K,) position in ``index`` of each block's first sample
    count: NDArray[np.int64]  # (K,) samples per block
    t_unix: FloatArray  # (K,) mean sample time per block, Unix s
    mode: NDArray[np.str_]  # (K,) attitude mode of each block
    stretch: IntArray  # (K,) stretch number of each block
    block_s: float  # block length, s
    sample_step_s: float  # median spacing of consecutive candidate samples, s (0 if < 2)
    first_unix: float  # first and last candidate sample times, Unix s (NaN if none)
    last_unix: float

    def __len__(self) -> int:
        return int(self.starts.size)

    def mean(self, a: NDArray[np.float64]) -> FloatArray:
        """Block means of a per-sample array (N, ...) -> (K, ...)."""
        if len(self) == 0:
            return np.zeros((0, *a.shape[1:]))
        s = np.add.reduceat(a[self.index], self.starts, axis=0)
        c = self.count.reshape((-1,) + (1,) * (s.ndim - 1))
        return np.asarray(s / c, dtype=np.float64)

    def take(self, keep: BoolArray, t_unix: FloatArray) -> Blocks:
        """The blocks ``keep`` (K,) with their samples only; ``t_unix`` (N,), the sample
        times, gives the first and last sample times of what is kept."""
        index = self.index[np.repeat(keep, self.count)]
        count = self.count[keep]
        starts = (np.cumsum(count) - count).astype(np.intp)
        return Blocks(
            index=index,
            starts=starts,
            count=count,
            t_unix=self.t_unix[keep],
            mode=self.mode[keep],
            stretch=self.stretch[keep],
            block_s=self.block_s,
            sample_step_s=self.sample_step_s,
            first_unix=float(t_unix[index[0]]) if index.size else float("nan"),
            last_unix=float(t_unix[index[-1]]) if index.size else float("nan"),
        )


def make_blocks(
    t_unix: FloatArray,
    mode: NDArray[np.str_],
    candidate: BoolArray,
    max_rate_Hz: float,
    mode_run: NDArray[np.int64] | None = None,
) -> Blocks:
    """Plan block means of at most ``max_rate_Hz`` inside single-mode, gap-free stretches.

    ``mode_run`` (N,): a number per run of a mode, equal between mode changes
    (:attr:`calib_core.context.Context.mode_run`); made from ``mode`` when not given."""
    if not (np.isfinite(max_rate_Hz) and max_rate_Hz > 0):
        raise ValueError(f"max_rate_Hz must be a positive number, got {max_rate_Hz!r}")
    block_s = 1.0 / float(max_rate_Hz)
    if mode_run is None:
        change = np.zeros(t_unix.size, dtype=np.int64)
        change[1:] = mode[1:] != mode[:-1]
        mode_run = np.cumsum(change)
    idx = np.flatnonzero(candidate)
    if idx.size == 0:
        empty = np.zeros(0, dtype=np.intp)
        return Blocks(
            index=empty,
            starts=empty,
            count=np.zeros(0, dtype=np.int64),
            t_unix=np.zeros(0),
            mode=np.zeros(0, dtype=np.str_),
            stretch=empty,
            block_s=block_s,
            sample_step_s=0.0,
            first_unix=float("nan"),
            last_unix=float("nan"),
        )
    t = t_unix[idx]
    dt = np.diff(t)
    brk = np.ones(idx.size, dtype=bool)
    brk[1:] = (mode_run[idx[1:]] != mode_run[idx[:-1]]) | (dt > block_s)
    stretch = np.cumsum(brk) - 1
    t_first = t[np.flatnonzero(brk)][stretch]
    cell = np.floor((t - t_first) / block_s).astype(np.int64)
    new_block = brk.copy()
    new_block[1:] |= cell[1:] != cell[:-1]
    starts = np.flatnonzero(new_block).astype(np.intp)
    count = np.diff(np.append(starts, idx.size)).astype(np.int64)
    t_mean = np.add.reduceat(t, starts) / count
    return Blocks(
        index=idx.astype(np.intp),
        starts=starts,
        count=count,
        t_unix=np.asarray(t_mean, dtype=np.float64),
        mode=np.asarray(mode[idx[starts]], dtype=np.str_),
        stretch=stretch[starts].astype(np.intp),
        block_s=block_s,
        sample_step_s=float(np.median(dt)) if dt.size else 0.0,
        first_unix=float(t[0]),
        last_unix=float(t[-1]),
    )


def block_rate(values: FloatArray, blocks: Blocks) -> FloatArray:
    """(K, 3) time derivative of block means (per second): central differences between
    neighbouring blocks of the same mode at most ``max(2 block, 3 sample steps)`` apart,
    one-sided where only one neighbour is, 0 for an isolated block."""
    K = len(blocks)
    k = np.arange(K)
    near = max(2.0 * blocks.block_s, 3.0 * blocks.sample_step_s)
    same = (blocks.mode[1:] == blocks.mode[:-1]) & (np.diff(blocks.t_unix) <= near)
    prev = np.where(np.r_[False, same], k - 1, k)
    nxt = np.where(np.r_[same, False], k + 1, k)
    dt = blocks.t_unix[nxt] - blocks.t_unix[prev]
    rate = (values[nxt] - values[prev]) / np.where(dt > 0, dt, 1.0)[:, None]
    return np.asarray(np.where((dt > 0)[:, None], rate, 0.0), dtype=np.float64)


def orbit_period_s(r_km: FloatArray, v_km_s: FloatArray, index: IntArray) -> float:
    """Median osculating period of the samples ``index`` (s), from at most ~1,000 of them."""
    if index.size == 0:
        return float("nan")
    pick = index[:: max(1, index.size // 1000)]
    period = orbital_period_s(r_km[pick], v_km_s[pick])
    return float(np.nanmedian(period))


def cluster_ids(t_unix: FloatArray, period_s: float) -> IntArray:
    """Orbit-long batch number of each time (consecutive, from 0)."""
    if t_unix.size == 0:
        return np.zeros(0, dtype=np.intp)
    raw = np.floor((t_unix - t_unix.min()) / period_s).astype(np.intp)
    _, ids = np.unique(raw, return_inverse=True)
    return np.asarray(ids.reshape(-1), dtype=np.intp)
