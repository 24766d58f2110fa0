"""The policy role: k distinct, valid candidate actions for one page (paper, section 3.2).

One backend call samples ``max(samples_per_round, k)`` replies; each is kept only if its action
parses, names an element that is on the page, and differs from every kept action *as a canonical
action* (``type [5] [hi]`` and ``type [5] [hi] [1]``, fenced or inline, are one candidate). Too few
survivors start another round with a derived seed, up to ``max_rounds``; a final shortfall is
reported with its causes rather than padded.
"""

from __future__ import annotations

from common import prompts
from common.actions import SUMMARY_PHRASE, ActionParseError, extract_action, validate
from common.llm import LLMBackend
from common.observation import Observation
from common.prompts.policy import reasoning_only
from common.schemas import Candidate, PolicyRequest, PolicyResponse, Shortfall, Usage
from common.settings import PolicySettings
from services.policy.constraint import action_constraint
from services.roles import (
    ParseObserver,
    RoleError,
    ignore_parse_failure,
    parse_page,
    usage_of,
)
from services.seeds import attempt_seed

__all__ = ["Policy", "RoleError", "reasoning_of"]


def reasoning_of(reply: str) -> str:
    """The reply's reasoning: what precedes its action, without the paper's framing phrases.

    The action sits after the last summary phrase, or (a reply without the phrase) in its last
    fenced block; "Let's think step-by-step." is dropped too, since the SFT export writes the
    framing back around the reasoning.
    """
    at = reply.lower().rfind(SUMMARY_PHRASE.lower())
    if at < 0:
        last_fence = reply.rfind("```", 0, reply.rfind("```"))
        at = max(last_fence, 0)
    return reasoning_only(reply[:at])


class _Tally:
    """Counts of one request's replies by outcome, for its shortfall."""

    def __init__(self) -> None:
        self.replies = self.malformed = self.missing_element = self.duplicates = 0


class Policy:
    def __init__(
        self, backend: LLMBackend, settings: PolicySettings, observer: ParseObserver = ignore_parse_failure
    ) -> None:
        self.backend = backend
        self.settings = settings
        self.observer = observer

    async def propose(self, req: PolicyRequest) -> PolicyResponse:
        page = parse_page(req.observation, "observation")
        k = req.k or self.settings.k
        messages = prompts.policy_messages(
            objective=req.objective, observation=req.observation, url=req.url, history=req.history
        )
        temperature = self.settings.llm.temperature if req.temperature is None else req.temperature
        max_tokens = req.max_tokens or self.settings.llm.max_tokens
        samples = req.samples or self.settings.samples_per_round
        rounds = req.rounds or self.settings.max_rounds
        constraint = action_constraint(page, max_tokens) if self.settings.constrain_actions else None
        kept: dict[str, Candidate] = {}
        tally = _Tally()
        usage = Usage()
        for round_ in range(rounds):
            generation = await self.backend.generate(
                messages,
                n=max(samples, k),
                temperature=temperature,
                max_tokens=max_tokens,
                seed=attempt_seed(req.seed, round_),
                constraint=constraint,
            )
            usage = usage + usage_of(generation)
            for text in generation.texts:
                self._consider(text, page, kept, tally)
            if len(kept) >= k:
                break
        candidates = list(kept.values())
        shortfall = None if len(candidates) >= k else self._shortfall(k, len(candidates), tally, rounds)
        return PolicyResponse(
            candidates=candidates, shortfall=shortfall, usage=usage, prompt_version=prompts.POLICY.version
        )

    def _consider(self, text: str, page: Observation, kept: dict[str, Candidate], tally: _Tally) -> None:
        tally.replies += 1
        try:
            action = extract_action(text)
        except ActionParseError:
            tally.malformed += 1
            self.observer("malformed_action")
            return
        if not validate(action, page):
            tally.missing_element += 1
            self.observer("missing_element")
            return
        canonical = str(action)
        if canonical in kept:
            tally.duplicates += 1
            return
        kept[canonical] = Candidate(action=canonical, reasoning=reasoning_of(text), raw=text)

    def _shortfall(self, wanted: int, got: int, tally: _Tally, rounds: int) -> Shortfall:
        reason = (
            f"{got} distinct valid actions of {wanted} wanted after {tally.replies} replies in "
            f"{rounds} rounds: {tally.malformed} malformed, "
            f"{tally.missing_element} named elements not on the page, {tally.duplicates} duplicates"
        )
        return Shortfall(
            wanted=wanted,
            got=got,
            replies=tally.replies,
            malformed=tally.malformed,
            missing_element=tally.missing_element,
            duplicates=tally.duplicates,
            reason=reason,
        )
