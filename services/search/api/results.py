"""What jobs found: a job's tree and trajectories, and the SFT export of one job or of many."""

# No ``from __future__ import annotations``: FastAPI reads the endpoint annotations at runtime.

from typing import Literal

from fastapi import APIRouter, Depends
from fastapi.responses import StreamingResponse

from services.search.api.deps import ServiceDep, require_token
from services.search.api.errors import ERRORS, JSONL
from services.search.api.jobs import JobId
from services.search.schemas import JobStatusName, StoredText, TrajectoryList, TreeView

router = APIRouter(prefix="/v1", tags=["results"], dependencies=[Depends(require_token)], responses=ERRORS)
TrajectoryKindName = Literal["valuable", "rollback"]


@router.get("/jobs/{job_id}/tree", summary="The job's search tree")
def tree(job_id: JobId, service: ServiceDep) -> TreeView:
    return service.tree(job_id)


@router.get("/jobs/{job_id}/trajectories", summary="The valuable and rollback trajectories of the tree")
def trajectories(
    job_id: JobId, service: ServiceDep, kind: TrajectoryKindName | None = None
) -> TrajectoryList:
    return service.trajectories(job_id, kind)


@router.get(
    "/jobs/{job_id}/export.jsonl",
    response_class=StreamingResponse,
    summary="One job's trajectories as SFT JSON Lines",
)
def export_job(
    job_id: JobId, service: ServiceDep, kind: TrajectoryKindName | None = None, min_value: float | None = None
) -> StreamingResponse:
    lines = service.export_lines(job_id=job_id, kind=kind, min_value=min_value)
    return StreamingResponse(lines, media_type=JSONL)


@router.get(
    "/export.jsonl", response_class=StreamingResponse, summary="SFT JSON Lines over all matching jobs"
)
def export_all(
    service: ServiceDep,
    kind: TrajectoryKindName | None = None,
    status: JobStatusName | None = None,
    task_id: StoredText | None = None,
    min_value: float | None = None,
) -> StreamingResponse:
    lines = service.export_lines(kind=kind, status=status, task_id=task_id, min_value=min_value)
    return StreamingResponse(lines, media_type=JSONL)
