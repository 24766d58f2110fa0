"""Runs schemathesis-generated requests against one app and collects what breaks the rules.

The rules every app must keep, whatever the request: no 5xx, only documented status codes, a
body and content type that match the documented response, and a 4xx for a request the schema
forbids. ``positive_data_acceptance`` is left out on purpose: a schema-valid body can still be
refused for its meaning (a page with no elements), and that 422 is the right answer.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import schemathesis
from fastapi import FastAPI
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from schemathesis import GenerationMode
from schemathesis.checks import not_a_server_error
from schemathesis.specs.openapi.checks import (
    content_type_conformance,
    negative_data_rejection,
    response_headers_conformance,
    response_schema_conformance,
    status_code_conformance,
)

from tests.fuzz.strategies import edgy_params, realistic

CHECKS = [
    not_a_server_error,
    status_code_conformance,
    content_type_conformance,
    response_headers_conformance,
    response_schema_conformance,
    negative_data_rejection,
]


def load_schema(
    app: FastAPI,
    *,
    model: str | None = None,
    path_values: Callable[[], list[str]] | None = None,
) -> Any:
    """The app's OpenAPI schema, generating both valid and invalid requests.

    Bodies are sometimes made realistic (``strategies.realistic``) so they get past the page
    check, and query values swapped for edge cases (``strategies.edgy``); ``path_values`` (e.g.
    the ids of jobs that exist) sometimes replace path parameters so the routes of one job are
    reached past their 404.
    """
    schema = schemathesis.openapi.from_asgi("/openapi.json", app)
    schema.config.generation.update(modes=[GenerationMode.POSITIVE, GenerationMode.NEGATIVE])
    schema.hook("flatmap_body")(lambda _context, body: realistic(body, model))
    schema.hook("flatmap_query")(lambda _context, query: edgy_params(query))
    if path_values is not None:

        def known_ids(_context: Any, params: dict[str, Any]) -> st.SearchStrategy[dict[str, Any]]:
            values = path_values()
            if not params or not values:
                return st.just(params)
            return st.just(params) | st.sampled_from(values).map(lambda v: dict.fromkeys(params, v))

        schema.hook("flatmap_path_parameters")(known_ids)
    return schema


def fuzz(schema: Any, *, max_examples: int, headers: dict[str, str] | None = None) -> dict[str, str]:
    """Every operation's failures, as ``{operation: report}`` (empty when all rules held).

    Each operation gets its own derandomized Hypothesis run, so a run is the same on every
    machine and a failure is shrunk to a small request before it is reported.
    """
    failures: dict[str, str] = {}
    for result in schema.get_all_operations():
        operation = result.ok()

        @given(case=operation.as_strategy())
        @settings(
            max_examples=max_examples,
            derandomize=True,
            database=None,
            deadline=None,
            suppress_health_check=list(HealthCheck),
            print_blob=False,
        )
        def check(case: Any) -> None:
            case.call_and_validate(headers=headers, checks=CHECKS)

        try:
            check()
        except Exception as exc:  # schemathesis' FailureGroup, or an exception the app raised
            failures[operation.label] = f"{type(exc).__name__}: {exc}"
    return failures
