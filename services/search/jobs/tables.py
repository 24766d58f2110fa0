"""The search jobs' tables: jobs, their trees, trajectories and model-call accounting.

The search tree is an adjacency list keyed by ``(job_id, node_index)``: node indexes are the ids the
search gives its nodes (root = 0, sequential per job), so the unique constraint is what makes a
re-run batch after a worker crash unable to duplicate a node.
"""

from __future__ import annotations

import enum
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
    String,
    Text,
    UniqueConstraint,
    true,
)
from sqlalchemy.orm import Mapped, mapped_column, relationship

from common.db.base import Base, BigIntPK, new_id, utcnow
from services.search.mcts import Node as TreeNode


class JobStatus(enum.StrEnum):
    QUEUED = "queued"
    RUNNING = "running"
    SUCCEEDED = "succeeded"
    FAILED = "failed"
    CANCELLED = "cancelled"

    @property
    def finished(self) -> bool:
        return self in (JobStatus.SUCCEEDED, JobStatus.FAILED, JobStatus.CANCELLED)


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
    # delivery bookkeeping (services.search.jobs.reconciler): the id of the one broker message that
    # may run the job (older copies are refused), when the broker confirmed it, the running
    # delivery's last heartbeat, re-sends by the reconciler, and the poison count: deliveries in a
    # row that started at ``claim_iteration`` (the iteration the job stood at when last claimed)
    message_id: Mapped[str | None] = mapped_column(String(64))
    dispatched_at: Mapped[datetime | None]
    heartbeat_at: Mapped[datetime | None]
    requeues: Mapped[int] = mapped_column(Integer, default=0, server_default="0")
    stalled_deliveries: Mapped[int] = mapped_column(Integer, default=0, server_default="0")
    claim_iteration: Mapped[int | None] = mapped_column(Integer)
    # what happened to the job's delivery, oldest first: {"at", "event", "reason"}
    history: Mapped[list[Any] | None]
    # progress and cost
    iterations: Mapped[int] = mapped_column(Integer, default=0)
    node_count: Mapped[int] = mapped_column(Integer, default=0)
    best_value: Mapped[float] = mapped_column(Float, default=0.0)
    prompt_tokens: Mapped[int] = mapped_column(BigInteger, default=0)
    completion_tokens: Mapped[int] = mapped_column(BigInteger, default=0)
    cache_hits: Mapped[int] = mapped_column(Integer, default=0)
    cache_misses: Mapped[int] = mapped_column(Integer, default=0)
    # world-model calls (or their page halves) the cache made unnecessary
    cache_saved: Mapped[int] = mapped_column(Integer, default=0, server_default="0")
    model_calls: Mapped[int] = mapped_column(Integer, default=0)
    model_failures: Mapped[int] = mapped_column(Integer, default=0)
    # spend recorded as each call returned, not yet in a committed batch (this delivery's batch in flight)
    pending_prompt_tokens: Mapped[int] = mapped_column(BigInteger, default=0, server_default="0")
    pending_completion_tokens: Mapped[int] = mapped_column(BigInteger, default=0, server_default="0")
    pending_calls: Mapped[int] = mapped_column(Integer, default=0, server_default="0")
    # spend of batches a delivery never committed (killed, failed, lease lost): paid for, in no tree;
    # kept apart from prompt_tokens/completion_tokens so a resumed job's budget is a same-seed run's
    lost_prompt_tokens: Mapped[int] = mapped_column(BigInteger, default=0, server_default="0")
    lost_completion_tokens: Mapped[int] = mapped_column(BigInteger, default=0, server_default="0")
    lost_calls: Mapped[int] = mapped_column(Integer, default=0, server_default="0")
    search_time_s: Mapped[float] = mapped_column(Float, default=0.0)
    trajectory_count: Mapped[int] = mapped_column(Integer, default=0)
    # what the job's search had to work around (a world model that could not continue a reply)
    notes: Mapped[list[Any] | None]
    # what a running job is doing now (services.search.phases): phase, detail, since, last call
    phase: Mapped[dict[str, Any] | None]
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

    @property
    def lost_tokens(self) -> int:
        return self.lost_prompt_tokens + self.lost_completion_tokens

    @property
    def pending_tokens(self) -> int:
        return self.pending_prompt_tokens + self.pending_completion_tokens

    @property
    def spent_tokens(self) -> int:
        """Every token the job's model calls cost: committed, lost to a kill, and in flight now."""
        return self.total_tokens + self.lost_tokens + self.pending_tokens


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
    page_cache: Mapped[str | None] = mapped_column(String(8))  # "hit" | "miss" | null: not consulted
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
    # ends in stop (its own or the policy's closing step); the export leaves the others out by default
    finished: Mapped[bool] = mapped_column(Boolean, default=True, server_default=true())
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
        Index("ix_model_calls_job_id_node_index", "job_id", "node_index"),
    )

    id: Mapped[int] = mapped_column(BigIntPK, primary_key=True, autoincrement=True)
    job_id: Mapped[str] = mapped_column(String(36), ForeignKey("jobs.id", ondelete="CASCADE"))
    iteration: Mapped[int | None] = mapped_column(Integer)
    # the node the call concerns (policy: the expanded node; world model, reward: the child);
    # null for extraction's calls (reflections, closing-step proposals, compare judgements)
    node_index: Mapped[int | None] = mapped_column(Integer)
    role: Mapped[str] = mapped_column(String(32))
    prompt_tokens: Mapped[int] = mapped_column(Integer, default=0)
    completion_tokens: Mapped[int] = mapped_column(Integer, default=0)
    latency_s: Mapped[float] = mapped_column(Float, default=0.0)
    outcome: Mapped[str] = mapped_column(String(16), default=CallOutcome.OK.value)
    error: Mapped[str | None] = mapped_column(Text)
    # the world model's calls: full (one phase), url (the reply up to the URL), page (its rest)
    phase: Mapped[str | None] = mapped_column(String(8))
    created_at: Mapped[datetime] = mapped_column(default=utcnow)


# --- the search's nodes as rows and back ----------------------------------------------------------

_NODE_FIELDS = (
    "action", "reasoning", "observation", "url", "score", "reason", "reward_value", "value", "visits",
    "terminal", "terminal_reason", "expanded", "unexpandable_reason", "page_cache",
)  # fmt: skip
# What backpropagation and expansion change on a node that is already stored (pages never change).
UPDATED_NODE_FIELDS = ("value", "visits", "terminal", "terminal_reason", "expanded", "unexpandable_reason")


def node_row(job_id: str, node: TreeNode) -> dict[str, Any]:
    row = {name: getattr(node, name) for name in _NODE_FIELDS}
    row.update(job_id=job_id, node_index=node.id, parent_index=node.parent_id, depth=node.depth)
    return row


def tree_node(row: Node) -> TreeNode:
    return TreeNode(
        id=row.node_index,
        parent_id=row.parent_index,
        depth=row.depth,
        **{name: getattr(row, name) for name in _NODE_FIELDS},
    )
