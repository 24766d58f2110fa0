"""The reward role: the paper's 1-5 rubric for a step, and the rollback reflection.

A reply without a parsable ``Score: N`` is retried with a derived seed and then reported as a
``RoleError``; it is never scored as 0 or 1, since the search would then silently prune a branch
because the judge wrote the wrong format.
"""

from __future__ import annotations

from common import prompts
from common.llm import LLMBackend
from common.schemas import ReflectionRequest, ReflectionResponse, RewardRequest, RewardResponse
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
        )
        return ReflectionResponse(
            reflection=reflection, usage=usage, prompt_version=prompts.REFLECTION.version
        )
