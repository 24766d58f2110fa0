"""The search's model interfaces over the model services' verbs, answered over HTTP
(``ServiceClient``) or by in-process role objects (``InProcessClient``): the same adapters either way.

One request per role per expansion: the policy once for the node, the world model and the reward
model once each for all children (a batch over HTTP, concurrent calls in process). The failure
contract of ``services.search.mcts.interfaces`` is made here: a service that is unavailable
(``ServiceUnavailableError``) becomes ``ModelOutage``, one that refuses the token
(``UnauthorizedError``) ``ModelRefused``, a call (or batch item) that timed out
(``ServiceTimeoutError``) ``ModelTimeout``; everything else stays a per-item value. The job's own
limits on the calls (``JobSpec.policy_max_tokens``, ...) travel on each request.

Every call, good or bad, is written to a ``CallLog``; the runner stores the log's records in
``model_calls`` with the batch that made them, which is the job's cost and failure report.
"""

from __future__ import annotations

import time
from collections.abc import Awaitable, Callable, Sequence
from typing import Any, Protocol, TypeVar

from pydantic import BaseModel, ValidationError

from common.job_spec import JobSpec
from common.schemas import (
    CompareRequest,
    CompareResponse,
    PolicyRequest,
    ReflectionRequest,
    ReflectionResponse,
    RewardRequest,
    Usage,
    WorldModelRequest,
)
from services.client import (
    BatchItemError,
    ModelOutputError,
    ServiceTimeoutError,
    ServiceUnavailableError,
    UnauthorizedError,
)
from services.roles import RoleError, RoleInputError
from services.search.jobs import CallOutcome, CallRecord
from services.search.mcts import (
    ModelOutage,
    ModelRefused,
    Models,
    ModelTimeout,
    NodeState,
    Prediction,
    Proposal,
    Score,
    ScoreInput,
    UrlGuess,
)
from services.seeds import child_seed
from services.verbs import COMPARE, PREDICT, PREDICT_URL, PROPOSE, REFLECT, SCORE, Verb

REFLECTION = "reflection"  # the call-log role of a reflection (served by the reward service)
COMPARISON = "compare"  # the call-log role of a pruning judgement (served by the reward service)
# what a call was about: the node whose expansion it served, and the candidate action it
# predicted or scored (None for the policy's call on the node)
About = tuple[int | None, str | None]
T = TypeVar("T")


class Client(Protocol):
    async def call(self, verb: Verb, payload: BaseModel) -> Any: ...
    async def call_batch(self, verb: Verb, payloads: Sequence[BaseModel]) -> list[Any]: ...


def outcome_of(exc: BaseException) -> CallOutcome:
    """MALFORMED when a model answered with something unusable; ERROR when no (usable) answer came."""
    if isinstance(exc, RoleInputError):  # the request was refused: not the model's doing
        return CallOutcome.ERROR
    if isinstance(exc, RoleError | ModelOutputError | ValidationError | ValueError | TypeError):
        return CallOutcome.MALFORMED
    if isinstance(exc, BatchItemError) and exc.kind == "model_output":
        return CallOutcome.MALFORMED
    return CallOutcome.ERROR


def contract_error(role: str, exc: BaseException) -> BaseException:
    """The search-level error a whole call's failure stands for (see the module docstring)."""
    if isinstance(exc, UnauthorizedError):
        return ModelRefused(role, exc.detail)
    if isinstance(exc, ServiceTimeoutError):
        return ModelTimeout(role, exc.detail, exc.limit_s)
    if isinstance(exc, ServiceUnavailableError):
        return ModelOutage(role, str(exc))
    return exc


class CallLog:
    """The model calls of one job since the last ``drain``, and the wall time spent waiting on them.

    ``wait_s`` is wall time during which at least one call was in flight: with a batch of calls
    at once, the waits overlap and are counted once (what the engine's share of wall time needs).
    """

    def __init__(self) -> None:
        self._records: list[CallRecord] = []
        # hears each call as it ends (the job's phase shows the last one)
        self.on_call: Callable[[CallRecord], None] | None = None
        self.wait_s = 0.0
        self._in_flight = 0
        self._since = 0.0

    async def timed(self, call: Awaitable[T]) -> tuple[T, float]:
        """Await ``call`` as one model call: its result and its own latency."""
        started = time.perf_counter()
        if self._in_flight == 0:
            self._since = started
        self._in_flight += 1
        try:
            return await call, time.perf_counter() - started
        finally:
            self._in_flight -= 1
            if self._in_flight == 0:
                self.wait_s += time.perf_counter() - self._since

    def ok(
        self, role: str, usage: Usage, latency_s: float, phase: str | None = None, about: About = (None, None)
    ) -> None:
        """``about``: the expanded node the call served, and the candidate it predicted or scored."""
        tokens = (usage.prompt_tokens, usage.completion_tokens)
        node, action = about
        self._add(CallRecord(role, CallOutcome.OK, *tokens, latency_s, phase=phase, node=node, action=action))

    def failed(
        self,
        role: str,
        exc: BaseException,
        latency_s: float,
        phase: str | None = None,
        about: About = (None, None),
    ) -> None:
        usage = getattr(exc, "usage", None) or Usage()
        message = f"{type(exc).__name__}: {exc}"[:2000]
        tokens = (usage.prompt_tokens, usage.completion_tokens)
        node, action = about
        outcome = outcome_of(exc)
        self._add(CallRecord(role, outcome, *tokens, latency_s, message, phase, node=node, action=action))

    def _add(self, record: CallRecord) -> None:
        self._records.append(record)
        if self.on_call is not None:
            self.on_call(record)

    def drain(self) -> list[CallRecord]:
        records, self._records = self._records, []
        return records


async def _one(
    log: CallLog, client: Client, verb: Verb, request: BaseModel, role: str, node: int | None = None
) -> Any:
    """One call, logged (``node``: the node it expands); a failure is raised (as ``contract_error`` says)."""
    started = time.perf_counter()
    try:
        response, elapsed = await log.timed(client.call(verb, request))
    except Exception as exc:
        log.failed(role, exc, time.perf_counter() - started, about=(node, None))
        raised = contract_error(verb.role, exc)
        if raised is exc:
            raise
        raise raised from exc
    log.ok(role, response.usage, response.usage.latency_s or elapsed, about=(node, None))
    return response


async def _batch(
    log: CallLog,
    client: Client,
    verb: Verb,
    requests: list[Any],
    phase: str | list[str] | None = None,
    about: list[About] | None = None,
) -> list[Any]:
    """One batch, one logged call per item (with the item's ``phase`` and ``about``); a failure of
    the whole request fails every item, and an outage or refusal of the service is raised."""
    role = verb.role
    phases = phase if isinstance(phase, list) else [phase] * len(requests)
    subjects = about or [(None, None)] * len(requests)
    started = time.perf_counter()
    try:
        results, elapsed = await log.timed(client.call_batch(verb, requests))
        results = list(results)
        if len(results) != len(requests):
            raise ValueError(f"{role}: {len(results)} results for {len(requests)} requests")
    except Exception as exc:  # the whole request failed: every item failed with it
        elapsed = time.perf_counter() - started
        for item_phase, subject in zip(phases, subjects, strict=True):
            log.failed(role, exc, elapsed, item_phase, subject)
        raised = contract_error(role, exc)
        if raised is not exc:
            raise raised from exc
        return [exc] * len(requests)
    for result, item_phase, subject in zip(results, phases, subjects, strict=True):
        if isinstance(result, Exception):
            log.failed(role, result, elapsed, item_phase, subject)
        else:
            log.ok(role, result.usage, result.usage.latency_s or elapsed, item_phase, subject)
    for result in results:  # an item the service's backend timed out on: the whole batch waits
        if isinstance(result, ServiceTimeoutError):
            raise contract_error(role, result) from result
    return results


class ServiceProposer:
    """``Proposer`` over the policy's ``propose``."""

    def __init__(self, client: Client, log: CallLog, spec: JobSpec | None = None) -> None:
        self._client = client
        self._log = log
        self._spec = spec or JobSpec()

    async def propose(self, state: NodeState) -> Proposal:
        request = PolicyRequest(
            objective=state.objective,
            observation=state.observation,
            url=state.url,
            history=state.history,
            k=state.k,
            seed=state.seed,
            max_tokens=self._spec.policy_max_tokens,
            samples=self._spec.policy_samples,
            rounds=self._spec.policy_rounds,
        )
        response = await _one(self._log, self._client, PROPOSE, request, PROPOSE.role, state.node_id)
        error = response.shortfall.reason or None if response.shortfall else None
        return Proposal(candidates=list(response.candidates), usage=response.usage, error=error)


class ServicePredictor:
    """``Predictor`` over batches of the world model's ``predict`` and ``predict_url``; the calls
    are logged by phase: ``full`` (one phase), ``url`` (up to the URL), ``page`` (the rest)."""

    def __init__(self, client: Client, log: CallLog, spec: JobSpec | None = None) -> None:
        self._client = client
        self._log = log
        self._max_tokens = (spec or JobSpec()).world_model_max_tokens

    async def predict(self, state: NodeState, actions: list[str]) -> list[Prediction | Exception]:
        requests = _requests(state, actions, self._max_tokens)
        results = await _batch(self._log, self._client, PREDICT, requests, "full", _about(state, actions))
        return [_prediction(r) for r in results]

    async def predict_urls(self, state: NodeState, actions: list[str]) -> list[UrlGuess | Exception]:
        requests = _requests(state, actions, self._max_tokens)
        results = await _batch(self._log, self._client, PREDICT_URL, requests, "url", _about(state, actions))
        return [
            r if isinstance(r, Exception) else UrlGuess(r.url, r.draft, r.usage, r.observation)
            for r in results
        ]

    async def finish_pages(
        self, state: NodeState, actions: list[str], guesses: list[UrlGuess]
    ) -> list[Prediction | Exception]:
        requests = [
            r.model_copy(update={"draft": g.draft or None})
            for r, g in zip(_requests(state, actions, self._max_tokens), guesses, strict=True)
        ]
        phases = ["page" if g.draft else "full" for g in guesses]  # a known URL's page: from scratch
        results = await _batch(self._log, self._client, PREDICT, requests, phases, _about(state, actions))
        return [_prediction(r) for r in results]


def _requests(state: NodeState, actions: list[str], max_tokens: int | None) -> list[WorldModelRequest]:
    return [
        WorldModelRequest(
            observation=state.observation,
            url=state.url,
            action=action,
            objective=state.objective,
            url_history=state.url_history,
            seed=None if state.seed is None else child_seed(state.seed, j),
            max_tokens=max_tokens,
        )
        for j, action in enumerate(actions)
    ]


def _about(state: NodeState, actions: list[str]) -> list[About]:
    return [(state.node_id, action) for action in actions]


def _prediction(result: Any) -> Prediction | Exception:
    if isinstance(result, Exception):
        return result
    return Prediction(observation=result.observation, url=result.url, usage=result.usage, note=result.note)


class ServiceScorer:
    """``Scorer`` over a batch of the reward model's ``score``."""

    def __init__(self, client: Client, log: CallLog, spec: JobSpec | None = None) -> None:
        self._client = client
        self._log = log
        self._max_tokens = (spec or JobSpec()).reward_max_tokens

    async def score(self, objective: str, items: list[ScoreInput]) -> list[Score | Exception]:
        requests = [
            RewardRequest(
                objective=objective,
                trajectory=item.trajectory,
                observation=item.observation,
                url=item.url,
                seed=item.seed,
                max_tokens=self._max_tokens,
            )
            for item in items
        ]
        about = [(item.parent_id, item.trajectory[-1].action if item.trajectory else None) for item in items]
        results = await _batch(self._log, self._client, SCORE, requests, about=about)
        return [
            r if isinstance(r, Exception) else Score(r.score, r.reason, r.value, r.usage) for r in results
        ]


class ServiceReflector:
    """The trajectory extractor's ``Reflector`` over the reward judge's ``reflect``."""

    def __init__(self, client: Client, log: CallLog, spec: JobSpec | None = None) -> None:
        self._client = client
        self._log = log
        self._max_tokens = (spec or JobSpec()).reward_max_tokens

    async def reflect(self, req: ReflectionRequest) -> ReflectionResponse:
        if req.max_tokens is None and self._max_tokens is not None:
            req = req.model_copy(update={"max_tokens": self._max_tokens})
        return await _one(self._log, self._client, REFLECT, req, REFLECTION)


class ServiceComparer:
    """The pruning judge's calls (``JudgeComparer``'s ``ask``) over the reward judge's ``compare``."""

    def __init__(self, client: Client, log: CallLog) -> None:
        self._client = client
        self._log = log

    async def compare(self, req: CompareRequest) -> CompareResponse:
        return await _one(self._log, self._client, COMPARE, req, COMPARISON)


def service_models(
    clients: dict[str, Client], log: CallLog, *, url_first: bool = False, spec: JobSpec | None = None
) -> Models:
    """The search's models over the three roles' clients (``ServiceClient`` or ``InProcessClient``);
    ``spec``: the job's limits on the calls, sent with each request."""
    return Models(
        proposer=ServiceProposer(clients["policy"], log, spec),
        predictor=ServicePredictor(clients["world_model"], log, spec),
        scorer=ServiceScorer(clients["reward"], log, spec),
        url_first=url_first,
    )
