"""The collector's and the evaluation's tables (collected transitions; evaluation runs, episodes, steps).

The search jobs' tables live with the job code (``services.search.jobs.tables``); every table
shares ``common.db.Base``, so one Alembic history migrates them all.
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
    Index,
    Integer,
    LargeBinary,
    String,
    Text,
    UniqueConstraint,
)
from sqlalchemy.orm import Mapped, mapped_column, relationship

from common.db.base import Base, BigIntPK, new_id, utcnow


def _in(column: str, values: list[str]) -> str:
    return f"{column} IN ({', '.join(repr(v) for v in values)})"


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
