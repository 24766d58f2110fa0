"""The reward role: the paper's 1-5 rubric for a step, the rollback reflection, and the
redundancy judgement that pruning asks for (``compare``).

A reply without a parsable ``Score: N`` is retried with a derived seed and then reported as a
``RoleError``; it is never scored as 0 or 1, since the search would then silently prune a branch
because the judge wrote the wrong format.
"""

from __future__ import annotations

from common import prompts
from common.llm import LLMBackend
from common.schemas import (
    CompareRequest,
    CompareResponse,
    ReflectionRequest,
    ReflectionResponse,
    RewardRequest,
    RewardResponse,
)
from common.settings import RewardSettings
from services.roles import ParseObserver, RoleError, generate_until_parsed, ignore_parse_failure, parse_page

__all__ = ["Reward", "RoleError", "value_of"]


def value_of(score: int) -> float:
    """The search's value of a 1-5 score: 1 -> 0.0, 5 -> 1.0, linear between."""
    return (score - 1) / 4


class Reward:
    def __init__(
        self, backend: LLMBackend, settings: RewardSettings, observer: ParseObserver = ignore_parse_failure
    ) -> None:
        self.backend = backend
        self.settings = settings
        self.observer = observer

    async def score(self, req: RewardRequest) -> RewardResponse:
        parse_page(req.observation, "observation")
        messages = prompts.reward_messages(
            objective=req.objective, trajectory=req.trajectory, observation=req.observation, url=req.url
        )
        (score, reason), usage = await generate_until_parsed(
            self.backend,
            self.settings,
            messages,
            req.seed,
            lambda completion: prompts.parse_reward(completion.text),
            malformed="malformed_score",
            observer=self.observer,
            failure="reward model gave no parsable score",
            max_tokens=req.max_tokens,
        )
        return RewardResponse(
            score=score,
            reason=reason,
            value=value_of(score),
            usage=usage,
            prompt_version=prompts.REWARD.version,
        )

    async def reflect(self, req: ReflectionRequest) -> ReflectionResponse:
        parse_page(req.parent_observation, "parent_observation")
        parse_page(req.failed_observation, "failed_observation")
        messages = prompts.reflection_messages(
            objective=req.objective,
            trajectory=req.trajectory,
            parent_observation=req.parent_observation,
            failed_action=req.failed_action,
            failed_observation=req.failed_observation,
            failed_reasoning=req.failed_reasoning,
            parent_url=req.parent_url,
            failed_url=req.failed_url,
        )
        reflection, usage = await generate_until_parsed(
            self.backend,
            self.settings,
            messages,
            req.seed,
            lambda completion: prompts.extract_reflection(completion.text),
            malformed="malformed_reflection",
            observer=self.observer,
            failure="reward model gave no usable reflection",
            max_tokens=req.max_tokens,
        )
        return ReflectionResponse(
            reflection=reflection, usage=usage, prompt_version=prompts.REFLECTION.version
        )

    async def compare(self, req: CompareRequest) -> CompareResponse:
        """Whether two sibling actions are redundant (the paper's GPT-4 judgement for pruning)."""
        messages = prompts.compare_messages(
            objective=req.objective,
            page=req.page,
            url=req.url,
            action_a=req.a.action,
            observation_a=req.a.observation,
            url_a=req.a.url,
            action_b=req.b.action,
            observation_b=req.b.observation,
            url_b=req.b.url,
        )
        (redundant, reason), usage = await generate_until_parsed(
            self.backend,
            self.settings,
            messages,
            req.seed,
            lambda completion: prompts.parse_compare(completion.text),
            malformed="malformed_compare",
            observer=self.observer,
            failure="reward model gave no parsable redundancy answer",
        )
        return CompareResponse(
            redundant=redundant, reason=reason, usage=usage, prompt_version=prompts.COMPARE.version
        )
