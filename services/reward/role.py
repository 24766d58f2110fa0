"""The reward role: the paper's 1-5 rubric for a step, and the rollback reflection.

A reply without a parsable ``Score: N`` is retried with a derived seed and then reported as a
``RoleError``; it is never scored as 0 or 1, since the search would then silently prune a branch
because the judge wrote the wrong format.
"""

from __future__ import annotations

from common import prompts
from common.llm import LLMBackend
from common.schemas import ReflectionRequest, ReflectionResponse, RewardRequest, RewardResponse, Usage
from common.settings import RewardSettings
from services.roles import ParseObserver, RoleError, attempt_seed, ignore_parse_failure, parse_page, usage_of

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

    async def _generate(
        self, messages: list[dict[str, str]], seed: int | None, attempt: int
    ) -> tuple[str, Usage]:
        generation = await self.backend.generate(
            messages,
            n=1,
            temperature=self.settings.llm.temperature,
            max_tokens=self.settings.llm.max_tokens,
            seed=attempt_seed(seed, attempt),
        )
        return generation.texts[0], usage_of(generation)

    async def score(self, req: RewardRequest) -> RewardResponse:
        parse_page(req.observation, "observation")
        messages = prompts.reward_messages(
            objective=req.objective, trajectory=req.trajectory, observation=req.observation, url=req.url
        )
        usage = Usage()
        problem = ""
        attempts = self.settings.retries + 1
        for attempt in range(attempts):
            reply, used = await self._generate(messages, req.seed, attempt)
            usage = usage + used
            try:
                score, reason = prompts.parse_reward(reply)
            except ValueError as exc:
                problem = str(exc)
                self.observer("malformed_score")
                continue
            return RewardResponse(
                score=score,
                reason=reason,
                value=value_of(score),
                usage=usage,
                prompt_version=prompts.REWARD.version,
            )
        raise RoleError(f"reward model gave no parsable score in {attempts} attempts; last: {problem}", usage)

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
        usage = Usage()
        problem = ""
        attempts = self.settings.retries + 1
        for attempt in range(attempts):
            reply, used = await self._generate(messages, req.seed, attempt)
            usage = usage + used
            try:
                reflection = prompts.extract_reflection(reply)
            except ValueError as exc:
                problem = str(exc)
                self.observer("malformed_reflection")
                continue
            return ReflectionResponse(
                reflection=reflection, usage=usage, prompt_version=prompts.REFLECTION.version
            )
        raise RoleError(
            f"reward model gave no usable reflection in {attempts} attempts; last: {problem}", usage
        )
