"""The one interface every LLM backend implements, and the values that cross it.

Roles and services code only against ``LLMBackend``; which engine answers (an OpenAI-compatible
server, vLLM in process, a local transformers checkpoint or a script) is a settings choice.
"""

from __future__ import annotations

import base64
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

# {"role": "system"|"user"|"assistant", "content": str | list of parts}. A part is OpenAI's
# {"type": "text", "text": ...} or {"type": "image_url", "image_url": {"url": ...}}: a multimodal
# teacher sees a page's screenshot beside its text. Only the openai backend passes parts on (and
# the scripted one reads them); the local backends are text-only and refuse a message with an image.
Message = dict[str, Any]


class LLMError(RuntimeError):
    """A backend could not answer (server down after retries, engine failure, bad reply)."""


class LLMRequestError(LLMError):
    """The request itself cannot be served as asked (unsupported constraint, prompt too long).

    Retrying the same request cannot help, so the OpenAI-compatible server answers it with a 400.
    """


class LLMTimeout(LLMError):
    """The model server gave no answer within the backend's timeout (``limit_s``).

    Not retried: the client closed the connection (so a serving engine cancels the request), and
    the same request would take as long again. The role services answer it as a 504 ``timeout``
    naming the setting that raises the limit.
    """

    def __init__(self, message: str, limit_s: float) -> None:
        super().__init__(message)
        self.limit_s = limit_s


@dataclass
class Constraint:
    """Restricts what the model may write; exactly one field is set.

    ``regex`` must match the whole output; ``choice`` is a closed set of whole outputs;
    ``json_schema`` a JSON Schema the output must satisfy.
    """

    regex: str | None = None
    choice: list[str] | None = None
    json_schema: dict | None = None

    def __post_init__(self) -> None:
        given = [name for name in ("regex", "choice", "json_schema") if getattr(self, name) is not None]
        if len(given) != 1:
            raise LLMRequestError(
                f"a Constraint needs exactly one of regex, choice, json_schema; got {given}"
            )
        if self.choice is not None and (not self.choice or not all(isinstance(c, str) for c in self.choice)):
            raise LLMRequestError("Constraint.choice must be a non-empty list of strings")

    def to_structured_outputs(self) -> dict:
        """The body of vLLM's ``structured_outputs`` request field (and ``StructuredOutputsParams``)."""
        if self.regex is not None:
            return {"regex": self.regex}
        if self.choice is not None:
            return {"choice": list(self.choice)}
        return {"json": self.json_schema}

    @classmethod
    def from_structured_outputs(cls, body: dict) -> Constraint:
        """The inverse of ``to_structured_outputs``; unknown keys are refused, never ignored."""
        known = {"regex": "regex", "choice": "choice", "json": "json_schema"}
        unknown = sorted(set(body) - set(known))
        if unknown:
            raise LLMRequestError(
                f"unsupported structured_outputs keys {unknown}; supported: regex, choice, json"
            )
        return cls(**{known[key]: value for key, value in body.items()})


@dataclass
class Completion:
    text: str
    finish_reason: str  # "stop" (end of text or a stop string) or "length" (max_tokens reached)
    completion_tokens: int


@dataclass
class Generation:
    completions: list[Completion]
    prompt_tokens: int
    completion_tokens: int  # over all completions
    latency_s: float
    model: str

    @property
    def texts(self) -> list[str]:
        return [c.text for c in self.completions]


@runtime_checkable
class LLMBackend(Protocol):
    """``continue_final_message=True``: the last message is the assistant's reply so far, which the
    completion continues (no new turn is opened) and the returned text is the continuation only,
    as vLLM's chat API does with ``continue_final_message=True, add_generation_prompt=False``. A
    backend that cannot continue a reply raises ``LLMRequestError``."""

    name: str
    model: str

    async def generate(
        self,
        messages: list[Message],
        *,
        n: int = 1,
        temperature: float = 1.0,
        max_tokens: int = 512,
        seed: int | None = None,
        stop: list[str] | None = None,
        constraint: Constraint | None = None,
        continue_final_message: bool = False,
    ) -> Generation: ...

    async def aclose(self) -> None: ...


def image_part(png: bytes) -> dict[str, Any]:
    """An OpenAI ``image_url`` content part holding a PNG screenshot as a data URL."""
    url = "data:image/png;base64," + base64.b64encode(png).decode("ascii")
    return {"type": "image_url", "image_url": {"url": url}}


def with_image(message: Message, *pngs: bytes) -> Message:
    """``message`` with its text as a text part followed by one image part per PNG."""
    return {**message, "content": [{"type": "text", "text": message_text(message)}, *map(image_part, pngs)]}


def message_text(message: Message) -> str:
    """The text of a message: its content, or its text parts joined by newlines."""
    content = message["content"]
    if isinstance(content, str):
        return content
    return "\n".join(part["text"] for part in content if part.get("type") == "text")


def image_count(messages: list[Message]) -> int:
    return sum(
        1
        for m in messages
        if isinstance(m.get("content"), list)
        for part in m["content"]
        if part.get("type") == "image_url"
    )


def require_text_only(messages: list[Message], backend: str) -> None:
    """Refuse images in a text-only backend instead of dropping them without a word."""
    for i, message in enumerate(messages):
        if isinstance(message["content"], list) and any(p["type"] != "text" for p in message["content"]):
            raise LLMRequestError(
                f"message {i} has an image part, but the {backend} backend reads text only: "
                "send the text alone, or use the openai backend with a model that takes images"
            )


def _check_text(i: int, text: str) -> None:
    try:
        text.encode("utf-8")
    except UnicodeEncodeError as exc:  # JSON lets "\ud800" through; tokenizers refuse it
        raise LLMRequestError(
            f"message {i} is not valid Unicode text: a lone surrogate at character {exc.start}"
        ) from exc


def _check_parts(i: int, parts: list[Any]) -> None:
    if not parts:
        raise LLMRequestError(f"message {i} has an empty list of content parts")
    for part in parts:
        kind = part.get("type") if isinstance(part, dict) else None
        if kind == "text" and isinstance(part.get("text"), str):
            _check_text(i, part["text"])
        elif kind == "image_url" and isinstance(part.get("image_url"), dict) and isinstance(
            part["image_url"].get("url"), str
        ):
            continue
        else:
            raise LLMRequestError(
                f"message {i} has a content part {str(part)[:80]!r}; parts are "
                '{"type": "text", "text": ...} or {"type": "image_url", "image_url": {"url": ...}}'
            )


def check_request(
    messages: list[Message], n: int, temperature: float, max_tokens: int, continue_final_message: bool = False
) -> None:
    """Refuse malformed arguments the same way in every backend, before any work is done."""
    if not messages:
        raise LLMRequestError("messages must not be empty")
    for i, message in enumerate(messages):
        content = message.get("content") if isinstance(message, dict) else None
        if not isinstance(content, str | list):
            raise LLMRequestError(f"message {i} must be a dict with a string 'content' (or a list of parts)")
        if message.get("role") not in ("system", "user", "assistant"):
            raise LLMRequestError(
                f"message {i} has role {message.get('role')!r}; use system, user or assistant"
            )
        if isinstance(content, str):
            _check_text(i, content)
        else:
            _check_parts(i, content)
    if continue_final_message and messages[-1]["role"] != "assistant":
        raise LLMRequestError("continue_final_message needs an assistant message last (the text to continue)")
    if n < 1:
        raise LLMRequestError(f"n must be at least 1, got {n}")
    if temperature < 0:
        raise LLMRequestError(f"temperature must be >= 0, got {temperature}")
    if max_tokens < 1:
        raise LLMRequestError(f"max_tokens must be at least 1, got {max_tokens}")


def cut_at_stop(text: str, stop: list[str] | None) -> tuple[str, bool]:
    """Cut ``text`` before the earliest stop string (OpenAI semantics: the stop string is dropped)."""
    if not stop:
        return text, False
    hits = [i for i in (text.find(s) for s in stop if s) if i >= 0]
    if not hits:
        return text, False
    return text[: min(hits)], True
