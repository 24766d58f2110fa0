"""Runs schemathesis-generated requests against one app and collects what breaks the rules.

The rules every app must keep, whatever the request: no 5xx (nor a ``/batch`` item that failed
with ``internal:``, a crash the batch answered as a 200; a model service's 502 ``model_output``,
the model's reply was unusable, is its documented answer, not a fault), only documented status codes, a
body and content type that match the documented response, and a 4xx for a request the schema
forbids. ``positive_data_acceptance`` is left out on purpose: a schema-valid body can still be
refused for its meaning (a page with no elements), and that 422 is the right answer.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import schemathesis
from fastapi import FastAPI
from hypothesis import HealthCheck, Phase, given, settings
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


@schemathesis.check
def no_internal_item_error(ctx: Any, response: Any, case: Any) -> bool | None:
    """A ``/batch`` answer is a 200 even when an item crashed; an item whose error is
    ``internal: ...`` (``services.http.item_error``: an unhandled exception) is a server error too."""
    if response.status_code != 200 or not case.operation.path.endswith("/batch"):
        return None
    try:
        body = response.json()
    except ValueError:
        return None
    results = body.get("results") if isinstance(body, dict) else None
    for i, item in enumerate(results or []):
        error = item.get("error") if isinstance(item, dict) else None
        if isinstance(error, str) and error.startswith("internal:"):
            raise AssertionError(f"{case.operation.label}: item {i} is a server error inside a 200: {error}")
    return None


@schemathesis.check
def not_a_server_fault(ctx: Any, response: Any, case: Any) -> bool | None:
    """``not_a_server_error``, except the model services' documented 502 for a reply the model made
    unusable (``kind: model_output``, e.g. a request whose ``max_tokens`` cuts the page off): the
    service worked, the model did not. Any other 5xx, and a 502 of another kind, still fails."""
    if response.status_code == 502:
        try:
            body = response.json()
        except ValueError:
            body = None
        if isinstance(body, dict) and body.get("kind") == "model_output":
            return None
    return not_a_server_error(ctx, response, case)


CHECKS = [
    not_a_server_fault,
    no_internal_item_error,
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


def fuzz(
    schema: Any, *, max_examples: int, headers: dict[str, str] | None = None, shrink: bool = True
) -> dict[str, str]:
    """Every operation's failures, as ``{operation: report}`` (empty when all rules held).

    Each operation gets its own derandomized Hypothesis run, so a run is the same on every
    machine and a failure is shrunk to a small request before it is reported (``shrink=False``:
    reported as found, for a test that only needs to know the fuzz finds a planted bug).
    """
    phases = list(Phase) if shrink else [p for p in Phase if p is not Phase.shrink]
    failures: dict[str, str] = {}
    for result in schema.get_all_operations():
        operation = result.ok()

        @given(case=operation.as_strategy())
        @settings(
            max_examples=max_examples,
            phases=phases,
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
        except (Exception, BaseExceptionGroup) as exc:  # schemathesis FailureGroup, or an app exception
            failures[operation.label] = f"{type(exc).__name__}: {exc}"
    return failures
