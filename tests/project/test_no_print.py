"""Output goes through logging: ``print`` is called only by the command-line modules, which write
the commands' output."""

from __future__ import annotations

import ast

from tests.helpers import ROOT

#: the modules that write a command's output to the terminal
CLI_MODULES = frozenset({"app/cli.py", "app/offline.py", "app/export_cli.py"})


def _print_calls(text: str) -> list[int]:
    """Line numbers of the calls to the builtin name ``print`` in a module's source."""
    return [
        node.lineno
        for node in ast.walk(ast.parse(text))
        if isinstance(node, ast.Call)
        and isinstance(node.func, ast.Name)
        and node.func.id == "print"
    ]


def _prints_outside_the_cli() -> list[str]:
    found = []
    for folder in ("app", "calib_core"):
        for p in sorted((ROOT / folder).rglob("*.py")):
            rel = p.relative_to(ROOT).as_posix()
            if rel in CLI_MODULES:
                continue
            found += [f"{rel}:{line}" for line in _print_calls(p.read_text(encoding="utf-8"))]
    return found


def test_print_only_in_the_command_line_modules() -> None:
    assert _prints_outside_the_cli() == []


def test_the_command_line_modules_exist() -> None:
    """Every allowed module exists (an entry left behind by a rename is removed)."""
    assert all((ROOT / rel).is_file() for rel in CLI_MODULES)


def test_the_check_finds_a_print_call() -> None:
    src = "import sys\n\ndef f() -> None:\n    x = 1\n    print(x, file=sys.stderr)\n"
    assert _print_calls(src) == [5]
    assert _print_calls("def f(log):\n    log.print('x')\n") == []
