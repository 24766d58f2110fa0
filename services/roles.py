"""What the three role objects share: their errors, usage accounting and per-attempt seeds.

A role turns one request into prompts, calls its backend and parses the reply. Two things can go
wrong and they must stay distinguishable all the way to the HTTP answer: the *caller* sent
something unusable (``RoleInputError``, a 422), or the *model* kept answering in a shape we cannot
parse (``RoleError``, a 502). Neither is ever papered over with a default value.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TypeVar

from common.llm import Completion, Generation, LLMBackend, Message
from common.observation import Observation, parse_observation
from common.schemas import Usage
from common.settings import ServiceSettings
from services.seeds import attempt_seed

T = TypeVar("T")

# Called once per parse failure with its kind ("malformed_action", "malformed_page", ...) so the
# service can count them in /metrics without the role knowing about Prometheus.
ParseObserver = Callable[[str], None]


class RoleError(RuntimeError):
    """The model's output was still unusable after the bounded retries.

    ``usage`` carries the tokens the failed attempts spent, so they are still accounted for.
    """

    def __init__(self, message: str, usage: Usage | None = None) -> None:
        super().__init__(message)
        self.usage = usage or Usage()


class RoleInputError(ValueError):
    """The request itself is unusable (an action that does not parse, a page that is not a tree)."""


def usage_of(generation: Generation) -> Usage:
    """One backend call as ``Usage``; roles add these up over rounds and retries."""
    return Usage(
        prompt_tokens=generation.prompt_tokens,
        completion_tokens=generation.completion_tokens,
        latency_s=generation.latency_s,
        calls=1,
    )


def ignore_parse_failure(kind: str) -> None:
    """The default observer: roles used outside a service count nothing."""


def parse_page(text: str, what: str) -> Observation:
    """A request's page as a tree; an unparsable or empty page is the caller's error (422)."""
    try:
        page = parse_observation(text)
    except ValueError as exc:
        raise RoleInputError(f"{what} is not an accessibility tree: {exc}") from exc
    if not page.elements:
        raise RoleInputError(f"{what} has no elements: expected WebArena accessibility-tree lines")
    return page


async def generate_until_parsed(
    backend: LLMBackend,
    settings: ServiceSettings,
    messages: list[Message],
    seed: int | None,
    parse: Callable[[Completion], T],
    *,
    malformed: str,
    observer: ParseObserver,
    failure: str,
    stop: list[str] | None = None,
    max_tokens: int | None = None,
    spent: Usage | None = None,
) -> tuple[T, Usage]:
    """One completion per attempt until ``parse`` accepts one, over ``settings.retries + 1`` attempts.

    ``parse`` raises ``ValueError`` with the reason a reply is unusable; each such reply is counted
    as ``malformed`` and the next attempt draws with a derived seed. When none parses, the
    ``RoleError`` says ``failure`` and the last reason, carrying the tokens every attempt spent
    (with ``spent``, what the caller spent before: a draft continuation that gave no page).
    ``max_tokens`` is the request's (a job's own limit), else the role's setting.
    """
    usage = spent or Usage()
    problem = ""
    attempts = settings.retries + 1
    for attempt in range(attempts):
        generation = await backend.generate(
            messages,
            n=1,
            temperature=settings.llm.temperature,
            max_tokens=max_tokens or settings.llm.max_tokens,
            seed=attempt_seed(seed, attempt),
            stop=stop,
        )
        usage = usage + usage_of(generation)
        try:
            return parse(generation.completions[0]), usage
        except ValueError as exc:
            problem = str(exc)
            observer(malformed)
    raise RoleError(f"{failure} in {attempts} attempts; last: {problem}", usage)
