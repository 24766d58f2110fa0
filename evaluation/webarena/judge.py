"""The LLM judge of ``fuzzy_match`` and of unachievable-task answers, over any ``common.llm`` backend.

Upstream asks gpt-4-1106-preview (temperature 0, 768 tokens) two questions, in prompts kept here
word for word (WebArena's ``evaluation_harness/helper_functions.py``; the Lite variant adds
VisualAgentBench's last sentence, "Only output one of these options, and nothing else."):

- ``fuzzy_match``: is the student's answer semantically the reference? A reply containing
  "partially correct" or "incorrect" scores 0, else one containing "correct" scores 1;
- ``ua_match``: does the reported reason for giving up match the actual one? "different" scores
  0, else "same" scores 1.

A reply that says neither raises :class:`JudgeError` (upstream asserts), so a run records the
task as an evaluation error instead of guessing a verdict. The evaluators are synchronous (they
read a live Playwright page in the browser's thread), so the judge runs its backend on a private
event loop in its own thread; a backend lives and is closed on that loop.
"""

from __future__ import annotations

import asyncio
import threading
from collections.abc import Coroutine
from typing import Any, TypeVar

from common.llm import LLMBackend, build_backend
from common.settings import BackendSettings

T = TypeVar("T")

SYSTEM = "You are a helpful assistant"
_FUZZY_INTRO = (
    "Help a teacher to grade the answer of a student given a question. Keep in mind that the student "
    "may use different phrasing or wording to answer the question. The goal is to evaluate whether the "
    "answer is semantically equivalent to the reference answer.\n"
)
_FUZZY_END = {
    "webarena": "Conclude the judgement by correct/incorrect/partially correct.",
    "vab": "Conclude the judgement by 'correct', 'incorrect', or 'partially correct'. "
    "Only output one of these options, and nothing else.",
}
_UA_END = (
    "The task described above is inherently unachievable due to the reason specified under 'actual "
    "unachievable reason'. An individual previously attempted this task and was unable to complete it. "
    "They provided a reason for their failure, which is listed under 'reported unachievable reason'. "
    "Your role is to review both the actual and reported reasons. Determine if the reported reason "
    "aligns with the actual reason, even if implicitly. If the stated reason is in line with the actual "
    "reason, respond with 'same'. Otherwise, respond with 'different'."
)


class JudgeError(RuntimeError):
    """The judge's reply gave no verdict, or its backend failed."""


def fuzzy_messages(pred: str, reference: str, question: str, rules: str) -> list[dict[str, str]]:
    message = (
        f"{_FUZZY_INTRO}question: {question}\nreference answer: {reference}\n"
        "all the string 'N/A' that you see is a special sequence that means 'not achievable'\n"
        f"student answer: {pred}\n{_FUZZY_END[rules]}"
    )
    return [{"role": "system", "content": SYSTEM}, {"role": "user", "content": message}]


def ua_messages(pred: str, reference: str, question: str) -> list[dict[str, str]]:
    message = (
        f"task: {question}\nactual unachievable reason: {reference}\n"
        f"reported unachievable reason: {pred}\n{_UA_END}"
    )
    return [{"role": "system", "content": SYSTEM}, {"role": "user", "content": message}]


class Judge:
    """Asks one backend the two questions; ``close()`` ends its loop and the backend."""

    def __init__(self, backend: LLMBackend, *, max_tokens: int = 768, temperature: float = 0.0) -> None:
        self.backend = backend
        self.max_tokens = max_tokens
        self.temperature = temperature
        self.calls = 0
        self._loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self._loop.run_forever, name="webarena-judge", daemon=True)
        self._thread.start()

    @classmethod
    def from_settings(cls, settings: BackendSettings) -> Judge:
        return cls(build_backend(settings), max_tokens=settings.max_tokens, temperature=settings.temperature)

    def _run(self, coro: Coroutine[Any, Any, T]) -> T:
        return asyncio.run_coroutine_threadsafe(coro, self._loop).result()

    def ask(self, messages: list[dict[str, str]]) -> str:
        """The backend's reply, lowercased as upstream reads it."""
        self.calls += 1
        try:
            generation = self._run(
                self.backend.generate(
                    messages, n=1, temperature=self.temperature, max_tokens=self.max_tokens, seed=0
                )
            )
        except Exception as exc:  # a backend failure is the judge failing, named as such
            raise JudgeError(f"the judge ({self.backend.name}/{self.backend.model}) failed: {exc}") from exc
        return generation.completions[0].text.lower()

    def fuzzy_match(self, pred: str, reference: str, question: str, rules: str = "vab") -> float:
        reply = self.ask(fuzzy_messages(pred, reference, question, rules))
        if "partially correct" in reply or "incorrect" in reply:
            return 0.0
        if "correct" in reply:
            return 1.0
        raise JudgeError(f"the judge's reply says neither correct nor incorrect: {reply[:200]!r}")

    def ua_match(self, pred: str, reference: str, question: str) -> float:
        reply = self.ask(ua_messages(pred, reference, question))
        if "different" in reply:
            return 0.0
        if "same" in reply:
            return 1.0
        raise JudgeError(f"the judge's reply says neither same nor different: {reply[:200]!r}")

    def close(self) -> None:
        if self._loop.is_closed():
            return
        try:
            self._run(self.backend.aclose())
        finally:
            self._loop.call_soon_threadsafe(self._loop.stop)
            self._thread.join(timeout=5)
            self._loop.close()

    def __enter__(self) -> Judge:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
