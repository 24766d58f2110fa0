"""The tables: search jobs, their trees, trajectories, model-call accounting, transitions, evaluations.

The search tree is an adjacency list keyed by ``(job_id, node_index)``: node indexes are the ids the
search gives its nodes (root = 0, sequential per job), so the unique constraint is what makes a
re-run iteration after a worker crash unable to duplicate a node.
"""

from __future__ import annotations

import enum
import uuid
from datetime import datetime
from typing import Any

from sqlalchemy import (
    BigInteger,
    Boolean,
    CheckConstraint,
    Float,
    ForeignKey,
    ForeignKeyConstraint,
    Index,
    Integer,
    LargeBinary,
    String,
    Text,
    UniqueConstraint,
)
from sqlalchemy.orm import Mapped, mapped_column, relationship

from common.db.base import Base, BigIntPK, utcnow


def new_id() -> str:
    return str(uuid.uuid4())


class JobStatus(enum.StrEnum):
    QUEUED = "queued"
    RUNNING = "running"
    SUCCEEDED = "succeeded"
    FAILED = "failed"
    CANCELLED = "cancelled"

    @property
    def finished(self) -> bool:
        return self in (JobStatus.SUCCEEDED, JobStatus.FAILED, JobStatus.CANCELLED)


FINISHED_STATUSES = tuple(s.value for s in JobStatus if s.finished)


def _in(column: str, values: list[str]) -> str:
    return f"{column} IN ({', '.join(repr(v) for v in values)})"


class Job(Base):
    """One search task: what to search, with which budgets, and how far it has got (the progress row)."""

    __tablename__ = "jobs"
    __table_args__ = (
        CheckConstraint(_in("status", [s.value for s in JobStatus]), name="status"),
        Index("ix_jobs_status_created_at", "status", "created_at"),
    )

    id: Mapped[str] = mapped_column(String(36), primary_key=True, default=new_id)
    # the task
    objective: Mapped[str] = mapped_column(Text)
    start_url: Mapped[str] = mapped_column(Text, default="")
    start_observation: Mapped[str] = mapped_column(Text)
    task_id: Mapped[str | None] = mapped_column(String(128), index=True)
    task_config: Mapped[dict[str, Any] | None]
    # budgets, seed and search knobs, as submitted (merged over the service defaults when run)
    settings: Mapped[dict[str, Any]] = mapped_column(default=dict)
    # lifecycle
    status: Mapped[str] = mapped_column(String(16), default=JobStatus.QUEUED.value)
    stop_reason: Mapped[str | None] = mapped_column(String(32))
    cancel_requested: Mapped[bool] = mapped_column(Boolean, default=False)
    error: Mapped[str | None] = mapped_column(Text)
    attempts: Mapped[int] = mapped_column(Integer, default=0)
    worker_id: Mapped[str | None] = mapped_column(String(255))
    # progress and cost
    iterations: Mapped[int] = mapped_column(Integer, default=0)
    node_count: Mapped[int] = mapped_column(Integer, default=0)
    best_value: Mapped[float] = mapped_column(Float, default=0.0)
    prompt_tokens: Mapped[int] = mapped_column(BigInteger, default=0)
    completion_tokens: Mapped[int] = mapped_column(BigInteger, default=0)
    cache_hits: Mapped[int] = mapped_column(Integer, default=0)
    cache_misses: Mapped[int] = mapped_column(Integer, default=0)
    model_calls: Mapped[int] = mapped_column(Integer, default=0)
    model_failures: Mapped[int] = mapped_column(Integer, default=0)
    search_time_s: Mapped[float] = mapped_column(Float, default=0.0)
    trajectory_count: Mapped[int] = mapped_column(Integer, default=0)
    # timestamps
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    started_at: Mapped[datetime | None]
    finished_at: Mapped[datetime | None]
    updated_at: Mapped[datetime] = mapped_column(default=utcnow, onupdate=utcnow)

    nodes: Mapped[list[Node]] = relationship(
        back_populates="job", cascade="all, delete-orphan", passive_deletes=True, lazy="raise"
    )

    @property
    def total_tokens(self) -> int:
        return self.prompt_tokens + self.completion_tokens


class Node(Base):
    """One node of a job's search tree; ``parent_index`` points at the parent's ``node_index``."""

    __tablename__ = "nodes"
    __table_args__ = (
        UniqueConstraint("job_id", "node_index"),
        ForeignKeyConstraint(
            ["job_id", "parent_index"],
            ["nodes.job_id", "nodes.node_index"],
            name="fk_nodes_parent",
            ondelete="CASCADE",
        ),
        Index("ix_nodes_job_id_parent_index", "job_id", "parent_index"),
    )

    id: Mapped[int] = mapped_column(BigIntPK, primary_key=True, autoincrement=True)
    job_id: Mapped[str] = mapped_column(String(36), ForeignKey("jobs.id", ondelete="CASCADE"))
    node_index: Mapped[int] = mapped_column(Integer)
    parent_index: Mapped[int | None] = mapped_column(Integer)
    depth: Mapped[int] = mapped_column(Integer, default=0)
    action: Mapped[str | None] = mapped_column(Text)
    reasoning: Mapped[str] = mapped_column(Text, default="")
    observation: Mapped[str] = mapped_column(Text)
    url: Mapped[str] = mapped_column(Text, default="")
    score: Mapped[int | None] = mapped_column(Integer)
    reason: Mapped[str] = mapped_column(Text, default="")
    reward_value: Mapped[float | None] = mapped_column(Float)
    value: Mapped[float] = mapped_column(Float, default=0.0)
    visits: Mapped[int] = mapped_column(Integer, default=0)
    terminal: Mapped[bool] = mapped_column(Boolean, default=False)
    terminal_reason: Mapped[str | None] = mapped_column(String(64))
    expanded: Mapped[bool] = mapped_column(Boolean, default=False)
    unexpandable_reason: Mapped[str | None] = mapped_column(Text)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    updated_at: Mapped[datetime] = mapped_column(default=utcnow, onupdate=utcnow)

    job: Mapped[Job] = relationship(back_populates="nodes", lazy="raise")


class TrajectoryKind(enum.StrEnum):
    VALUABLE = "valuable"
    ROLLBACK = "rollback"


class Trajectory(Base):
    """One extracted trajectory as chat messages ready for SFT export."""

    __tablename__ = "trajectories"
    __table_args__ = (
        CheckConstraint(_in("kind", [k.value for k in TrajectoryKind]), name="kind"),
        UniqueConstraint("job_id", "ordinal"),
    )

    id: Mapped[int] = mapped_column(BigIntPK, primary_key=True, autoincrement=True)
    job_id: Mapped[str] = mapped_column(String(36), ForeignKey("jobs.id", ondelete="CASCADE"), index=True)
    ordinal: Mapped[int] = mapped_column(Integer)
    kind: Mapped[str] = mapped_column(String(16))
    node_path: Mapped[list[Any]]
    messages: Mapped[list[Any]]
    value: Mapped[float] = mapped_column(Float, default=0.0)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)


class CallOutcome(enum.StrEnum):
    OK = "ok"
    ERROR = "error"  # the service could not answer (HTTP error, timeout, backend down)
    MALFORMED = "malformed"  # it answered, but not with something usable


class ModelCall(Base):
    """One call to a model service, for cost accounting and failure reports."""

    __tablename__ = "model_calls"
    __table_args__ = (
        CheckConstraint(_in("outcome", [o.value for o in CallOutcome]), name="outcome"),
        Index("ix_model_calls_job_id_role", "job_id", "role"),
    )

    id: Mapped[int] = mapped_column(BigIntPK, primary_key=True, autoincrement=True)
    job_id: Mapped[str] = mapped_column(String(36), ForeignKey("jobs.id", ondelete="CASCADE"))
    iteration: Mapped[int | None] = mapped_column(Integer)
    role: Mapped[str] = mapped_column(String(32))
    prompt_tokens: Mapped[int] = mapped_column(Integer, default=0)
    completion_tokens: Mapped[int] = mapped_column(Integer, default=0)
    latency_s: Mapped[float] = mapped_column(Float, default=0.0)
    outcome: Mapped[str] = mapped_column(String(16), default=CallOutcome.OK.value)
    error: Mapped[str | None] = mapped_column(Text)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)


class CollectionRun(Base):
    """One run of the random-exploration transition collector."""

    __tablename__ = "collection_runs"

    id: Mapped[str] = mapped_column(String(36), primary_key=True, default=new_id)
    seed: Mapped[int | None] = mapped_column(Integer)
    config: Mapped[dict[str, Any]] = mapped_column(default=dict)
    status: Mapped[str] = mapped_column(String(16), default="running")
    stats: Mapped[dict[str, Any]] = mapped_column(default=dict)
    started_at: Mapped[datetime] = mapped_column(default=utcnow)
    finished_at: Mapped[datetime | None]


class Transition(Base):
    """One observed (page, action, next page) step; ``content_hash`` dedups identical transitions."""

    __tablename__ = "transitions"

    id: Mapped[int] = mapped_column(BigIntPK, primary_key=True, autoincrement=True)
    run_id: Mapped[str] = mapped_column(
        String(36), ForeignKey("collection_runs.id", ondelete="CASCADE"), index=True
    )
    episode_index: Mapped[int] = mapped_column(Integer)
    step_index: Mapped[int] = mapped_column(Integer)
    start_url: Mapped[str] = mapped_column(Text, default="")
    url_before: Mapped[str] = mapped_column(Text, default="")
    observation_before: Mapped[str] = mapped_column(Text)
    action: Mapped[str] = mapped_column(Text)
    url_after: Mapped[str] = mapped_column(Text, default="")
    observation_after: Mapped[str] = mapped_column(Text)
    screenshot_before: Mapped[bytes | None] = mapped_column(LargeBinary)
    screenshot_after: Mapped[bytes | None] = mapped_column(LargeBinary)
    duration_s: Mapped[float] = mapped_column(Float, default=0.0)
    content_hash: Mapped[str] = mapped_column(String(64), unique=True)
    seen_count: Mapped[int] = mapped_column(Integer, default=1, server_default="1")
    created_at: Mapped[datetime] = mapped_column(default=utcnow)


class EvalRunStatus(enum.StrEnum):
    QUEUED = "queued"
    RUNNING = "running"
    SUCCEEDED = "succeeded"
    FAILED = "failed"


class EvalRun(Base):
    """One evaluation run: a policy on a suite's split, ``trials`` trials per problem.

    ``problems`` is the fixed list of ``[task_id, seed]`` the run covers, so a resumed or fanned-out
    run knows every episode it owes without asking the suite again.
    """

    __tablename__ = "eval_runs"
    __table_args__ = (
        CheckConstraint(_in("status", [s.value for s in EvalRunStatus]), name="status"),
        Index("ix_eval_runs_created_at", "created_at"),
    )

    id: Mapped[str] = mapped_column(String(36), primary_key=True, default=new_id)
    suite: Mapped[str] = mapped_column(String(64))
    split: Mapped[str] = mapped_column(String(64))
    policy: Mapped[dict[str, Any]] = mapped_column(default=dict)  # how to build the agent (PolicySpec)
    model: Mapped[str] = mapped_column(Text, default="")  # what a reader calls the policy
    adapter: Mapped[str | None] = mapped_column(Text)
    trials: Mapped[int] = mapped_column(Integer, default=1)
    temperature: Mapped[float | None] = mapped_column(Float)
    max_steps: Mapped[int] = mapped_column(Integer)
    seed: Mapped[int] = mapped_column(BigInteger, default=0)
    config: Mapped[dict[str, Any]] = mapped_column(default=dict)  # early-stop thresholds, filters
    problems: Mapped[list[Any]] = mapped_column(default=list)
    mode: Mapped[str] = mapped_column(String(16), default="local")  # local | celery
    status: Mapped[str] = mapped_column(String(16), default=EvalRunStatus.QUEUED.value)
    episodes_total: Mapped[int] = mapped_column(Integer, default=0)
    episodes_done: Mapped[int] = mapped_column(Integer, default=0)
    successes: Mapped[int] = mapped_column(Integer, default=0)
    errors: Mapped[int] = mapped_column(Integer, default=0)
    error: Mapped[str | None] = mapped_column(Text)
    trace_dir: Mapped[str | None] = mapped_column(Text)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    started_at: Mapped[datetime | None]
    finished_at: Mapped[datetime | None]
    updated_at: Mapped[datetime] = mapped_column(default=utcnow, onupdate=utcnow)


class EvalEpisode(Base):
    """One trial of one problem; ``(run_id, task_id, seed, trial)`` is unique, so a redelivered
    episode is never stored twice."""

    __tablename__ = "eval_episodes"
    __table_args__ = (UniqueConstraint("run_id", "task_id", "seed", "trial"),)

    id: Mapped[int] = mapped_column(BigIntPK, primary_key=True, autoincrement=True)
    run_id: Mapped[str] = mapped_column(String(36), ForeignKey("eval_runs.id", ondelete="CASCADE"))
    suite: Mapped[str] = mapped_column(String(64))
    task_id: Mapped[str] = mapped_column(String(255))
    seed: Mapped[int] = mapped_column(BigInteger)
    trial: Mapped[int] = mapped_column(Integer)
    policy_seed: Mapped[int] = mapped_column(BigInteger)
    temperature: Mapped[float | None] = mapped_column(Float)
    model: Mapped[str] = mapped_column(Text, default="")
    adapter: Mapped[str | None] = mapped_column(Text)
    objective: Mapped[str] = mapped_column(Text, default="")
    start_url: Mapped[str] = mapped_column(Text, default="")
    success: Mapped[bool] = mapped_column(Boolean, default=False)
    score: Mapped[float] = mapped_column(Float, default=0.0)
    verdict_reason: Mapped[str] = mapped_column(Text, default="")
    verdict_details: Mapped[dict[str, Any]] = mapped_column(default=dict)
    stop_reason: Mapped[str] = mapped_column(String(32))
    stop_detail: Mapped[str] = mapped_column(Text, default="")
    answer: Mapped[str | None] = mapped_column(Text)
    final_url: Mapped[str] = mapped_column(Text, default="")
    final_observation: Mapped[str] = mapped_column(Text, default="")
    step_count: Mapped[int] = mapped_column(Integer, default=0)
    prompt_tokens: Mapped[int] = mapped_column(BigInteger, default=0)
    completion_tokens: Mapped[int] = mapped_column(BigInteger, default=0)
    duration_s: Mapped[float] = mapped_column(Float, default=0.0)
    error: Mapped[str | None] = mapped_column(Text)
    worker_id: Mapped[str | None] = mapped_column(String(255))
    trace_path: Mapped[str | None] = mapped_column(Text)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)

    steps: Mapped[list[EvalStep]] = relationship(
        back_populates="episode",
        cascade="all, delete-orphan",
        passive_deletes=True,
        order_by="EvalStep.step_index",
        lazy="raise",
    )


class EvalStep(Base):
    """One step of an episode: the page the policy saw, its reply and action, what it cost."""

    __tablename__ = "eval_steps"
    __table_args__ = (UniqueConstraint("episode_id", "step_index"),)

    id: Mapped[int] = mapped_column(BigIntPK, primary_key=True, autoincrement=True)
    episode_id: Mapped[int] = mapped_column(BigInteger, ForeignKey("eval_episodes.id", ondelete="CASCADE"))
    step_index: Mapped[int] = mapped_column(Integer)
    url: Mapped[str] = mapped_column(Text, default="")
    observation: Mapped[str] = mapped_column(Text)
    reasoning: Mapped[str] = mapped_column(Text, default="")
    raw: Mapped[str] = mapped_column(Text, default="")
    action: Mapped[str | None] = mapped_column(Text)  # None: no valid action (a parse failure)
    ok: Mapped[bool] = mapped_column(Boolean, default=True)
    error: Mapped[str | None] = mapped_column(Text)
    policy_latency_s: Mapped[float] = mapped_column(Float, default=0.0)
    env_latency_s: Mapped[float] = mapped_column(Float, default=0.0)
    prompt_tokens: Mapped[int] = mapped_column(Integer, default=0)
    completion_tokens: Mapped[int] = mapped_column(Integer, default=0)

    episode: Mapped[EvalEpisode] = relationship(back_populates="steps", lazy="raise")
