"""Evaluation runs and their episodes in the database (``eval_runs``, ``eval_episodes``, ``eval_steps``).

An episode and its steps are written in one transaction together with the run's counters; the
unique key ``(run_id, task_id, seed, trial)`` makes a second write of the same episode (a Celery
redelivery, two workers racing) fail as a whole, so each episode is stored exactly once and the
counters count it once. The run becomes ``succeeded`` in the transaction that stores its last
episode.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from sqlalchemy import delete, func, select, update
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session, selectinload, sessionmaker

from common.db import EvalEpisode, EvalRun, EvalRunStatus, EvalStep, transaction
from common.db.base import utcnow
from evaluation.early_stop import EarlyStopRules
from evaluation.metrics import Outcome
from evaluation.spec import PolicySpec, RunSpec
from evaluation.task import Episode, Problem, StopReason

ERRORED = (StopReason.ERROR.value, StopReason.POLICY_ERROR.value)


class RunNotFound(LookupError):
    def __init__(self, run_id: str) -> None:
        super().__init__(f"no evaluation run {run_id!r}")
        self.run_id = run_id


@dataclass(frozen=True)
class EpisodeKey:
    task_id: str
    seed: int
    trial: int

    @property
    def problem(self) -> Problem:
        return Problem(self.task_id, self.seed)


@dataclass(frozen=True)
class RunView:
    """What a process needs to play a run's episodes, read once from its row."""

    id: str
    suite: str
    split: str
    policy: PolicySpec
    model: str
    adapter: str | None
    trials: int
    temperature: float | None
    seed: int
    rules: EarlyStopRules
    trace_dir: str | None
    problems: tuple[Problem, ...]

    @classmethod
    def of(cls, row: EvalRun) -> RunView:
        config = row.config or {}
        return cls(
            id=row.id,
            suite=row.suite,
            split=row.split,
            policy=PolicySpec.model_validate(row.policy),
            model=row.model,
            adapter=row.adapter,
            trials=row.trials,
            temperature=row.temperature,
            seed=row.seed,
            rules=EarlyStopRules(
                max_steps=row.max_steps,
                parsing_failures=config["parsing_failure_threshold"],
                repeated_actions=config["repeating_action_threshold"],
            ),
            trace_dir=row.trace_dir,
            problems=tuple(Problem(str(t), int(s)) for t, s in row.problems),
        )

    def episode_keys(self) -> list[EpisodeKey]:
        """Every episode the run owes, problem by problem, trials together."""
        return [EpisodeKey(p.task_id, p.seed, t) for p in self.problems for t in range(self.trials)]


class EvalStore:
    def __init__(self, sessions: sessionmaker[Session]) -> None:
        self.sessions = sessions

    # ------------------------------------------------------------------ runs
    def create_run(
        self,
        spec: RunSpec,
        *,
        split: str,
        problems: list[Problem],
        rules: EarlyStopRules,
        mode: str,
        trace_dir: str | None,
    ) -> str:
        row = EvalRun(
            suite=spec.suite,
            split=split,
            policy=spec.policy.model_dump(mode="json"),
            model=spec.policy.label(),
            adapter=spec.policy.adapter_path,
            trials=spec.trials,
            temperature=spec.temperature,
            max_steps=rules.max_steps,
            seed=spec.seed,
            config={
                "parsing_failure_threshold": rules.parsing_failures,
                "repeating_action_threshold": rules.repeated_actions,
                "tasks": spec.tasks,
                "seeds_per_task": spec.seeds_per_task,
                "ks": spec.ks,
            },
            problems=[[p.task_id, p.seed] for p in problems],
            mode=mode,
            episodes_total=len(problems) * spec.trials,
            trace_dir=trace_dir,
        )
        with transaction(self.sessions) as session:
            session.add(row)
        return row.id

    def run(self, run_id: str) -> EvalRun:
        with self.sessions() as session:
            row = session.get(EvalRun, run_id)
            if row is None:
                raise RunNotFound(run_id)
            return row

    def view(self, run_id: str) -> RunView:
        return RunView.of(self.run(run_id))

    def list_runs(self, limit: int = 50, offset: int = 0, suite: str | None = None) -> list[EvalRun]:
        query = select(EvalRun).order_by(EvalRun.created_at.desc(), EvalRun.id).limit(limit).offset(offset)
        if suite is not None:
            query = query.where(EvalRun.suite == suite)
        with self.sessions() as session:
            return list(session.scalars(query))

    def count_runs(self, suite: str | None = None) -> int:
        query = select(func.count()).select_from(EvalRun)
        if suite is not None:
            query = query.where(EvalRun.suite == suite)
        with self.sessions() as session:
            return int(session.scalar(query) or 0)

    def mark_running(self, run_id: str, mode: str | None = None) -> None:
        values: dict[str, Any] = {"status": EvalRunStatus.RUNNING.value, "error": None, "finished_at": None}
        if mode:
            values["mode"] = mode
        with transaction(self.sessions) as session:
            session.execute(update(EvalRun).where(EvalRun.id == run_id).values(**values))
            session.execute(
                update(EvalRun)
                .where(EvalRun.id == run_id, EvalRun.started_at.is_(None))
                .values(started_at=utcnow())
            )
        self._finish_if_done(run_id)

    def mark_failed(self, run_id: str, error: str) -> None:
        with transaction(self.sessions) as session:
            session.execute(
                update(EvalRun)
                .where(EvalRun.id == run_id)
                .values(status=EvalRunStatus.FAILED.value, error=error, finished_at=utcnow())
            )

    def _finish_if_done(self, run_id: str) -> None:
        with transaction(self.sessions) as session:
            session.execute(
                update(EvalRun)
                .where(EvalRun.id == run_id, EvalRun.episodes_done >= EvalRun.episodes_total)
                .values(status=EvalRunStatus.SUCCEEDED.value, finished_at=utcnow())
            )

    # ------------------------------------------------------------------ episodes
    def stored_keys(self, run_id: str) -> set[EpisodeKey]:
        query = select(EvalEpisode.task_id, EvalEpisode.seed, EvalEpisode.trial).where(
            EvalEpisode.run_id == run_id
        )
        with self.sessions() as session:
            return {EpisodeKey(t, int(s), int(i)) for t, s, i in session.execute(query)}

    def pending(self, run: RunView) -> list[EpisodeKey]:
        stored = self.stored_keys(run.id)
        return [key for key in run.episode_keys() if key not in stored]

    def is_stored(self, run_id: str, key: EpisodeKey) -> bool:
        query = select(EvalEpisode.id).where(
            EvalEpisode.run_id == run_id,
            EvalEpisode.task_id == key.task_id,
            EvalEpisode.seed == key.seed,
            EvalEpisode.trial == key.trial,
        )
        with self.sessions() as session:
            return session.scalar(query) is not None

    def record_episode(
        self,
        run: RunView,
        episode: Episode,
        *,
        policy_seed: int,
        worker_id: str | None = None,
        trace_path: str | None = None,
    ) -> bool:
        """Store the episode with its steps; False when it was stored already (nothing changes)."""
        verdict = episode.verdict
        errored = episode.stop_reason is not None and episode.stop_reason.value in ERRORED
        row = EvalEpisode(
            run_id=run.id,
            suite=episode.suite,
            task_id=episode.task_id,
            seed=episode.seed,
            trial=episode.trial,
            policy_seed=policy_seed,
            temperature=run.temperature,
            model=run.model,
            adapter=run.adapter,
            objective=episode.objective,
            start_url=episode.start_url,
            success=episode.success,
            score=verdict.score if verdict else 0.0,
            verdict_reason=verdict.reason if verdict else "",
            verdict_details=verdict.details if verdict else {},
            stop_reason=str(episode.stop_reason or StopReason.ERROR),
            stop_detail=episode.stop_detail,
            answer=episode.answer,
            final_url=episode.final_url,
            final_observation=episode.final_observation,
            step_count=len(episode.steps),
            prompt_tokens=sum(s.prompt_tokens for s in episode.steps),
            completion_tokens=sum(s.completion_tokens for s in episode.steps),
            duration_s=episode.duration_s,
            error=episode.error,
            worker_id=worker_id,
            trace_path=trace_path,
            steps=[
                EvalStep(
                    step_index=s.index,
                    url=s.url,
                    observation=s.observation,
                    reasoning=s.reasoning,
                    raw=s.raw,
                    action=s.action,
                    ok=s.ok,
                    error=s.error,
                    policy_latency_s=s.policy_latency_s,
                    env_latency_s=s.env_latency_s,
                    prompt_tokens=s.prompt_tokens,
                    completion_tokens=s.completion_tokens,
                )
                for s in episode.steps
            ],
        )
        try:
            with transaction(self.sessions) as session:
                session.add(row)
                session.flush()  # the unique key fails here for a second copy
                session.execute(
                    update(EvalRun)
                    .where(EvalRun.id == run.id)
                    .values(
                        episodes_done=EvalRun.episodes_done + 1,
                        successes=EvalRun.successes + int(episode.success),
                        errors=EvalRun.errors + int(errored),
                    )
                )
        except IntegrityError:
            if self.is_stored(run.id, EpisodeKey(episode.task_id, episode.seed, episode.trial)):
                return False
            raise
        self._finish_if_done(run.id)
        return True

    def delete_errored(self, run_id: str) -> int:
        """Forget the run's errored episodes so a resume plays them again; returns how many."""
        with transaction(self.sessions) as session:
            rows = session.execute(
                select(EvalEpisode.id, EvalEpisode.success).where(
                    EvalEpisode.run_id == run_id, EvalEpisode.stop_reason.in_(ERRORED)
                )
            ).all()
            if not rows:
                return 0
            session.execute(delete(EvalEpisode).where(EvalEpisode.id.in_([r.id for r in rows])))
            session.execute(
                update(EvalRun)
                .where(EvalRun.id == run_id)
                .values(
                    episodes_done=EvalRun.episodes_done - len(rows),
                    successes=EvalRun.successes - sum(bool(r.success) for r in rows),
                    errors=EvalRun.errors - len(rows),
                    status=EvalRunStatus.RUNNING.value,
                    finished_at=None,
                )
            )
            return len(rows)

    def episodes(self, run_id: str, task_id: str | None = None) -> list[EvalEpisode]:
        query = (
            select(EvalEpisode)
            .where(EvalEpisode.run_id == run_id)
            .order_by(EvalEpisode.task_id, EvalEpisode.seed, EvalEpisode.trial)
        )
        if task_id is not None:
            query = query.where(EvalEpisode.task_id == task_id)
        with self.sessions() as session:
            return list(session.scalars(query))

    def episode(self, run_id: str, key: EpisodeKey) -> EvalEpisode | None:
        query = (
            select(EvalEpisode)
            .options(selectinload(EvalEpisode.steps))
            .where(
                EvalEpisode.run_id == run_id,
                EvalEpisode.task_id == key.task_id,
                EvalEpisode.seed == key.seed,
                EvalEpisode.trial == key.trial,
            )
        )
        with self.sessions() as session:
            return session.scalar(query)

    def outcomes(self, run_id: str) -> list[Outcome]:
        query = (
            select(
                EvalEpisode.task_id,
                EvalEpisode.seed,
                EvalEpisode.trial,
                EvalEpisode.success,
                EvalEpisode.stop_reason,
                EvalEpisode.step_count,
            )
            .where(EvalEpisode.run_id == run_id)
            .order_by(EvalEpisode.id)
        )
        with self.sessions() as session:
            return [
                Outcome(t, int(s), int(i), bool(ok), reason in ERRORED, int(n))
                for t, s, i, ok, reason, n in session.execute(query)
            ]
