"""Image parts in chat messages: checked in every backend, sent by openai, refused by text-only ones."""

from __future__ import annotations

import base64
import json

import pytest
from fastapi import FastAPI, Request

from common.llm import LLMRequestError, OpenAIBackend, ScriptedBackend
from common.llm.base import check_request, image_count, image_part, message_text, with_image
from tests.helpers.servers import running_server

pytestmark = pytest.mark.anyio

PNG = b"\x89PNG\r\n\x1a\n" + b"\x00" * 16  # the bytes only travel; nothing decodes them
USER = {"role": "user", "content": "OBSERVATION: [1] RootWebArea 'Shop'"}


def test_with_image_keeps_the_text_as_the_first_part_and_adds_one_part_per_png() -> None:
    message = with_image(USER, PNG, PNG)
    assert message["role"] == "user"
    assert message["content"][0] == {"type": "text", "text": USER["content"]}
    assert message["content"][1:] == [image_part(PNG)] * 2
    url = message["content"][1]["image_url"]["url"]
    assert url.startswith("data:image/png;base64,") and base64.b64decode(url.split(",", 1)[1]) == PNG
    assert message_text(message) == USER["content"] and image_count([message]) == 2
    check_request([message], 1, 1.0, 8)  # a well-formed multimodal request passes


@pytest.mark.parametrize(
    ("content", "problem"),
    [
        ([], "empty list of content parts"),
        ([{"type": "image", "data": "x"}], "content part"),
        ([{"type": "text", "text": 3}], "content part"),
        ([{"type": "image_url", "image_url": "data:..."}], "content part"),
        ([{"type": "text", "text": "\ud800"}], "lone surrogate"),
        (None, "string 'content'"),
    ],
)
def test_malformed_parts_are_refused_with_the_reason(content, problem: str) -> None:
    with pytest.raises(LLMRequestError, match=problem):
        check_request([{"role": "user", "content": content}], 1, 1.0, 8)


async def test_openai_backend_sends_image_parts_as_given() -> None:
    bodies: list[dict] = []
    app = FastAPI()

    @app.post("/v1/chat/completions")
    async def complete(request: Request) -> dict:
        bodies.append(json.loads(await request.body()))
        return {
            "model": "vision",
            "choices": [{"index": 0, "message": {"content": "a page"}, "finish_reason": "stop"}],
            "usage": {"prompt_tokens": 7, "completion_tokens": 2},
        }

    message = with_image(USER, PNG)
    with running_server(app) as url:
        backend = OpenAIBackend(f"{url}/v1", "vision")
        generation = await backend.generate([message])
        await backend.aclose()
    assert generation.texts == ["a page"]
    assert bodies[0]["messages"] == [message]


async def test_scripted_backend_passes_images_to_the_script_and_matches_rules_on_text(tmp_path) -> None:
    seen: list[int] = []

    def script(messages, *, n, seed, temperature):
        seen.append(image_count(messages))
        return ["ok"] * n

    await ScriptedBackend(script).generate([with_image(USER, PNG)])
    assert seen == [1]
    rules = tmp_path / "rules.json"
    rules.write_text(json.dumps({"rules": [{"contains": "RootWebArea 'Shop'", "reply": "matched"}]}))
    generation = await ScriptedBackend.from_script(str(rules)).generate([with_image(USER, PNG)])
    assert generation.texts == ["matched"]
    assert generation.prompt_tokens == len(USER["content"].split())  # the image counts no words


async def test_transformers_backend_says_it_reads_text_only(tiny_backend) -> None:
    with pytest.raises(LLMRequestError, match="image part, but the transformers backend reads text only"):
        await tiny_backend.generate([with_image(USER, PNG)], max_tokens=2)
    assert tiny_backend.accepts_images is False
    text = await tiny_backend.generate([USER], max_tokens=2, temperature=0)
    assert len(text.completions) == 1  # the same backend still answers text
