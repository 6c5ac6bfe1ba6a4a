"""Readable sizes: no module in app/ or calib_core/ over 600 lines, no function over 80."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MAX_MODULE_LINES = 600
MAX_FUNCTION_LINES = 80

#: still to be split; each entry is a module path, or "path:function"
KNOWN_EXCEPTIONS = frozenset(
    {
        "app/demo.py:seed_demo",
        "app/ui/plots.py:bias_history_svg",
    }
)


def _sources() -> list[tuple[str, str]]:
    return [
        (p.relative_to(ROOT).as_posix(), p.read_text(encoding="utf-8"))
        for folder in ("app", "calib_core")
        for p in sorted((ROOT / folder).rglob("*.py"))
    ]


def _oversized() -> list[str]:
    found = []
    for rel, text in _sources():
        lines = len(text.splitlines())
        if lines > MAX_MODULE_LINES:
            found.append(rel)
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                assert node.end_lineno is not None
                if node.end_lineno - node.lineno + 1 > MAX_FUNCTION_LINES:
                    found.append(f"{rel}:{node.name}")
    return found


def test_no_module_or_function_beyond_its_size_limit() -> None:
    new = sorted(set(_oversized()) - KNOWN_EXCEPTIONS)
    assert new == [], f"over {MAX_MODULE_LINES} lines (module) or {MAX_FUNCTION_LINES} (function)"


def test_known_exceptions_are_still_needed() -> None:
    """An exception that no longer applies is removed from the list."""
    stale = sorted(KNOWN_EXCEPTIONS - set(_oversized()))
    assert stale == []
