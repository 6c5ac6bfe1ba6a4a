"""calib_core's public face: ``calib_core.__all__`` is what callers use; the service imports the
library only through it, and benchmarks and tests take the exported names from it."""

from __future__ import annotations

import ast

import calib_core
from tests.helpers import ROOT

#: modules allowed to import calib_core's submodules directly (none)
KNOWN_EXCEPTIONS: tuple[str, ...] = ()


def _calib_core_imports(folder: str) -> list[tuple[str, str, list[str]]]:
    """(file:line, module, imported names) of every ``calib_core.<module>`` import."""
    found = []
    for path in sorted((ROOT / folder).rglob("*.py")):
        rel = path.relative_to(ROOT).as_posix()
        if rel.startswith(KNOWN_EXCEPTIONS):
            continue
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ImportFrom) and node.level == 0:
                mod, names = node.module or "", [a.name for a in node.names]
            elif isinstance(node, ast.Import):
                mod, names = next((a.name for a in node.names), ""), []
            else:
                continue
            if mod.startswith("calib_core."):
                found.append((f"{rel}:{node.lineno}", mod, names))
    return found


def test_every_exported_name_exists_and_is_public() -> None:
    assert calib_core.__all__, "calib_core exports nothing"
    missing = [n for n in calib_core.__all__ if not hasattr(calib_core, n)]
    assert missing == []
    assert [n for n in calib_core.__all__ if n.startswith("_")] == []
    assert len(set(calib_core.__all__)) == len(calib_core.__all__)


def test_callers_use_the_documented_entry_points() -> None:
    for name in (
        "estimate",
        "estimate_all",
        "Comparison",
        "EstimationConfig",
        "EstimateResult",
        "Telemetry",
        "parse_tle",
        "parse_tle_text",
        "Tle",
        "TleError",
        "simulate",
        "EstimationInputError",
        "iso_to_unix",
        "unix_to_iso",
    ):
        assert name in calib_core.__all__, name


def test_the_service_imports_calib_core_only_through_its_public_names() -> None:
    offending = [f"{where} {mod}" for where, mod, _ in _calib_core_imports("app")]
    assert offending == [], "import these names from calib_core:\n" + "\n".join(offending)


def test_benchmarks_and_tests_take_exported_names_from_calib_core() -> None:
    """Internals (a module's helpers, private modules) may be imported where they are measured
    or tested; a name calib_core exports is imported from calib_core."""
    public = set(calib_core.__all__)
    offending = [
        f"{where} {mod}: {sorted(public.intersection(names))}"
        for folder in ("bench", "tests")
        for where, mod, names in _calib_core_imports(folder)
        if public.intersection(names)
    ]
    assert offending == [], "\n".join(offending)
