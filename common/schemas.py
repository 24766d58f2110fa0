"""Pydantic models for everything that crosses a process boundary.

The three model services, their HTTP clients, the search worker and the REST API all speak these.
Actions travel as their canonical WebArena string (``click [1234]``) and pages as WebArena
accessibility-tree text; both are validated by ``common.actions`` / ``common.observation`` at the
edges, so a payload here is always the exact text a model reads or writes.
"""

from __future__ import annotations

from typing import Annotated, Generic, TypeVar

from pydantic import BaseModel, Field

T = TypeVar("T")

# A sampling seed every backend can take: torch's generator and vLLM/OpenAI seeds are 64-bit, and a
# seed outside that range would fail inside the backend instead of being refused with a reason.
Seed = Annotated[int, Field(ge=-(2**63), le=2**63 - 1)]


class Usage(BaseModel):
    """Token and latency accounting for one role call (summed over its retries)."""

    prompt_tokens: int = 0
    completion_tokens: int = 0
    latency_s: float = 0.0
    calls: int = 0

    @property
    def total_tokens(self) -> int:
        return self.prompt_tokens + self.completion_tokens

    def __add__(self, other: Usage) -> Usage:
        return Usage(
            prompt_tokens=self.prompt_tokens + other.prompt_tokens,
            completion_tokens=self.completion_tokens + other.completion_tokens,
            latency_s=self.latency_s + other.latency_s,
            calls=self.calls + other.calls,
        )


class HistoryStep(BaseModel):
    """One earlier step of a trajectory: the page the agent saw, why it acted, what it did."""

    observation: str = Field(description="accessibility-tree text of the page before the action")
    url: str = ""
    reasoning: str = ""
    action: str = Field(description="canonical WebArena action string")


# --- policy -------------------------------------------------------------------------------------


class PolicyRequest(BaseModel):
    objective: str = Field(min_length=1)
    observation: str = Field(min_length=1)
    url: str = ""
    history: list[HistoryStep] = Field(default_factory=list)
    k: int | None = Field(default=None, ge=1, le=32, description="distinct candidates wanted")
    seed: Seed | None = None
    temperature: float | None = Field(default=None, ge=0.0, le=2.0)
    max_tokens: int | None = Field(
        default=None, ge=1, le=65_536, description="tokens per reply (null: the role's setting)"
    )
    samples: int | None = Field(default=None, ge=1, le=64, description="replies per round (null: the role's)")
    rounds: int | None = Field(default=None, ge=1, le=10, description="rounds at most (null: the role's)")


class Candidate(BaseModel):
    action: str = Field(description="canonical WebArena action string")
    reasoning: str = ""
    raw: str = Field(default="", description="the model reply it came from")


class Shortfall(BaseModel):
    """Why the policy returned fewer than k candidates."""

    wanted: int
    got: int
    replies: int = 0
    malformed: int = 0
    missing_element: int = 0
    duplicates: int = 0
    reason: str = ""


class PolicyResponse(BaseModel):
    candidates: list[Candidate]
    shortfall: Shortfall | None = None
    usage: Usage = Field(default_factory=Usage)
    prompt_version: str = ""


# --- world model --------------------------------------------------------------------------------


class WorldModelRequest(BaseModel):
    observation: str = Field(min_length=1)
    url: str = ""
    action: str = Field(min_length=1)
    objective: str = ""
    url_history: list[str] = Field(default_factory=list, description="earlier URLs, oldest first (go_back)")
    seed: Seed | None = None
    draft: str | None = Field(
        default=None,
        description="predict: the reply so far (predict_url's), continued to the page instead of "
        "predicting from scratch",
    )
    max_tokens: int | None = Field(
        default=None, ge=1, le=65_536, description="tokens per reply (null: the role's setting)"
    )


class WorldModelResponse(BaseModel):
    observation: str
    url: str
    url_source: str = Field(default="", description="goto | history | model | derived")
    usage: Usage = Field(default_factory=Usage)
    prompt_version: str = ""
    note: str = Field(default="", description="set when a draft could not be continued (one call instead)")


class UrlPrediction(BaseModel):
    """The first of two phases: the world model's reply up to the next page's URL."""

    url: str
    url_source: str = Field(description="goto | history | model | derived")
    draft: str = Field(description="the reply so far; predict continues it to the page on a cache miss")
    observation: str | None = Field(default=None, description="the page, when the reply already holds it")
    usage: Usage = Field(default_factory=Usage)
    prompt_version: str = ""


# --- reward -------------------------------------------------------------------------------------


class RewardRequest(BaseModel):
    objective: str = Field(min_length=1)
    trajectory: list[HistoryStep] = Field(
        default_factory=list, description="steps up to and including this one"
    )
    observation: str = Field(min_length=1, description="the page the last action led to")
    url: str = ""
    seed: Seed | None = None
    max_tokens: int | None = Field(
        default=None, ge=1, le=65_536, description="tokens per reply (null: the role's setting)"
    )


class RewardResponse(BaseModel):
    score: int = Field(ge=1, le=5)
    reason: str
    value: float = Field(ge=0.0, le=1.0, description="(score - 1) / 4, what the search uses")
    usage: Usage = Field(default_factory=Usage)
    prompt_version: str = ""


# --- batches ------------------------------------------------------------------------------------


class BatchRequest(BaseModel, Generic[T]):
    items: list[T] = Field(min_length=1)


class BatchItemResult(BaseModel, Generic[T]):
    """One item of a batch: a result, or the error that item met (the others still succeed)."""

    ok: bool
    result: T | None = None
    error: str | None = None
    usage: Usage | None = Field(default=None, description="a failed item: the tokens it spent anyway")


class BatchResponse(BaseModel, Generic[T]):
    results: list[BatchItemResult[T]]
    usage: Usage = Field(default_factory=Usage)


class ErrorBody(BaseModel):
    """The body of every 4xx/5xx answer the services give."""

    detail: str
    kind: str = "error"
    # tokens the model spent before the failure (a reply that could not be parsed still cost them)
    usage: Usage | None = None


# --- rollback reflection (served by the reward service: the same judge model that scores steps) ----


class ReflectionRequest(BaseModel):
    """A failed sibling S under parent P: ask the LLM why S was wrong and that going back to P fixes it."""

    objective: str = Field(min_length=1)
    trajectory: list[HistoryStep] = Field(default_factory=list, description="steps from the root to P")
    parent_observation: str = Field(min_length=1)
    parent_url: str = ""
    failed_action: str = Field(min_length=1)
    failed_reasoning: str = ""
    failed_observation: str = Field(min_length=1, description="the page the failed action led to")
    failed_url: str = ""
    seed: Seed | None = None
    max_tokens: int | None = Field(
        default=None, ge=1, le=65_536, description="tokens per reply (null: the role's setting)"
    )


class ReflectionResponse(BaseModel):
    reflection: str = Field(min_length=1)
    usage: Usage = Field(default_factory=Usage)
    prompt_version: str = ""


# --- redundancy of two sibling actions (served by the reward service: the paper asks GPT-4) -------


class ComparedAction(BaseModel):
    """One of two sibling actions, with the page it led to (the world model's prediction)."""

    action: str = Field(min_length=1)
    observation: str = ""
    url: str = ""


class CompareRequest(BaseModel):
    """Two actions proposed on one page: are they redundant (pruning merges one into the other)?"""

    objective: str = ""
    page: str = Field("", description="the page both actions were proposed on")
    url: str = Field("", description="that page's URL")
    a: ComparedAction
    b: ComparedAction
    seed: Seed | None = None


class CompareResponse(BaseModel):
    redundant: bool
    reason: str = ""
    usage: Usage = Field(default_factory=Usage)
    prompt_version: str = ""
