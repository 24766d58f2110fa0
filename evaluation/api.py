"""REST listing of evaluation runs and their results, as a router the search API includes.

``GET /v1/eval/runs`` (newest first), ``GET /v1/eval/runs/{run_id}`` (the run with its per-task
table), ``GET /v1/eval/runs/{run_id}/episodes`` and
``GET /v1/eval/runs/{run_id}/episodes/{task_id}/{seed}/{trial}`` (one episode with every step).
The including app supplies the auth (the search API's bearer token) and maps database errors.
"""

# No ``from __future__ import annotations``: FastAPI reads the endpoint annotations at runtime.

from typing import Annotated

from fastapi import APIRouter, Path, Query
from sqlalchemy.orm import Session, sessionmaker

from common.db import EvalRun
from common.schemas import ErrorBody
from evaluation.metrics import per_task_table
from evaluation.schemas import (
    EpisodeDetail,
    EpisodeList,
    EpisodeSummary,
    RunDetail,
    RunPage,
    RunSummary,
    StepView,
    TaskRow,
)
from evaluation.store import EpisodeKey, EvalStore, RunNotFound
from services.http import ApiError
from services.search.schemas import StoredText

ERRORS = {
    code: {"model": ErrorBody, "description": text}
    for code, text in {
        401: "missing or wrong bearer token",
        404: "no such run or episode",
        422: "the request is invalid (the detail says why)",
        503: "the database is unreachable",
    }.items()
}
RunId = Annotated[StoredText, Path(max_length=64)]


def evaluation_router(sessions: sessionmaker[Session]) -> APIRouter:
    store = EvalStore(sessions)
    router = APIRouter(prefix="/v1/eval", tags=["evaluation"], responses=ERRORS)

    def run_or_404(run_id: str) -> EvalRun:
        try:
            return store.run(run_id)
        except RunNotFound as exc:
            raise ApiError(404, str(exc), "not_found") from None

    @router.get("/runs", summary="Evaluation runs, newest first")
    def list_runs(
        suite: Annotated[StoredText | None, Query(max_length=64)] = None,
        limit: Annotated[int, Query(ge=1, le=500)] = 50,
        offset: Annotated[int, Query(ge=0, le=2**62)] = 0,
    ) -> RunPage:
        runs = store.list_runs(limit=limit, offset=offset, suite=suite)
        return RunPage(runs=[RunSummary.of(r) for r in runs], total=store.count_runs(suite))

    @router.get("/runs/{run_id}", summary="One run with its per-task table (success, Wilson CI, Pass@k)")
    def get_run(run_id: RunId) -> RunDetail:
        run = run_or_404(run_id)
        ks = [k for k in (run.config or {}).get("ks", [1, 3]) if k <= run.trials] or [1]
        rows = per_task_table(store.outcomes(run_id), ks)
        return RunDetail(
            **RunSummary.of(run).model_dump(),
            config=run.config or {},
            problems=len(run.problems),
            table=[TaskRow.of(r) for r in rows],
        )

    @router.get("/runs/{run_id}/episodes", summary="The run's stored episodes")
    def list_episodes(
        run_id: RunId, task_id: Annotated[StoredText | None, Query(max_length=255)] = None
    ) -> EpisodeList:
        run_or_404(run_id)
        return EpisodeList(episodes=[EpisodeSummary.of(e) for e in store.episodes(run_id, task_id)])

    @router.get("/runs/{run_id}/episodes/{task_id}/{seed}/{trial}", summary="One episode with every step")
    def get_episode(
        run_id: RunId,
        task_id: Annotated[StoredText, Path(max_length=255)],
        seed: Annotated[int, Path(ge=-(2**63), lt=2**63)],
        trial: Annotated[int, Path(ge=0, lt=2**31)],
    ) -> EpisodeDetail:
        run_or_404(run_id)
        episode = store.episode(run_id, EpisodeKey(task_id, seed, trial))
        if episode is None:
            raise ApiError(
                404, f"run {run_id} has no episode {task_id} seed {seed} trial {trial}", "not_found"
            )
        return EpisodeDetail(
            **EpisodeSummary.of(episode).model_dump(),
            objective=episode.objective,
            start_url=episode.start_url,
            final_url=episode.final_url,
            final_observation=episode.final_observation,
            verdict_details=episode.verdict_details,
            step_list=[StepView.of(s) for s in episode.steps],
        )

    return router
