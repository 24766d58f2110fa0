"""The REST shapes of evaluation runs, their per-task tables and their episodes."""

from __future__ import annotations

from datetime import datetime
from typing import Any

from pydantic import BaseModel, Field

from common.db import EvalEpisode, EvalRun, EvalStep
from evaluation.metrics import Row


class RunSummary(BaseModel):
    id: str
    suite: str
    split: str
    model: str
    adapter: str | None
    policy: dict[str, Any]
    trials: int
    temperature: float | None
    max_steps: int
    mode: str
    status: str
    episodes_total: int
    episodes_done: int
    successes: int
    errors: int
    success_rate: float = Field(description="successes / episodes stored so far")
    error: str | None
    created_at: datetime
    started_at: datetime | None
    finished_at: datetime | None

    @classmethod
    def of(cls, run: EvalRun) -> RunSummary:
        rate = run.successes / run.episodes_done if run.episodes_done else 0.0
        return cls(
            **{name: getattr(run, name) for name in cls.model_fields if name != "success_rate"},
            success_rate=rate,
        )


class RunPage(BaseModel):
    runs: list[RunSummary]
    total: int


class TaskRow(BaseModel):
    task_id: str
    problems: int
    episodes: int
    successes: int
    success_rate: float
    ci_low: float = Field(description="95% Wilson interval")
    ci_high: float
    pass_at: dict[str, float | None] = Field(description="Pass@k by k (unbiased estimator)")
    errors: int
    mean_steps: float

    @classmethod
    def of(cls, row: Row) -> TaskRow:
        low, high = row.interval
        return cls(
            task_id=row.task_id,
            problems=row.problems,
            episodes=row.episodes,
            successes=row.successes,
            success_rate=row.success_rate,
            ci_low=low,
            ci_high=high,
            pass_at={str(k): v for k, v in row.pass_at.items()},
            errors=row.errors,
            mean_steps=row.mean_steps,
        )


class RunDetail(RunSummary):
    config: dict[str, Any]
    problems: int
    table: list[TaskRow] = Field(description="one row per task, the overall row last")


class EpisodeSummary(BaseModel):
    task_id: str
    seed: int
    trial: int
    policy_seed: int
    success: bool
    score: float
    verdict_reason: str
    stop_reason: str
    stop_detail: str
    answer: str | None
    steps: int
    prompt_tokens: int
    completion_tokens: int
    duration_s: float
    error: str | None
    trace_path: str | None

    @classmethod
    def of(cls, e: EvalEpisode) -> EpisodeSummary:
        fields = {name: getattr(e, name) for name in cls.model_fields if name != "steps"}
        return cls(**fields, steps=e.step_count)


class EpisodeList(BaseModel):
    episodes: list[EpisodeSummary]


class StepView(BaseModel):
    index: int
    url: str
    observation: str
    reasoning: str
    raw: str
    action: str | None
    ok: bool
    error: str | None
    policy_latency_s: float
    env_latency_s: float
    prompt_tokens: int
    completion_tokens: int

    @classmethod
    def of(cls, s: EvalStep) -> StepView:
        fields = {name: getattr(s, name) for name in cls.model_fields if name != "index"}
        return cls(**fields, index=s.step_index)


class EpisodeDetail(EpisodeSummary):
    objective: str
    start_url: str
    final_url: str
    final_observation: str
    verdict_details: dict[str, Any]
    step_list: list[StepView]
