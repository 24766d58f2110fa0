"""The search's three model interfaces over roles or services, counted, for fidelity and baselines.

``services.search.mcts`` defines ``Proposer`` / ``Predictor`` / ``Scorer``; here each is made from
the one coroutine a role object and its HTTP client share (``Policy.propose`` /
``PolicyClient.propose``, ``WorldModel.predict`` / ``WorldModelClient.predict``,
``Reward.score`` / ``RewardClient.score``), so fidelity and the baselines run on in-process models
and on deployed services alike. :class:`Meter` counts every model call the way the search's cost
log does: one call per request (a role's retries are inside its usage), and tokens from usage.
A request that raises is one failed call and comes back as its exception, never raised.

Only the interfaces' public names are used (``services.search.mcts``), so these adapters do not
depend on how the search service wires its own.
"""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field

from common.llm import build_backend
from common.schemas import (
    PolicyRequest,
    PolicyResponse,
    RewardRequest,
    RewardResponse,
    Usage,
    WorldModelRequest,
    WorldModelResponse,
)
from common.settings import Settings
from services.search.mcts import Models, NodeState, Prediction, Proposal, Score, ScoreInput


@dataclass
class Meter:
    """Model calls and tokens by role."""

    calls: dict[str, int] = field(default_factory=dict)
    failures: dict[str, int] = field(default_factory=dict)
    prompt_tokens: int = 0
    completion_tokens: int = 0

    def add(self, role: str, usage: Usage | None, failed: bool = False) -> None:
        self.calls[role] = self.calls.get(role, 0) + 1
        if failed:
            self.failures[role] = self.failures.get(role, 0) + 1
        if usage is not None:
            self.prompt_tokens += usage.prompt_tokens
            self.completion_tokens += usage.completion_tokens

    @property
    def total_calls(self) -> int:
        return sum(self.calls.values())

    @property
    def total_tokens(self) -> int:
        return self.prompt_tokens + self.completion_tokens


def _usage_of(exc: BaseException) -> Usage | None:
    usage = getattr(exc, "usage", None)
    return usage if isinstance(usage, Usage) else None


class MeteredProposer:
    def __init__(self, propose: Callable[[PolicyRequest], Awaitable[PolicyResponse]], meter: Meter) -> None:
        self._propose, self.meter = propose, meter

    async def propose(self, state: NodeState) -> Proposal:
        request = PolicyRequest(
            objective=state.objective,
            observation=state.observation,
            url=state.url,
            history=state.history,
            k=state.k,
            seed=state.seed,
        )
        try:
            response = await self._propose(request)
        except Exception as exc:
            self.meter.add("policy", _usage_of(exc), failed=True)
            raise
        self.meter.add("policy", response.usage)
        reason = response.shortfall.reason or None if response.shortfall else None
        return Proposal(candidates=list(response.candidates), usage=response.usage, error=reason)


class MeteredPredictor:
    def __init__(
        self, predict: Callable[[WorldModelRequest], Awaitable[WorldModelResponse]], meter: Meter
    ) -> None:
        self._predict, self.meter = predict, meter

    async def _one(self, request: WorldModelRequest) -> Prediction | Exception:
        try:
            response = await self._predict(request)
        except Exception as exc:
            self.meter.add("world_model", _usage_of(exc), failed=True)
            return exc
        self.meter.add("world_model", response.usage)
        return Prediction(observation=response.observation, url=response.url, usage=response.usage)

    async def predict(self, state: NodeState, actions: list[str]) -> list[Prediction | Exception]:
        requests = [
            WorldModelRequest(
                observation=state.observation,
                url=state.url,
                action=action,
                objective=state.objective,
                url_history=state.url_history,
                seed=None if state.seed is None else state.seed + j,
            )
            for j, action in enumerate(actions)
        ]
        return list(await asyncio.gather(*(self._one(r) for r in requests)))


class MeteredScorer:
    def __init__(self, score: Callable[[RewardRequest], Awaitable[RewardResponse]], meter: Meter) -> None:
        self._score, self.meter = score, meter

    async def _one(self, request: RewardRequest) -> Score | Exception:
        try:
            response = await self._score(request)
        except Exception as exc:
            self.meter.add("reward", _usage_of(exc), failed=True)
            return exc
        self.meter.add("reward", response.usage)
        return Score(response.score, response.reason, response.value, response.usage)

    async def score(self, objective: str, items: list[ScoreInput]) -> list[Score | Exception]:
        requests = [
            RewardRequest(
                objective=objective,
                trajectory=i.trajectory,
                observation=i.observation,
                url=i.url,
                seed=i.seed,
            )
            for i in items
        ]
        return list(await asyncio.gather(*(self._one(r) for r in requests)))


@dataclass
class RoleSet:
    """In-process role objects built from settings, and the search's models over them.

    Roles whose backend settings are equal share one backend (one SmolLM2 in memory, not three).
    """

    policy: object | None
    world_model: object | None
    reward: object | None
    meter: Meter
    backends: list[object] = field(default_factory=list)

    def models(self) -> Models:
        return Models(
            proposer=MeteredProposer(self.policy.propose, self.meter),  # type: ignore[union-attr]
            predictor=MeteredPredictor(self.world_model.predict, self.meter),  # type: ignore[union-attr]
            scorer=MeteredScorer(self.reward.score, self.meter),  # type: ignore[union-attr]
        )

    async def aclose(self) -> None:
        for backend in self.backends:
            await backend.aclose()  # type: ignore[attr-defined]


def roles_from_settings(
    settings: Settings,
    roles: tuple[str, ...] = ("policy", "world_model", "reward"),
    meter: Meter | None = None,
) -> RoleSet:
    """The named roles over the backends ``settings`` configure (what ``websynth serve`` would run)."""
    from services.policy.role import Policy
    from services.reward.role import Reward
    from services.world_model.role import WorldModel

    backends: dict[str, object] = {}

    def backend(section: object) -> object:
        key = section.llm.model_dump_json()  # type: ignore[attr-defined]
        if key not in backends:
            backends[key] = build_backend(section.llm)  # type: ignore[attr-defined]
        return backends[key]

    built = {
        "policy": (Policy, settings.policy),
        "world_model": (WorldModel, settings.world_model),
        "reward": (Reward, settings.reward),
    }
    made = {name: cls(backend(section), section) for name, (cls, section) in built.items() if name in roles}
    return RoleSet(
        policy=made.get("policy"),
        world_model=made.get("world_model"),
        reward=made.get("reward"),
        meter=meter or Meter(),
        backends=list(backends.values()),
    )
