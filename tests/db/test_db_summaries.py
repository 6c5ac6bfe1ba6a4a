"""Migration 0013 (pass_summaries) goes down to 0012 and up again on SQLite and PostgreSQL,
keeping the passes; a pass stored at 0012 has no summary until the backfill."""

from __future__ import annotations

import numpy as np
from alembic import command
from sqlalchemy import inspect, select

from app.db.migrate import alembic_config, upgrade_head
from app.db.models import Pass, Spacecraft
from app.db.session import make_engine, make_sessionmaker, write_session
from app.db.summary_models import PassSummary
from app.services import passes as pass_svc
from app.services import summaries
from app.storage.codec import content_hash, encode_telemetry
from tests.helpers.factories import make_telemetry


def test_migration_down_to_0012_and_up_again(db_url: str) -> None:
    engine = make_engine(db_url)
    factory = make_sessionmaker(engine)
    try:
        with write_session(factory) as s:
            sc = Spacecraft(name="MIG-13", norad_id=1, config={"sensor_range_nT": 65000.0})
            s.add(sc)
            s.commit()
            sc_id = int(sc.id)
        tm = make_telemetry(n=300, step_s=30.0, seed=2)
        pass_svc.store_pass(
            factory, sc_id, pass_svc.PreparedPass(tm, encode_telemetry(tm), content_hash(tm))
        )
        engine.dispose()
        command.downgrade(alembic_config(db_url), "0012")
        tables = set(inspect(engine).get_table_names())
        assert "pass_summaries" not in tables and "passes" in tables
        engine.dispose()
        upgrade_head(db_url)
        with factory() as s:
            assert s.execute(select(PassSummary)).first() is None
            assert len(s.execute(select(Pass.id)).all()) == 1
        assert summaries.rebuild(factory) == (1, 0)
        with factory() as s:
            rows = s.execute(select(PassSummary).order_by(PassSummary.level_s)).scalars().all()
            assert [r.level_s for r in rows] == list(summaries.LEVELS_S)
            tiles = np.frombuffer(rows[0].data, dtype=summaries.TILE_DTYPE)
            assert int(tiles["count"].sum()) == 300
    finally:
        engine.dispose()
