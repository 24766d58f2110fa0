"""The search's three model interfaces over roles or services, counted, for fidelity and baselines.

``services.search.mcts`` defines ``Proposer`` / ``Predictor`` / ``Scorer``; here each is made from
the one coroutine a role object and its HTTP client share (``Policy.propose`` /
``PolicyClient.propose``, ``WorldModel.predict`` / ``WorldModelClient.predict``,
``Reward.score`` / ``RewardClient.score``), so fidelity and the baselines run on in-process models
and on deployed services alike (a request that raises comes back as its exception). :func:`metered`
wraps any implementation of the interfaces and counts every model call in a :class:`Meter` the
way the search's cost log does: one call per request (a role's retries are inside its usage), and
tokens from usage.

Only the interfaces' public names are used (``services.search.mcts``), so these adapters do not
depend on how the search service wires its own.
"""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from typing import Any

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

    def reset(self) -> None:
        self.calls, self.failures = {}, {}
        self.prompt_tokens = self.completion_tokens = 0

    def to_dict(self) -> dict[str, Any]:
        return {"calls": dict(self.calls), "failures": dict(self.failures), "tokens": self.total_tokens}

    @property
    def total_calls(self) -> int:
        return sum(self.calls.values())

    @property
    def total_tokens(self) -> int:
        return self.prompt_tokens + self.completion_tokens


def _usage_of(exc: BaseException) -> Usage | None:
    usage = getattr(exc, "usage", None)
    return usage if isinstance(usage, Usage) else None


# --- the interfaces over a role's (or its client's) coroutine ----------------------------------


class RoleProposer:
    def __init__(self, propose: Callable[[PolicyRequest], Awaitable[PolicyResponse]]) -> None:
        self._propose = propose

    async def propose(self, state: NodeState) -> Proposal:
        request = PolicyRequest(
            objective=state.objective,
            observation=state.observation,
            url=state.url,
            history=state.history,
            k=state.k,
            seed=state.seed,
        )
        response = await self._propose(request)
        reason = response.shortfall.reason or None if response.shortfall else None
        return Proposal(candidates=list(response.candidates), usage=response.usage, error=reason)


class RolePredictor:
    def __init__(self, predict: Callable[[WorldModelRequest], Awaitable[WorldModelResponse]]) -> None:
        self._predict = predict

    async def _one(self, request: WorldModelRequest) -> Prediction | Exception:
        try:
            response = await self._predict(request)
        except Exception as exc:
            return exc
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


class RoleScorer:
    def __init__(self, score: Callable[[RewardRequest], Awaitable[RewardResponse]]) -> None:
        self._score = score

    async def _one(self, request: RewardRequest) -> Score | Exception:
        try:
            response = await self._score(request)
        except Exception as exc:
            return exc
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


# --- counting, over any implementation of the interfaces --------------------------------------


class MeteredProposer:
    def __init__(self, inner: Any, meter: Meter) -> None:
        self.inner, self.meter = inner, meter

    async def propose(self, state: NodeState) -> Proposal:
        try:
            proposal = await self.inner.propose(state)
        except Exception as exc:
            self.meter.add("policy", _usage_of(exc), failed=True)
            raise
        self.meter.add("policy", proposal.usage)
        return proposal


class MeteredPredictor:
    def __init__(self, inner: Any, meter: Meter) -> None:
        self.inner, self.meter = inner, meter

    async def predict(self, state: NodeState, actions: list[str]) -> list[Prediction | Exception]:
        results = await self.inner.predict(state, actions)
        for r in results:
            failed = isinstance(r, Exception)
            self.meter.add("world_model", _usage_of(r) if failed else r.usage, failed=failed)
        return results


class MeteredScorer:
    def __init__(self, inner: Any, meter: Meter) -> None:
        self.inner, self.meter = inner, meter

    async def score(self, objective: str, items: list[ScoreInput]) -> list[Score | Exception]:
        results = await self.inner.score(objective, items)
        for r in results:
            failed = isinstance(r, Exception)
            self.meter.add("reward", _usage_of(r) if failed else r.usage, failed=failed)
        return results


def metered(models: Models, meter: Meter) -> Models:
    """``models`` with every call counted in ``meter`` (one per candidate list, page, score)."""
    return Models(
        proposer=MeteredProposer(models.proposer, meter),
        predictor=MeteredPredictor(models.predictor, meter),
        scorer=MeteredScorer(models.scorer, meter),
    )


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

    def models(self, meter: Meter | None = None) -> Models:
        """The roles as the search's interfaces, counted in ``meter`` (default: the set's own)."""
        return metered(
            Models(
                proposer=RoleProposer(self.policy.propose),  # type: ignore[union-attr]
                predictor=RolePredictor(self.world_model.predict),  # type: ignore[union-attr]
                scorer=RoleScorer(self.reward.score),  # type: ignore[union-attr]
            ),
            meter or self.meter,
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
        # the roles pass temperature and max_tokens per call: they do not make another backend
        key = section.llm.model_dump_json(exclude={"temperature", "max_tokens"})  # type: ignore[attr-defined]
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
