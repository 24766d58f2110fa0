"""The one interface every LLM backend implements, and the values that cross it.

Roles and services code only against ``LLMBackend``; which engine answers (an OpenAI-compatible
server, vLLM in process, a local transformers checkpoint or a script) is a settings choice.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

Message = dict[str, str]


class LLMError(RuntimeError):
    """A backend could not answer (server down after retries, engine failure, bad reply)."""


class LLMRequestError(LLMError):
    """The request itself cannot be served as asked (unsupported constraint, prompt too long).

    Retrying the same request cannot help, so the OpenAI-compatible server answers it with a 400.
    """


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


def check_request(messages: list[Message], n: int, temperature: float, max_tokens: int) -> None:
    """Refuse malformed arguments the same way in every backend, before any work is done."""
    if not messages:
        raise LLMRequestError("messages must not be empty")
    for i, message in enumerate(messages):
        if not isinstance(message, dict) or not isinstance(message.get("content"), str):
            raise LLMRequestError(f"message {i} must be a dict with a string 'content'")
        if message.get("role") not in ("system", "user", "assistant"):
            raise LLMRequestError(
                f"message {i} has role {message.get('role')!r}; use system, user or assistant"
            )
        try:
            message["content"].encode("utf-8")
        except UnicodeEncodeError as exc:  # JSON lets "\ud800" through; tokenizers refuse it
            raise LLMRequestError(
                f"message {i} is not valid Unicode text: a lone surrogate at character {exc.start}"
            ) from exc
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
