"""The scripted backend: every reply source the settings can name, token counting, stop, max_tokens."""

from __future__ import annotations

import json
import sys
import types

import pytest

from common.llm import BackendSettings, LLMError, LLMRequestError, ScriptedBackend, build_backend

pytestmark = pytest.mark.anyio


async def test_reply_list_is_cycled_across_calls_n_at_a_time(messages) -> None:
    backend = ScriptedBackend(["click [1]", "go_back", "scroll [down]"])
    first = await backend.generate(messages, n=2)
    second = await backend.generate(messages, n=2)
    assert first.texts == ["click [1]", "go_back"]
    assert second.texts == ["scroll [down]", "click [1]"]


async def test_tokens_are_whitespace_words_and_latency_is_reported(messages) -> None:
    backend = ScriptedBackend(["type [164] [hello world] [1]"], model="demo")
    generation = await backend.generate(messages, n=1)
    expected_prompt = sum(len(m["content"].split()) for m in messages)
    assert generation.prompt_tokens == expected_prompt
    assert generation.completions[0].completion_tokens == 5  # "[hello" and "world]" are two words
    assert generation.completion_tokens == 5
    assert generation.latency_s >= 0.0
    assert generation.model == "demo"


async def test_function_receives_messages_n_seed_and_temperature(messages) -> None:
    seen = {}

    def reply(msgs, *, n, seed, temperature):
        seen.update(n=n, seed=seed, temperature=temperature, last=msgs[-1]["content"])
        return [f"stop [{seed}-{i}]" for i in range(n)]

    backend = ScriptedBackend(reply)
    generation = await backend.generate(messages, n=3, seed=7, temperature=0.5)
    assert generation.texts == ["stop [7-0]", "stop [7-1]", "stop [7-2]"]
    assert seen == {"n": 3, "seed": 7, "temperature": 0.5, "last": messages[-1]["content"]}
    assert backend.calls == [messages]


async def test_stop_cuts_before_the_stop_string_and_max_tokens_truncates(messages) -> None:
    backend = ScriptedBackend(["click [12]\nObservation: more text here"])
    stopped = await backend.generate(messages, stop=["\nObservation"])
    assert stopped.completions[0].text == "click [12]"
    assert stopped.completions[0].finish_reason == "stop"
    cut = await backend.generate(messages, max_tokens=3)
    assert cut.completions[0].text == "click [12]\nObservation:"
    assert cut.completions[0].finish_reason == "length"
    assert cut.completions[0].completion_tokens == 3


async def test_json_replies_file(tmp_path, messages) -> None:
    path = tmp_path / "replies.json"
    path.write_text(json.dumps({"replies": ["a", "b"]}))
    backend = build_backend(BackendSettings(backend="scripted", script=str(path)))
    assert (await backend.generate(messages, n=3)).texts == ["a", "b", "a"]


async def test_json_rules_first_match_wins_list_replies_cycle_and_default(tmp_path, messages) -> None:
    path = tmp_path / "rules.json"
    path.write_text(
        json.dumps(
            {
                "rules": [
                    {"contains": "My Account", "reply": ["click [12]", "hover [12]"]},
                    {"contains": "localhost", "reply": "never reached"},
                ],
                "default": "stop []",
            }
        )
    )
    backend = ScriptedBackend.from_script(str(path))
    assert (await backend.generate(messages, n=3)).texts == ["click [12]", "hover [12]", "click [12]"]
    other = [{"role": "user", "content": "an unrelated page"}]
    assert (await backend.generate(other)).texts == ["stop []"]


async def test_rules_without_default_fail_clearly_when_nothing_matches(tmp_path) -> None:
    path = tmp_path / "rules.json"
    path.write_text(json.dumps({"rules": [{"contains": "zzz", "reply": "x"}]}))
    backend = ScriptedBackend.from_script(str(path))
    with pytest.raises(LLMError, match="no scripted rule matched"):
        await backend.generate([{"role": "user", "content": "hello"}])


async def test_dotted_path_names_a_reply_function(monkeypatch, messages) -> None:
    module = types.ModuleType("websynth_test_scripts")
    module.replies = lambda msgs, *, n, seed, temperature: ["go_back"] * n
    monkeypatch.setitem(sys.modules, "websynth_test_scripts", module)
    backend = build_backend(BackendSettings(backend="scripted", script="websynth_test_scripts:replies"))
    assert (await backend.generate(messages, n=2)).texts == ["go_back", "go_back"]


@pytest.mark.parametrize(
    ("script", "problem"),
    [
        ("no_such_module_xyz:fn", "cannot import"),
        ("just-a-word", "neither an existing JSON file"),
        ("/nonexistent/replies.json", "cannot read scripted replies"),
    ],
)
def test_bad_script_names_fail_with_the_reason(script: str, problem: str) -> None:
    with pytest.raises(LLMError, match=problem):
        ScriptedBackend.from_script(script)


def test_malformed_json_script_is_refused(tmp_path) -> None:
    path = tmp_path / "bad.json"
    path.write_text(json.dumps({"answers": ["x"]}))
    with pytest.raises(LLMError, match="expected"):
        ScriptedBackend.from_script(str(path))


async def test_function_returning_the_wrong_count_or_raising_is_an_llm_error(messages) -> None:
    with pytest.raises(LLMError, match="list of 2 strings"):
        await ScriptedBackend(lambda msgs, *, n, seed, temperature: ["one"]).generate(messages, n=2)

    def broken(msgs, *, n, seed, temperature):
        raise KeyError("missing")

    with pytest.raises(LLMError, match="KeyError"):
        await ScriptedBackend(broken).generate(messages)


@pytest.mark.parametrize(
    ("kwargs", "problem"),
    [({"n": 0}, "n must be"), ({"max_tokens": 0}, "max_tokens"), ({"temperature": -1.0}, "temperature")],
)
async def test_bad_arguments_are_request_errors(messages, kwargs, problem) -> None:
    with pytest.raises(LLMRequestError, match=problem):
        await ScriptedBackend(["x"]).generate(messages, **kwargs)


async def test_bad_messages_are_request_errors() -> None:
    backend = ScriptedBackend(["x"])
    with pytest.raises(LLMRequestError, match="empty"):
        await backend.generate([])
    with pytest.raises(LLMRequestError, match="role"):
        await backend.generate([{"role": "tool", "content": "x"}])


async def test_a_reply_is_continued_from_the_text_given_as_a_deterministic_model_would(messages) -> None:
    reply = "Let's think. URL: http://a/cart\nIn summary, the page is ```[1] link 'Cart'``` [END]"
    seen: list[list[dict]] = []

    def script(prompt, *, n, seed, temperature):
        seen.append(prompt)
        return [reply] * n

    backend = ScriptedBackend(script)
    head = await backend.generate(messages, stop=["In summary"])
    draft = head.texts[0] + "In summary"
    rest = await backend.generate(
        [*messages, {"role": "assistant", "content": draft}], continue_final_message=True, stop=["[END]"]
    )
    assert head.texts == ["Let's think. URL: http://a/cart\n"]
    assert (
        rest.texts == [", the page is ```[1] link 'Cart'``` "]
        and draft + rest.texts[0] == reply[: reply.index("[END]")]
    )
    assert seen[1] == messages  # the script answers the prompt without the draft
    with pytest.raises(LLMRequestError, match="does not continue"):
        await backend.generate(
            [*messages, {"role": "assistant", "content": "Something else"}], continue_final_message=True
        )
