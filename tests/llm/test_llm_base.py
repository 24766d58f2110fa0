"""The shared interface: constraints, response parsing, token apportioning and backend selection."""

from __future__ import annotations

import pytest

from common.llm import (
    BackendSettings,
    Constraint,
    LLMBackend,
    LLMError,
    LLMRequestError,
    OpenAIBackend,
    ScriptedBackend,
    build_backend,
)
from common.llm.openai_backend import apportion, parse_chat_response


@pytest.mark.parametrize(
    ("constraint", "body"),
    [
        (Constraint(regex=r"click \[\d+\]"), {"regex": r"click \[\d+\]"}),
        (Constraint(choice=["a", "b"]), {"choice": ["a", "b"]}),
        (Constraint(json_schema={"type": "object"}), {"json": {"type": "object"}}),
    ],
)
def test_constraint_round_trips_through_structured_outputs(constraint, body) -> None:
    assert constraint.to_structured_outputs() == body
    assert Constraint.from_structured_outputs(body) == constraint


@pytest.mark.parametrize(
    ("kwargs", "problem"),
    [({}, "exactly one"), ({"regex": "a", "choice": ["a"]}, "exactly one"), ({"choice": []}, "non-empty")],
)
def test_a_constraint_needs_exactly_one_valid_kind(kwargs, problem) -> None:
    with pytest.raises(LLMRequestError, match=problem):
        Constraint(**kwargs)


def test_unknown_structured_outputs_keys_are_refused_not_ignored() -> None:
    with pytest.raises(LLMRequestError, match=r"unsupported structured_outputs keys \['grammar'\]"):
        Constraint.from_structured_outputs({"grammar": "root ::= 'a'"})


@pytest.mark.parametrize(
    ("total", "weights", "parts"),
    [(10, [1, 1], [5, 5]), (7, [10, 0, 4], [5, 0, 2]), (5, [0, 0], [3, 2]), (3, [1, 1, 1, 1], [1, 1, 1, 0])],
)
def test_apportion_sums_to_the_total_in_proportion(total, weights, parts) -> None:
    assert apportion(total, weights) == parts
    assert sum(apportion(total, weights)) == total


def test_parse_chat_response_orders_choices_and_reads_usage() -> None:
    data = {
        "model": "m",
        "choices": [
            {"index": 1, "message": {"content": "go_back"}, "finish_reason": "stop"},
            {"index": 0, "message": {"content": "click [1]"}, "finish_reason": "length"},
        ],
        "usage": {"prompt_tokens": 20, "completion_tokens": 16, "total_tokens": 36},
    }
    generation = parse_chat_response(data, fallback_model="x")
    assert generation.texts == ["click [1]", "go_back"]
    assert [c.finish_reason for c in generation.completions] == ["length", "stop"]
    assert [c.completion_tokens for c in generation.completions] == [9, 7]
    assert (generation.prompt_tokens, generation.completion_tokens, generation.model) == (20, 16, "m")


@pytest.mark.parametrize(
    "data",
    [
        {"choices": []},
        {"usage": {"prompt_tokens": 1, "completion_tokens": 1}},
        "text",
        {"choices": [1], "usage": {}},
    ],
)
def test_malformed_responses_are_llm_errors(data) -> None:
    with pytest.raises(LLMError, match="malformed chat-completions response"):
        parse_chat_response(data, fallback_model="x")


def test_every_backend_satisfies_the_protocol(tiny_backend) -> None:
    backends = [ScriptedBackend(["x"]), OpenAIBackend("http://127.0.0.1:1/v1", "m"), tiny_backend]
    assert all(isinstance(b, LLMBackend) for b in backends)
    assert [b.name for b in backends] == ["scripted", "openai", "transformers"]


@pytest.mark.parametrize(
    ("settings", "problem"),
    [
        (BackendSettings(backend="scripted"), "needs settings.script"),
        (BackendSettings(backend="transformers"), "needs settings.model_path"),
    ],
)
def test_build_backend_names_missing_settings(settings, problem) -> None:
    with pytest.raises(LLMError, match=problem):
        build_backend(settings)


def test_build_backend_builds_the_transformers_backend(tiny_checkpoint) -> None:
    backend = build_backend(
        BackendSettings(backend="transformers", model="tiny", model_path=str(tiny_checkpoint), device="cpu")
    )
    assert (backend.name, backend.model, backend.device) == ("transformers", "tiny", "cpu")
