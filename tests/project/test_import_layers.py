"""The import contracts of pyproject.toml ([tool.importlinter]) hold: app's layers import only
downwards (app/__init__.py), no package has an import cycle between its modules, and calib_core
imports neither the service nor a web or database library.

import-linter runs in a process of its own: it imports and configures logging and analyses
every module, which must not leak into the other tests of the session."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from tests.helpers import ROOT

#: the ``lint-imports`` command of the environment running the tests
LINT_IMPORTS = str(Path(sys.executable).parent / "lint-imports")


def test_import_contracts_are_kept() -> None:
    p = subprocess.run(
        [LINT_IMPORTS, "--no-cache"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert "Contracts: 3 kept, 0 broken." in p.stdout, p.stdout + p.stderr
    assert p.returncode == 0, p.stdout + p.stderr
