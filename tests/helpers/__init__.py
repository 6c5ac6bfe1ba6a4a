"""Helpers shared by the test tiers (import them from here, not from conftest)."""

from __future__ import annotations

import os
from pathlib import Path

#: the repository root
ROOT = Path(__file__).resolve().parents[2]
#: PostgreSQL server URL of the PostgreSQL variants (unset: they are skipped)
PG_URL = os.environ.get("MAGBIAS_TEST_POSTGRES_URL")
