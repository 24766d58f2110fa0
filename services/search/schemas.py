"""The search REST API's request and response bodies.

A job's knobs are the job spec's (``common.job_spec``): a submission overrides some of them
(``SearchOptions``), the resolved spec is stored with the job and shown as its ``settings``.
"""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any, Literal

from pydantic import AfterValidator, BaseModel, ConfigDict, Field

from common.job_spec import SearchOptions

JobStatusName = Literal["queued", "running", "succeeded", "failed", "cancelled"]


def storable(value: str) -> str:
    """Refuse text the job store cannot keep: PostgreSQL text and jsonb hold no NUL character."""
    if "\x00" in value:
        raise ValueError("must not contain NUL (\\u0000) characters")
    return value


StoredText = Annotated[str, AfterValidator(storable)]


class JobCreate(SearchOptions):
    """One search task: what to achieve, from which page."""

    objective: StoredText = Field(min_length=1, max_length=10_000)
    start_url: StoredText = Field(default="", max_length=10_000)
    observation: StoredText = Field(
        min_length=1, description="the start page as WebArena accessibility-tree text"
    )
    task_id: StoredText | None = Field(default=None, max_length=128)


class FromRow(BaseModel):
    """A response read off a table row (``model_validate(row)``); a field named otherwise than its
    column says which column with ``validation_alias``."""

    model_config = ConfigDict(from_attributes=True, populate_by_name=True)


class Progress(FromRow):
    iterations: int
    nodes: int = Field(validation_alias="node_count")
    best_value: float
    cache_hits: int
    cache_misses: int
    cache_saved: int = Field(description="world-model calls (or their page halves) the URL cache saved")
    trajectories: int = Field(validation_alias="trajectory_count")
    search_time_s: float


class RoleCost(BaseModel):
    calls: int = 0
    failures: int = 0
    prompt_tokens: int = 0
    completion_tokens: int = 0
    latency_s: float = 0.0


class Cost(FromRow):
    prompt_tokens: int
    completion_tokens: int
    total_tokens: int
    model_calls: int
    model_failures: int
    by_role: dict[str, RoleCost] = Field(default_factory=dict)
    world_model_by_phase: dict[str, RoleCost] = Field(
        default_factory=dict,
        description="full: one call per page; url: the reply up to the URL (url_first); page: its rest",
    )


class JobSummary(FromRow):
    id: str
    status: JobStatusName
    objective: str
    start_url: str
    task_id: str | None
    stop_reason: str | None
    cancel_requested: bool
    error: str | None
    iterations: int
    nodes: int = Field(validation_alias="node_count")
    best_value: float
    created_at: datetime
    finished_at: datetime | None


class JobDetail(JobSummary):
    settings: dict[str, Any] = Field(description="the job spec as stored (every knob of JobSpec)")
    attempts: int
    worker_id: str | None
    started_at: datetime | None
    updated_at: datetime
    progress: Progress
    cost: Cost
    notes: list[str] = Field(default_factory=list, description="what the search had to work around")


class JobPage(BaseModel):
    items: list[JobSummary]
    total: int
    limit: int
    offset: int
    next_offset: int | None = Field(description="the offset of the next page, null on the last page")


class RejectedConfig(BaseModel):
    index: int = Field(description="position of the config in the submitted file")
    task_id: str | None = None
    reason: str


class BulkResult(BaseModel):
    accepted: list[JobSummary]
    rejected: list[RejectedConfig]


class TreeNode(FromRow):
    id: int = Field(validation_alias="node_index")
    parent_id: int | None = Field(validation_alias="parent_index")
    depth: int
    action: str | None
    reasoning: str
    observation: str
    url: str
    score: int | None
    reason: str
    reward_value: float | None
    value: float
    visits: int
    terminal: bool
    terminal_reason: str | None
    expanded: bool
    unexpandable_reason: str | None
    page_cache: str | None = Field(
        default=None, description="hit: the page came from the URL cache; miss: it was stored there"
    )


class TreeView(BaseModel):
    job_id: str
    objective: str
    nodes: list[TreeNode]


class TrajectoryStepView(FromRow):
    """One training sample: on ``node_id``'s page the agent should answer ``messages[-1]``."""

    node_id: int
    action: str
    messages: list[dict[str, str]] = Field(description="system, user (the policy prompt), assistant")


class TrajectoryView(FromRow):
    ordinal: int
    kind: Literal["valuable", "rollback"]
    node_path: list[int] = Field(description="rollback: root..P, S, P, C, ..., target")
    value: float
    steps: list[TrajectoryStepView] = Field(validation_alias="messages")


class TrajectoryList(BaseModel):
    job_id: str
    items: list[TrajectoryView]
