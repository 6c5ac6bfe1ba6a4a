"""Property-based fuzzing of the HTTP API from its own OpenAPI document (schemathesis).

:func:`fuzz` runs every operation of the app's OpenAPI with generated requests (valid ones
and, with ``negative``, ones that break the schema), with an admin key, and checks that no
answer is a 5xx and that every answer conforms to the documented schema. Used by
tests/service/test_fuzz_api.py (bounded for CI) and bench/fuzz_api.py (long runs).
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass, field
from typing import Any

import hypothesis
import hypothesis.errors
import schemathesis
from fastapi import FastAPI
from hypothesis import HealthCheck, Phase
from schemathesis import GenerationMode
from schemathesis.checks import not_a_server_error
from schemathesis.specs.openapi.checks import (
    content_type_conformance,
    response_schema_conformance,
    status_code_conformance,
)

#: seconds a generated request may take (an idle event stream is cut there)
READ_TIMEOUT_S = 2.0
#: generated requests per mode for an event stream: each idle one lasts READ_TIMEOUT_S
STREAM_EXAMPLES = 10

CHECKS = [
    not_a_server_error,
    response_schema_conformance,
    content_type_conformance,
    status_code_conformance,
]


@dataclass
class FuzzReport:
    cases: int = 0
    by_status: dict[int, int] = field(default_factory=dict)
    failures: list[str] = field(default_factory=list)

    @property
    def server_errors(self) -> int:
        return sum(n for s, n in self.by_status.items() if s >= 500)


def fuzz(
    app: FastAPI,
    headers: dict[str, str],
    *,
    examples_per_operation: int,
    keep_key: int,
    negative: bool = True,
    seed: int | None = 0,
) -> FuzzReport:
    """Fuzz every operation; returns the counts and every failed check (one line each).
    ``keep_key``: the id of the key in ``headers``, never revoked by the run."""
    schema = schemathesis.openapi.from_asgi("/openapi.json", app)
    report = FuzzReport()
    modes = [GenerationMode.POSITIVE] + ([GenerationMode.NEGATIVE] if negative else [])
    for result in schema.get_all_operations():
        operation = result.ok()
        examples = examples_per_operation
        if _is_event_stream(operation):
            examples = min(examples, STREAM_EXAMPLES)
        for mode in modes:
            # negative mode of an operation with nothing to break (no parameters): nothing to run
            with contextlib.suppress(hypothesis.errors.Unsatisfiable):
                _fuzz_operation(operation, mode, headers, examples, seed, report, keep_key)
    return report


def _is_event_stream(operation: Any) -> bool:
    """Whether the operation answers with server-sent events (it documents text/event-stream)."""
    responses = operation.definition.raw.get("responses", {})
    return any("text/event-stream" in (r.get("content") or {}) for r in responses.values())


def _fuzz_operation(
    operation: Any,
    mode: GenerationMode,
    headers: dict[str, str],
    examples: int,
    seed: int | None,
    report: FuzzReport,
    keep_key: int,
) -> None:
    @hypothesis.settings(
        max_examples=examples,
        deadline=None,
        database=None,
        derandomize=seed is not None,
        phases=[Phase.explicit, Phase.generate],
        suppress_health_check=list(HealthCheck),
    )
    @hypothesis.given(case=operation.as_strategy(generation_mode=mode))
    def run(case: Any) -> None:
        params = case.path_parameters or {}
        if operation.label == "DELETE /api/v1/keys/{key_id}" and params.get("key_id") == keep_key:
            params["key_id"] = keep_key + 1_000_000  # the fuzzer's own key stays usable
        try:
            # a read deadline: an event stream (GET /events) that sends no event would never
            # end; at the deadline schemathesis keeps what it sent and checks that
            response = case.call(headers=headers, timeout=READ_TIMEOUT_S)
        except Exception as exc:  # an unhandled error in the app: a client would get a 500
            report.cases += 1
            report.by_status[500] = report.by_status.get(500, 0) + 1
            report.failures.append(
                f"{operation.label} [{mode.value}] unhandled {type(exc).__name__}: "
                f"{str(exc)[:200]} (path {params}, query {case.query})"
            )
            return
        report.cases += 1
        report.by_status[response.status_code] = report.by_status.get(response.status_code, 0) + 1
        try:
            case.validate_response(response, checks=CHECKS)
        except (Exception, BaseExceptionGroup) as exc:  # collect all, keep generating
            first = " | ".join(str(exc).strip().splitlines()[:12])
            report.failures.append(
                f"{operation.label} [{mode.value}] {response.status_code}: {first}"
            )

    run()
