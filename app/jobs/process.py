"""What ``magbias worker`` and ``magbias scheduler`` share as processes: settings, logging, the
database engine, and SIGTERM/SIGINT asking the role to stop."""

from __future__ import annotations

import logging
import signal
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from types import FrameType
from typing import Protocol, TypeVar

from sqlalchemy.orm import Session, sessionmaker

from app.settings import Settings


class Stoppable(Protocol):
    def stop(self) -> None: ...


R = TypeVar("R", bound=Stoppable)

_log = logging.getLogger("magbias.jobs")


@contextmanager
def role_process(build: Callable[[sessionmaker[Session], Settings], R]) -> Iterator[R]:
    """Set up the process, build the role, stop it on SIGTERM/SIGINT, dispose the engine."""
    from app.db.session import engine_for, make_sessionmaker
    from app.logging_setup import configure_logging
    from app.settings import get_settings

    settings = get_settings()
    configure_logging(settings.log_level, settings.log_json)
    engine = engine_for(settings)
    role = build(make_sessionmaker(engine), settings)

    def on_signal(signum: int, _frame: FrameType | None) -> None:
        _log.info("signal %s received", signal.Signals(signum).name)
        role.stop()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    try:
        yield role
    finally:
        engine.dispose()
