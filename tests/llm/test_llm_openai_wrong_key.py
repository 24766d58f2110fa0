"""A wrong API key for an OpenAI-compatible server is a backend to fix, not a request to change.

Found by following the README (``websynth serve openai --api-key`` with the policy's
``LLM__API_KEY`` wrong): the 401 became ``LLMRequestError``, which the model services answer as
422 "cannot serve this request", as if the prompt were at fault; every call is refused alike.
"""

from __future__ import annotations

import pytest

from common.llm import LLMError, LLMRequestError, OpenAIBackend, ScriptedBackend
from services.openai_compat import create_app
from tests.helpers.servers import running_server
from tests.llm.faults import FaultInjectingApp

pytestmark = pytest.mark.anyio


def _echo(messages, *, n, seed, temperature):
    return ["hello"] * n


async def test_a_refused_key_is_a_backend_error_naming_the_setting_and_is_not_retried(messages) -> None:
    recorder = FaultInjectingApp(create_app(ScriptedBackend(_echo, model="echo"), "echo", api_key="right"))
    with running_server(recorder) as url:
        backend = OpenAIBackend(f"{url}/v1", "echo", api_key="wrong", backoff_s=0.01)
        with pytest.raises(LLMError) as caught:
            await backend.generate(messages)
        await backend.aclose()
    assert not isinstance(caught.value, LLMRequestError)
    assert "HTTP 401" in str(caught.value) and "LLM__API_KEY" in str(caught.value)
    assert len(recorder.bodies) == 1
