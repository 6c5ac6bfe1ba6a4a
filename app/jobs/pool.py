"""Worker processes and their BLAS threads.

Each estimation job is numpy/scipy work that OpenBLAS (or MKL) and calib_core's IGRF
synthesis would spread over every core. Several workers on one machine then oversubscribe the
cores and run slower together than one alone, so each worker process limits its BLAS pools
and IGRF threads (``MAGBIAS_WORKER_BLAS_THREADS``, default 1) and a machine runs about one
worker per core (``magbias worker --concurrency N``).
"""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import sys
import time
from types import FrameType
from typing import Any

_log = logging.getLogger("magbias.jobs")

#: the variables BLAS and OpenMP libraries read when they load (set for child processes)
BLAS_ENV = (
    "OPENBLAS_NUM_THREADS",
    "OMP_NUM_THREADS",
    "MKL_NUM_THREADS",
    "BLIS_NUM_THREADS",
    "VECLIB_MAXIMUM_THREADS",
    "NUMEXPR_NUM_THREADS",
)


def limit_blas_threads(n: int) -> list[dict[str, Any]]:
    """Limit the BLAS and OpenMP thread pools of this process to ``n`` threads (threadpoolctl),
    and calib_core's own IGRF threads with them; returns the pools as threadpoolctl sees them
    afterwards."""
    import numpy  # noqa: F401  (load the BLAS numpy links before limiting it)
    from threadpoolctl import threadpool_info, threadpool_limits

    from calib_core import set_igrf_threads

    threadpool_limits(limits=n)
    set_igrf_threads(n)
    pools: list[dict[str, Any]] = threadpool_info()
    _log.info(
        "BLAS threads limited to %d: %s",
        n,
        ", ".join(f"{p.get('internal_api')}={p.get('num_threads')}" for p in pools) or "none",
    )
    return pools


def child_env(blas_threads: int) -> dict[str, str]:
    """The environment of a worker child: BLAS pools sized before the libraries load."""
    return {**os.environ, **dict.fromkeys(BLAS_ENV, str(blas_threads))}


def run_worker_pool(concurrency: int, *, once: bool, blas_threads: int) -> int:
    """``magbias worker --concurrency N`` (N > 1): run N worker processes and wait for them;
    SIGTERM/SIGINT is passed on to each (they finish or release their job). Returns the
    worst exit status."""
    cmd = [sys.executable, "-m", "app.cli", "worker", *(["--once"] if once else [])]
    env = child_env(blas_threads)
    children = [subprocess.Popen(cmd, env=env) for _ in range(concurrency)]
    _log.info("started %d worker processes: %s", concurrency, [c.pid for c in children])

    def forward(signum: int, _frame: FrameType | None) -> None:
        for c in children:
            if c.poll() is None:
                c.send_signal(signum)

    signal.signal(signal.SIGTERM, forward)
    signal.signal(signal.SIGINT, forward)
    while any(c.poll() is None for c in children):
        time.sleep(0.2)
    return max(abs(int(c.returncode or 0)) for c in children)
