"""The teacher that writes TextUI answers (GPT-4o in the paper), through any backend, and the
checks its answers must pass before they become samples.

A teacher that takes images (``images=True``; the backend must accept image parts, as the openai
one does) is shown the page's screenshot beside its text when the source has one; a text-only
teacher gets the text alone. Each answer says which it was. An answer that fails a check is never
a sample: it comes back as a ``Rejection`` with its reason, which the builder counts.
"""

from __future__ import annotations

import asyncio
import re
from dataclasses import dataclass

from common.llm import LLMBackend, LLMError
from common.llm.base import Message, with_image

_THINK = re.compile(r"^let'?s think step[- ]by[- ]step", re.IGNORECASE)
# what each kind's "Output:" line asks for (common/prompts/templates.py, output_style parts)
_REQUIRED = {
    "element_functionality": (
        re.compile(r"functionality of this element is", re.IGNORECASE),
        'it does not say "The functionality of this element is ..."',
    ),
    "state_transition": (
        re.compile(r"in summary, the web ?page now displays", re.IGNORECASE),
        'it has no "In summary, the webpage now displays" paragraph',
    ),
}


@dataclass(frozen=True)
class Answer:
    text: str
    saw_image: bool


@dataclass(frozen=True)
class Rejection:
    reason: str  # short and stable: what the card counts
    detail: str = ""  # the answer (or error) it was about, for dropped.jsonl


class TeacherConfigError(ValueError):
    """The teacher cannot do what was asked (images from a text-only backend)."""


class Teacher:
    def __init__(
        self,
        backend: LLMBackend,
        *,
        images: bool = False,
        max_tokens: int = 1024,
        temperature: float = 0.0,
        concurrency: int = 4,
    ) -> None:
        if images and not getattr(backend, "accepts_images", False):
            raise TeacherConfigError(
                f"the {backend.name} backend reads text only; drop --images or use an openai teacher "
                "whose model takes images"
            )
        self.backend = backend
        self.images = images
        self.max_tokens = max_tokens
        self.temperature = temperature
        self._slots = asyncio.Semaphore(concurrency)

    @property
    def name(self) -> str:
        return f"{self.backend.name}/{self.backend.model}"

    async def answer(
        self, kind: str, messages: list[Message], screenshots: tuple[bytes | None, ...], seed: int
    ) -> Answer | Rejection:
        """The teacher's answer to ``messages`` (with the screenshots that exist, if it takes images)."""
        pngs = tuple(s for s in screenshots if s) if self.images else ()
        request = [*messages[:-1], with_image(messages[-1], *pngs)] if pngs else messages
        async with self._slots:
            try:
                generation = await self.backend.generate(
                    request, n=1, temperature=self.temperature, max_tokens=self.max_tokens, seed=seed
                )
            except LLMError as exc:
                return Rejection("the teacher failed", str(exc))
        completion = generation.completions[0]
        text = completion.text.strip()
        problem = answer_problem(kind, text, completion.finish_reason)
        return Rejection(problem, text[:2000]) if problem else Answer(text, bool(pngs))


def answer_problem(kind: str, text: str, finish_reason: str = "stop") -> str | None:
    """Why an answer cannot be a sample of ``kind`` (None: it can)."""
    if finish_reason == "length":
        return "cut off at the teacher's max_tokens"
    if not text:
        return "empty answer"
    if not _THINK.match(text):
        return 'it does not start with "Let\'s think step-by-step."'
    if kind in _REQUIRED and not _REQUIRED[kind][0].search(text):
        return _REQUIRED[kind][1]
    return None
