"""Whether two sibling actions are redundant: the pluggable judge behind pruning.

The paper asks GPT-4 which nodes repeat one another. The default here needs no network: two
actions are redundant when their canonical strings are equal, or when both type into the same
field (or both stop) with texts that differ only trivially and, for ``type``, led to nearly the
same predicted page. The paper's semantic judgement is ``JudgeComparer`` (the job spec's
``comparer: judge``): the reward judge's ``compare`` verb, asked once per distinct pair.
"""

from __future__ import annotations

import difflib
import re
import unicodedata
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

from common.actions import ActionParseError, ActionType, parse_action
from common.schemas import ComparedAction, CompareRequest, CompareResponse, Usage

_ELEMENT_ID = re.compile(r"\[\d+\]\s*")
_PUNCT = re.compile(r"[^\w\s]")
_SPACE = re.compile(r"\s+")


@dataclass(frozen=True)
class ActionView:
    """One node as a comparer sees it: its action and the page that action led to."""

    action: str
    observation: str = ""
    url: str = ""
    page: str = ""  # the page the action was taken on (siblings share it)
    page_url: str = ""


@runtime_checkable
class Comparer(Protocol):
    async def redundant(self, a: ActionView, b: ActionView) -> bool: ...


def normalise_text(text: str) -> str:
    """Case, Unicode form, punctuation and spacing are trivial differences in typed text."""
    text = unicodedata.normalize("NFKC", text).casefold()
    return _SPACE.sub(" ", _PUNCT.sub(" ", text)).strip()


def text_similarity(a: str, b: str) -> float:
    na, nb = normalise_text(a), normalise_text(b)
    if na == nb:
        return 1.0
    return difflib.SequenceMatcher(None, na, nb, autojunk=False).ratio()


def page_similarity(a: str, b: str) -> float:
    """Line-level similarity with element ids removed (a world model renumbers them freely)."""
    la = [_ELEMENT_ID.sub("", line).strip() for line in a.splitlines() if line.strip()]
    lb = [_ELEMENT_ID.sub("", line).strip() for line in b.splitlines() if line.strip()]
    if la == lb:
        return 1.0
    return difflib.SequenceMatcher(None, la, lb, autojunk=False).ratio()


@dataclass(frozen=True)
class TextSimilarityComparer:
    """The default comparer.

    ``text_threshold`` 0.85: "bus stop near CMU" vs "Bus stop near CMU." (1.0) or a one-letter
    typo in a 20-letter query (~0.95) are trivial; "yoga strap" vs "yoga mat" (0.67) is not.
    ``page_threshold`` 0.9 on the predicted pages guards against near-equal queries that led
    somewhere different.
    """

    text_threshold: float = 0.85
    page_threshold: float = 0.9

    async def redundant(self, a: ActionView, b: ActionView) -> bool:
        try:
            pa, pb = parse_action(a.action), parse_action(b.action)
        except ActionParseError:
            return a.action.strip() == b.action.strip()
        if str(pa) == str(pb):
            return True
        if pa.type != pb.type:
            return False
        if pa.type is ActionType.STOP:
            return text_similarity(pa.text or "", pb.text or "") >= self.text_threshold
        if pa.type is ActionType.TYPE:
            if pa.element_id != pb.element_id or pa.press_enter != pb.press_enter:
                return False
            return (
                text_similarity(pa.text or "", pb.text or "") >= self.text_threshold
                and page_similarity(a.observation, b.observation) >= self.page_threshold
            )
        return False


class JudgeComparer:
    """The paper's comparer: a judge model (the reward service's ``compare`` verb) decides.

    ``ask`` sends one ``CompareRequest`` (``services.search.adapters.ServiceComparer`` logs it as a
    model call). Pruning compares a pair again after every merge, so answers are kept per pair
    (in either order). A failed call keeps both nodes (a merge needs a yes) and is counted in
    ``errors``; ``calls`` and ``usage`` say what the judging cost.
    """

    def __init__(
        self,
        ask: Callable[[CompareRequest], Awaitable[CompareResponse]],
        objective: str,
        seed: int | None = None,
    ) -> None:
        self._ask = ask
        self.objective = objective
        self.seed = seed
        self._answers: dict[tuple[ActionView, ActionView], bool] = {}
        self.calls = 0
        self.usage = Usage()
        self.errors: list[str] = []

    async def redundant(self, a: ActionView, b: ActionView) -> bool:
        if a.action.strip() == b.action.strip():
            return True
        known = self._answers.get((a, b), self._answers.get((b, a)))
        if known is not None:
            return known
        request = CompareRequest(
            objective=self.objective,
            page=a.page or b.page,
            url=a.page_url or b.page_url,
            a=ComparedAction(action=a.action, observation=a.observation, url=a.url),
            b=ComparedAction(action=b.action, observation=b.observation, url=b.url),
            seed=self.seed,
        )
        self.calls += 1
        try:
            answer = await self._ask(request)
        except Exception as exc:
            self.errors.append(f"compare {a.action!r} with {b.action!r} failed: {type(exc).__name__}: {exc}")
            self.usage = self.usage + (getattr(exc, "usage", None) or Usage())
            self._answers[(a, b)] = False
            return False
        self.usage = self.usage + answer.usage
        self._answers[(a, b)] = answer.redundant
        return answer.redundant
