"""The OpenAPI document describes errors as they are answered, with examples: problem+json
everywhere but under /hapi, whose errors are HAPI status objects (HAPI 3.x, "Status Codes")."""

from __future__ import annotations

from pathlib import Path

from app.main import create_app
from app.settings import Settings


def test_every_documented_error_is_problem_json_with_an_example(tmp_path: Path) -> None:
    app = create_app(Settings(database_url=f"sqlite:///{tmp_path / 'o.db'}"))
    schema = app.openapi()
    checked = 0
    for path, ops in schema["paths"].items():
        for method, op in ops.items():
            for code, resp in op.get("responses", {}).items():
                if not code.startswith(("4", "5")):
                    continue
                content = resp.get("content", {})
                if path.startswith("/hapi"):
                    hapi = content["application/json"]["example"]
                    assert hapi["status"]["code"] >= 1400, (method, path, code)
                    checked += 1
                    continue
                assert "application/problem+json" in content, (method, path, code)
                assert "application/json" not in content, (method, path, code)
                assert "example" in content["application/problem+json"], (method, path, code)
                checked += 1
    assert checked > 30
