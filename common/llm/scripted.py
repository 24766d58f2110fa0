"""The scripted backend: deterministic replies for tests and offline demos, no model at all.

A script is one of:

- a Python callable ``fn(messages, *, n, seed, temperature) -> list[str]`` (n reply texts), given
  directly or as a ``"package.module:function"`` dotted path;
- a list of replies, cycled across calls (each call takes the next ``n``);
- a JSON file: ``{"replies": [...]}`` (cycled the same way) or
  ``{"rules": [{"contains": "...", "reply": "..."}], "default": "..."}``. A rule matches when its
  ``contains`` text occurs in the text of any message (all messages joined, in order); the
  first matching rule wins, ``default`` answers otherwise (no default and no match is an
  ``LLMError``). A rule's ``reply`` may be a list, cycled over the ``n`` completions.

A reply function receives the messages as sent, image parts included (``common.llm.base.image_count``
tells a test whether the teacher was shown a screenshot); rules match the text parts only.
``continue_final_message``: the script answers the prompt without the last (assistant) message, and
the completion is the rest of that answer after the text given; an answer that does not start
with it cannot be continued (``LLMRequestError``), as a model cannot continue a reply it would
not have written. This is how a deterministic model continues its own reply.

Tokens are whitespace-separated words, so counts are stable across machines. ``max_tokens``
truncates to that many words (``finish_reason="length"``) and ``stop`` cuts as a real server would,
so roles see the same edge cases as with a model. Constraints are not enforced: the script is
trusted to write what the test needs.
"""

from __future__ import annotations

import importlib
import itertools
import json
import re
import time
from collections.abc import Callable, Sequence
from pathlib import Path

from common.llm.base import (
    Completion,
    Constraint,
    Generation,
    LLMError,
    LLMRequestError,
    Message,
    check_request,
    cut_at_stop,
    message_text,
)

ReplyFunction = Callable[..., list[str]]


def count_words(text: str) -> int:
    return len(text.split())


class ScriptedBackend:
    name = "scripted"
    accepts_images = True  # the script sees image parts as sent

    def __init__(self, script: ReplyFunction | Sequence[str], model: str = "scripted") -> None:
        if callable(script):
            self._fn: ReplyFunction = script
        else:
            replies = list(script)
            if not replies or not all(isinstance(r, str) for r in replies):
                raise LLMError("a scripted reply list must be a non-empty list of strings")
            self._fn = _cycle(replies)
        self.model = model
        self.calls: list[list[Message]] = []

    @classmethod
    def from_script(cls, script: str, model: str = "scripted") -> ScriptedBackend:
        """Build from ``BackendSettings.script``: a JSON file path or a ``module:function`` path."""
        path = Path(script)
        if script.endswith(".json") or path.is_file():
            return cls(_load_json_script(path), model=model)
        if ":" in script:
            return cls(_import_function(script), model=model)
        raise LLMError(
            f"scripted backend: {script!r} is neither an existing JSON file "
            "nor a 'package.module:function' path"
        )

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
    ) -> Generation:
        check_request(messages, n, temperature, max_tokens, continue_final_message)
        start = time.perf_counter()
        self.calls.append([dict(m) for m in messages])
        prompt = messages[:-1] if continue_final_message else messages
        try:
            texts = self._fn(prompt, n=n, seed=seed, temperature=temperature)
        except LLMError:
            raise
        except Exception as exc:  # a broken script is a backend failure, reported with its cause
            raise LLMError(f"scripted reply function failed: {type(exc).__name__}: {exc}") from exc
        if not isinstance(texts, list) or len(texts) != n or not all(isinstance(t, str) for t in texts):
            raise LLMError(f"scripted reply function must return a list of {n} strings, got {texts!r:.200}")
        if continue_final_message:
            texts = [_continuation(text, message_text(messages[-1])) for text in texts]
        completions = [_complete(text, max_tokens, stop) for text in texts]
        return Generation(
            completions=completions,
            prompt_tokens=sum(count_words(message_text(m)) for m in messages),
            completion_tokens=sum(c.completion_tokens for c in completions),
            latency_s=time.perf_counter() - start,
            model=self.model,
        )

    async def aclose(self) -> None:
        return None


def _continuation(reply: str, given: str) -> str:
    if not reply.startswith(given):
        raise LLMRequestError(f"the scripted reply does not continue the given text {given[-60:]!r}")
    return reply[len(given) :]


def _complete(text: str, max_tokens: int, stop: list[str] | None) -> Completion:
    text, _ = cut_at_stop(text, stop)
    words = len(text.split())
    if words > max_tokens:
        # keep the first max_tokens words with their original spacing
        kept = re.match(rf"\s*(?:\S+\s+){{{max_tokens - 1}}}\S+", text)
        assert kept is not None  # there are more than max_tokens words
        return Completion(text=kept.group(0), finish_reason="length", completion_tokens=max_tokens)
    return Completion(text=text, finish_reason="stop", completion_tokens=words)


def _cycle(replies: list[str]) -> ReplyFunction:
    source = itertools.cycle(replies)

    def reply(messages: list[Message], *, n: int, seed: int | None, temperature: float) -> list[str]:
        return [next(source) for _ in range(n)]

    return reply


def _rules(rules: list[dict], default: str | list[str] | None) -> ReplyFunction:
    for i, rule in enumerate(rules):
        if not isinstance(rule, dict) or not isinstance(rule.get("contains"), str) or "reply" not in rule:
            raise LLMError(f"scripted rule {i} must be an object with 'contains' (string) and 'reply'")

    def reply(messages: list[Message], *, n: int, seed: int | None, temperature: float) -> list[str]:
        prompt = "\n".join(message_text(m) for m in messages)
        answer = next((r["reply"] for r in rules if r["contains"] in prompt), default)
        if answer is None:
            raise LLMError("no scripted rule matched the prompt and the script has no default")
        options = [answer] if isinstance(answer, str) else list(answer)
        return [options[i % len(options)] for i in range(n)]

    return reply


def _load_json_script(path: Path) -> ReplyFunction:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise LLMError(f"cannot read scripted replies from {path}: {exc}") from exc
    if isinstance(data, dict) and isinstance(data.get("replies"), list) and data["replies"]:
        return _cycle([str(r) for r in data["replies"]])
    if isinstance(data, dict) and isinstance(data.get("rules"), list):
        return _rules(data["rules"], data.get("default"))
    raise LLMError(f"{path}: expected {{'replies': [...]}} or {{'rules': [...], 'default': ...}}")


def _import_function(dotted: str) -> ReplyFunction:
    module_name, _, attr = dotted.partition(":")
    try:
        fn = getattr(importlib.import_module(module_name), attr)
    except (ImportError, AttributeError) as exc:
        raise LLMError(f"cannot import scripted reply function {dotted!r}: {exc}") from exc
    if not callable(fn):
        raise LLMError(f"scripted reply {dotted!r} is not callable")
    return fn
