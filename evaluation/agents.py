"""The policy an evaluation runs, behind one small interface: one action for the current page.

``PolicyAgent`` runs the policy role (``services.policy.role.Policy``) in process over any
``common.llm`` backend; ``PolicyServiceAgent`` asks the policy service over HTTP. Both send the
request the search sends (``PolicyRequest``), so the prompt is ``common.prompts.policy_messages``
with its ``<step-i>`` history, exactly what training data is built from. Evaluation takes one
action per step (k=1). Scripted agents (``evaluation.oracles``) implement the same interface.

The browser runs Playwright's sync API, which refuses to run inside an asyncio loop, while the
policy is async; :class:`AsyncBridge` runs the agent's coroutines on a loop in a thread of its
own, so the episode loop stays synchronous in the browser's thread.
"""

from __future__ import annotations

import asyncio
import threading
from collections.abc import Coroutine
from dataclasses import dataclass, field
from typing import Any, Protocol, TypeVar

from common.llm import Generation, LLMBackend, LLMError, Message
from common.schemas import HistoryStep, PolicyRequest, PolicyResponse, Usage
from common.settings import PolicySettings
from services.client import BadRequestError, ModelOutputError, PolicyClient, ServiceError
from services.policy.role import Policy
from services.roles import RoleInputError

T = TypeVar("T")


@dataclass(frozen=True)
class AgentInput:
    """What the policy sees at one step."""

    objective: str
    observation: str
    url: str
    history: list[HistoryStep]
    seed: int
    temperature: float | None = None


@dataclass(frozen=True)
class Decision:
    """The policy's answer: a canonical action, or None with ``error`` saying why there is none."""

    action: str | None
    reasoning: str = ""
    raw: str = ""
    error: str | None = None
    usage: Usage = field(default_factory=Usage)


class AgentError(RuntimeError):
    """The policy could not answer at all (service down, token refused, backend broken)."""


class Agent(Protocol):
    name: str

    async def act(self, step: AgentInput) -> Decision: ...

    async def aclose(self) -> None: ...


def evaluation_policy_settings(base: PolicySettings | None = None, **llm: Any) -> PolicySettings:
    """Policy settings for evaluation: one sample, one round (WebArena's ``max_retry`` 1).

    A reply without a valid action is then a parse failure of that step, as in WebArena, rather
    than silently resampled. ``llm`` overrides fields of the backend settings.
    """
    base = base or PolicySettings()
    return base.model_copy(
        update={"k": 1, "samples_per_round": 1, "max_rounds": 1, "llm": base.llm.model_copy(update=llm)}
    )


class _RecordingBackend:
    """Passes calls through and keeps the last replies, so a parse failure's reply is not lost."""

    def __init__(self, inner: LLMBackend) -> None:
        self.inner = inner
        self.name = inner.name
        self.model = inner.model
        self.last: Generation | None = None

    async def generate(self, messages: list[Message], **kwargs: Any) -> Generation:
        self.last = await self.inner.generate(messages, **kwargs)
        return self.last

    async def aclose(self) -> None:
        await self.inner.aclose()


def _request(step: AgentInput) -> PolicyRequest:
    return PolicyRequest(
        objective=step.objective,
        observation=step.observation,
        url=step.url,
        history=step.history,
        k=1,
        seed=step.seed,
        temperature=step.temperature,
    )


def _decision(response: PolicyResponse, replies: list[str]) -> Decision:
    if response.candidates:
        best = response.candidates[0]
        return Decision(best.action, reasoning=best.reasoning, raw=best.raw, usage=response.usage)
    reason = response.shortfall.reason if response.shortfall else "no candidate action"
    return Decision(None, raw="\n\n".join(replies), error=f"no valid action: {reason}", usage=response.usage)


class PolicyAgent:
    """The policy role in this process over ``backend``."""

    def __init__(self, backend: LLMBackend, settings: PolicySettings, name: str | None = None) -> None:
        self._backend = _RecordingBackend(backend)
        self.policy = Policy(self._backend, settings)
        self.name = name or f"{backend.name}:{backend.model}"

    async def act(self, step: AgentInput) -> Decision:
        self._backend.last = None
        try:
            response = await self.policy.propose(_request(step))
        except RoleInputError as exc:  # the page has no elements to act on
            return Decision(None, error=f"no valid action: {exc}")
        except LLMError as exc:
            raise AgentError(f"the policy's backend failed: {exc}") from exc
        last = self._backend.last
        return _decision(response, last.texts if last is not None else [])

    async def aclose(self) -> None:
        await self._backend.aclose()


class PolicyServiceAgent:
    """The policy service at ``base_url`` (``websynth serve policy``).

    The service samples with its own settings: start it with ``WEBSYNTH_POLICY__SAMPLES_PER_ROUND=1``
    and ``WEBSYNTH_POLICY__MAX_ROUNDS=1`` for WebArena's one-sample steps; otherwise the first
    valid action among its samples is taken.
    """

    def __init__(self, base_url: str, token: str | None = None, timeout_s: float = 300.0) -> None:
        self.client = PolicyClient(base_url, token=token, timeout=timeout_s)
        self.name = f"service:{base_url}"

    async def act(self, step: AgentInput) -> Decision:
        try:
            response = await self.client.propose(_request(step))
        except (BadRequestError, ModelOutputError) as exc:  # this page or this reply, not the service
            return Decision(None, error=f"no valid action: {exc.detail}")
        except ServiceError as exc:
            raise AgentError(f"the policy service failed: {exc}") from exc
        return _decision(response, [])

    async def aclose(self) -> None:
        await self.client.aclose()


class AsyncBridge:
    """An asyncio loop in a daemon thread; ``run(coro)`` runs a coroutine there and waits for it."""

    def __init__(self) -> None:
        self.loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self.loop.run_forever, name="eval-agent-loop", daemon=True)
        self._thread.start()

    def run(self, coro: Coroutine[Any, Any, T]) -> T:
        return asyncio.run_coroutine_threadsafe(coro, self.loop).result()

    def close(self) -> None:
        if self.loop.is_running():
            self.loop.call_soon_threadsafe(self.loop.stop)
            self._thread.join(timeout=10)
        self.loop.close()


__all__ = [
    "Agent",
    "AgentError",
    "AgentInput",
    "AsyncBridge",
    "Decision",
    "PolicyAgent",
    "PolicyServiceAgent",
    "evaluation_policy_settings",
]
