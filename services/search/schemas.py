"""The search REST API's request and response bodies.

A job's knobs are the job spec's (``common.job_spec``): a submission overrides some of them
(``SearchOptions``), the resolved spec is stored with the job and shown as its ``settings``.
"""

from __future__ import annotations

from datetime import UTC, datetime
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


class LastCall(BaseModel):
    role: str
    outcome: str = Field(description="ok, malformed or error")
    latency_s: float
    tokens: int
    error: str | None = None
    at: datetime


class PhaseView(BaseModel):
    """What the job is doing now (services.search.phases); kept on a finished job as it last was."""

    name: str = Field(
        description="waiting, proposing, predicting, scoring, committing, backing_off or extracting"
    )
    detail: str = Field("", description="what the phase is about: '3 pages', 'rerun 1 of 3 at ...'")
    since: datetime
    rerun: int | None = Field(None, description="backing_off: the rerun it waits for")
    of: int | None = Field(None, description="backing_off: the reruns allowed")
    until: datetime | None = Field(None, description="backing_off: when the rerun starts")
    last_call: LastCall | None = Field(None, description="the job's last finished model call")
    for_s: float | None = Field(None, description="seconds in this phase: until now, or until the job ended")


class Progress(FromRow):
    phase: PhaseView | None = Field(None, description="null until a worker has claimed the job")
    iterations: int
    nodes: int = Field(validation_alias="node_count")
    best_value: float
    cache_hits: int
    cache_misses: int
    cache_saved: int = Field(description="world-model calls (or their page halves) the URL cache saved")
    trajectories: int = Field(validation_alias="trajectory_count")
    search_time_s: float

    def timed(self, finished_at: datetime | None) -> Progress:
        """With the seconds spent in the phase, up to ``finished_at`` (a finished job) or now."""
        if self.phase is None:
            return self
        end = finished_at or datetime.now(UTC)
        since = self.phase.since
        if end.tzinfo is None or since.tzinfo is None:  # SQLite gives naive UTC datetimes
            end, since = end.replace(tzinfo=None), since.replace(tzinfo=None)
        for_s = round(max(0.0, (end - since).total_seconds()), 1)
        return self.model_copy(update={"phase": self.phase.model_copy(update={"for_s": for_s})})


class RoleCost(BaseModel):
    calls: int = 0
    failures: int = 0
    prompt_tokens: int = 0
    completion_tokens: int = 0
    latency_s: float = 0.0


class Cost(FromRow):
    prompt_tokens: int = Field(description="prompt tokens of the committed batches (what the budget counts)")
    completion_tokens: int = Field(description="completion tokens of the committed batches")
    total_tokens: int = Field(description="prompt_tokens + completion_tokens")
    model_calls: int
    model_failures: int
    lost_tokens: int = Field(
        0, description="tokens of model calls whose batch no delivery committed (a killed worker's batch)"
    )
    lost_calls: int = Field(0, description="model calls whose batch no delivery committed")
    pending_tokens: int = Field(
        0, description="tokens of calls that returned in the batch the worker has not committed yet"
    )
    spent_tokens: int = Field(
        0, description="every token the job's model calls cost: total_tokens + lost_tokens + pending_tokens"
    )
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


class DeliveryEvent(BaseModel):
    """One entry of a job's delivery history: re-queued, redelivered, not queued, poison, gave up."""

    at: datetime
    event: str
    reason: str


class JobDetail(JobSummary):
    settings: dict[str, Any] = Field(description="the job spec as stored (every knob of JobSpec)")
    attempts: int
    worker_id: str | None
    started_at: datetime | None
    updated_at: datetime
    progress: Progress
    cost: Cost
    notes: list[str] = Field(default_factory=list, description="what the search had to work around")
    requeues: int = Field(
        0, description="times the reconciler re-sent the job (bounded by search.max_requeues)"
    )
    heartbeat_at: datetime | None = Field(None, description="the running worker's last heartbeat")
    history: list[DeliveryEvent] = Field(
        default_factory=list, description="what happened to the job's delivery, oldest first"
    )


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


class ExportCard(BaseModel):
    """The dataset card of an export (what ``websynth export`` writes beside its file)."""

    file_name: str = Field(description="the export's file name, as the card names it")
    records: int = Field(description="records in the export the card describes")
    readme: str = Field(description="README.md: the Hugging Face dataset card")
    dataset_info: dict[str, Any] = Field(description="dataset_info.json: LLaMA-Factory's entry for the file")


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
    finished: bool = Field(True, description="ends in stop (exports leave the others out by default)")
    steps: list[TrajectoryStepView] = Field(validation_alias="messages")


class TrajectoryList(BaseModel):
    job_id: str
    items: list[TrajectoryView]
