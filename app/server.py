"""``magbias serve``: migrate, make sure an admin key exists, run uvicorn.

``--workers N`` (N > 1) runs N HTTP processes (uvicorn's multi-process mode: a supervisor
that restarts a process that dies); the in-process job worker and scheduler then run once, in
the supervisor, not in the HTTP processes."""

from __future__ import annotations

import logging
import sys
from collections.abc import Callable

from fastapi import FastAPI
from sqlalchemy.exc import SQLAlchemyError

from app.settings import get_settings


def serve(
    host: str | None = None,
    port: int | None = None,
    worker: bool = True,
    scheduler: bool = True,
    migrate: bool = True,
    say: Callable[[str], None] = logging.getLogger("magbias").info,
    workers: int = 1,
) -> int:
    """Run the service; ``say`` shows the operator the bootstrap admin key and the address."""
    import uvicorn

    from app.db.migrate import upgrade_head
    from app.db.session import engine_for, make_sessionmaker, write_session
    from app.logging_setup import configure_logging
    from app.main import create_app
    from app.services.auth import BOOTSTRAP_KEY_FILE, ensure_bootstrap_admin
    from app.services.passes import warm_up

    settings = get_settings()
    configure_logging(settings.log_level, settings.log_json)
    host = host or settings.host
    port = port or settings.port
    if migrate:
        upgrade_head(settings.database_url)
    engine = engine_for(settings)
    key = None
    try:
        with write_session(make_sessionmaker(engine)) as session:
            key = ensure_bootstrap_admin(session)
    except SQLAlchemyError as exc:  # e.g. --no-migrate on an empty database: /readyz says so
        logging.getLogger("magbias").error("could not check for an admin API key: %s", exc)
    finally:
        engine.dispose()
    if key is not None:
        say(
            f"No admin API key existed: created 'bootstrap-admin' (also written to "
            f"./{BOOTSTRAP_KEY_FILE}, mode 0600). It is shown only once:"
        )
        say(f"MAGBIAS ADMIN KEY: {key}")
    from app.demo import seed_demo_on_start

    seed_demo_on_start(settings, say=say)
    say(f"magbias listening on http://{host}:{port} (dashboard at /ui, API docs at /docs)")
    if workers > 1:
        return _serve_processes(host, port, workers, worker=worker, scheduler=scheduler)
    app = create_app(settings, worker=worker, scheduler=scheduler)
    warm_up()  # ~0.2 s now instead of on the first upload
    uvicorn.run(app, host=host, port=port, log_config=None, access_log=False)
    sys.stdout.flush()
    return 0


def http_app() -> FastAPI:
    """The app of one HTTP process of ``--workers N`` (no job worker, no scheduler)."""
    from app.logging_setup import configure_logging
    from app.main import create_app
    from app.services.passes import warm_up

    settings = get_settings()
    configure_logging(settings.log_level, settings.log_json)
    app = create_app(settings)
    warm_up()
    return app


def _serve_processes(host: str, port: int, n: int, *, worker: bool, scheduler: bool) -> int:
    """uvicorn with ``n`` processes running :func:`http_app`; the job worker and the
    scheduler (when asked for) run here in the supervisor, once for the whole server."""
    import uvicorn

    from app.jobs.runtime import start_background

    stop = start_background(get_settings(), worker=worker, scheduler=scheduler)
    try:
        uvicorn.run(
            "app.server:http_app",
            factory=True,
            host=host,
            port=port,
            workers=n,
            log_config=None,
            access_log=False,
        )
    finally:
        stop()
    sys.stdout.flush()
    return 0
