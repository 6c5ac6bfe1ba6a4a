"""A long fuzz run of the HTTP API (tests/fuzz_api.py) on SQLite or PostgreSQL.

    python bench/fuzz_api.py --examples 120                       # SQLite in a temp dir
    python bench/fuzz_api.py --examples 120 --postgres URL        # a fresh schema in URL

Prints the number of generated requests, the answers by status and every failed check
(5xx or an answer not conforming to the OpenAPI document)."""

from __future__ import annotations

import argparse
import contextlib
import shutil
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from app.db.migrate import upgrade_head  # noqa: E402
from tests.helpers.databases import postgres_schema_url  # noqa: E402
from tests.helpers.fuzz import fuzz  # noqa: E402
from tests.service.test_fuzz_api import seeded_app  # noqa: E402


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--examples", type=int, default=120, help="per operation and mode")
    p.add_argument("--postgres", default=None, metavar="URL")
    p.add_argument("--seed", type=int, default=None, help="derandomise with a fixed seed")
    args = p.parse_args()
    with contextlib.ExitStack() as stack:
        if args.postgres:
            url = stack.enter_context(postgres_schema_url(args.postgres))
        else:
            tmp = tempfile.mkdtemp(prefix="magbias-fuzz-")
            stack.callback(shutil.rmtree, tmp, True)
            url = f"sqlite:///{tmp}/fuzz.db"
            upgrade_head(url)
        app, admin, key_id = seeded_app(url)
        t0 = time.perf_counter()
        report = fuzz(
            app, admin, examples_per_operation=args.examples, keep_key=key_id, seed=args.seed
        )
        dt = time.perf_counter() - t0
        app.state.engine.dispose()
    backend = "postgresql" if args.postgres else "sqlite"
    print(f"{backend}: {report.cases} requests in {dt:.0f} s")
    print("by status:", dict(sorted(report.by_status.items())))
    print("5xx:", report.server_errors, "failed checks:", len(report.failures))
    for f in report.failures[:50]:
        print("  ", f)
    return 0 if report.server_errors == 0 and not report.failures else 1


if __name__ == "__main__":
    sys.exit(main())
