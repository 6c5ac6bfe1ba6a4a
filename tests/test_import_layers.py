"""The import contracts of pyproject.toml ([tool.importlinter]) hold: app's layers import only
downwards (app/__init__.py), no package has an import cycle between its modules, and calib_core
imports neither the service nor a web or database library."""

from __future__ import annotations

import pytest
from importlinter.cli import lint_imports

from tests.conftest import ROOT


def test_import_contracts_are_kept(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(ROOT)
    code = lint_imports(config_filename=str(ROOT / "pyproject.toml"), no_cache=True, no_logo=True)
    out = capsys.readouterr().out
    assert "Contracts: 3 kept, 0 broken." in out, out
    assert code == 0, out
