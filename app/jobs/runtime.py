"""The worker and the scheduler inside ``magbias serve`` (single-machine mode), as threads.

:func:`start_background` is called from the app's lifespan; the function it returns stops both
threads on shutdown (the current job gets ``MAGBIAS_WORKER_SHUTDOWN_GRACE_S`` to finish, else
it is released back to the queue).
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable

from app.db import queue
from app.db.session import engine_for, make_sessionmaker
from app.settings import Settings

from .scheduler import Scheduler
from .worker import Worker

_log = logging.getLogger("magbias.jobs")


def start_background(
    settings: Settings, *, worker: bool = True, scheduler: bool = True
) -> Callable[[], None]:
    """Start the in-process worker and/or scheduler threads; returns their stop function."""
    engine = engine_for(settings)
    factory = make_sessionmaker(engine)
    threads: list[threading.Thread] = []
    # woken by every job this process enqueues (queue.ENQUEUED); other workers poll
    w = Worker(factory, settings, wake=queue.ENQUEUED) if worker else None
    sc = Scheduler(factory, settings) if scheduler else None
    if w is not None:
        threads.append(threading.Thread(target=w.run, name="magbias-worker", daemon=True))
    if sc is not None:
        threads.append(threading.Thread(target=sc.run, name="magbias-scheduler", daemon=True))
    for t in threads:
        t.start()
    _log.info("background started", extra={"worker": w is not None, "scheduler": sc is not None})

    def stop() -> None:
        if sc is not None:
            sc.stop()
        if w is not None:
            w.stop()
        for t in threads:
            t.join(timeout=settings.worker_shutdown_grace_s + 10.0)
            if t.is_alive():
                _log.warning("%s did not stop in time", t.name)
        engine.dispose()

    return stop
