"""The tree inspector's routes: page shells and assets (open), and the data they read (token).

A browser cannot send an ``Authorization`` header when it follows a link, so the HTML shells and
the static files are served without the token, like ``/docs``: they hold no job data. The shell's
script asks for the token once, keeps it in the tab's ``sessionStorage`` and sends it as a header
on every data request; every ``/v1`` route here is behind the API's bearer check (401 without
it). The token never goes into a URL, so it never lands in an access log. The pages, their
reads and the standalone file are ``services.search.inspector``'s.
"""

# No ``from __future__ import annotations``: FastAPI reads the endpoint annotations at runtime.

from typing import Annotated

from fastapi import APIRouter, Depends, Path
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import HTMLResponse, RedirectResponse, Response

from common.schemas import ErrorBody
from services.search.api.deps import ServiceDep, require_token
from services.search.api.jobs import JobId
from services.search.inspector import InspectorQueries, standalone_html
from services.search.inspector.page import ASSETS, asset, job_page, jobs_page
from services.search.inspector.schemas import InspectorView, NodeDetail

ERRORS: dict[int | str, dict[str, object]] = {
    code: {"model": ErrorBody, "description": text}
    for code, text in {
        401: "missing or wrong bearer token",
        404: "no such job or node",
        422: "the request is invalid (the detail says why)",
        503: "the database is unreachable",
    }.items()
}
NodeId = Annotated[int, Path(ge=0, le=2**31 - 1, description="the node's id in the tree (root = 0)")]

router = APIRouter()
data = APIRouter(prefix="/v1", tags=["inspector"], dependencies=[Depends(require_token)], responses=ERRORS)


@router.get("/ui", include_in_schema=False)
def ui_root() -> RedirectResponse:
    return RedirectResponse("ui/", status_code=307)


@router.get("/ui/", include_in_schema=False, response_class=HTMLResponse)
def job_list() -> HTMLResponse:
    return HTMLResponse(jobs_page())


@router.get("/ui/jobs/{job_id}", include_in_schema=False, response_class=HTMLResponse)
def job(job_id: JobId) -> HTMLResponse:
    return HTMLResponse(job_page(job_id))


@router.get("/ui/static/{name}", include_in_schema=False)
def static(name: str) -> Response:
    if name not in ASSETS:
        return Response("not found", status_code=404, media_type="text/plain")
    return Response(asset(name), media_type=ASSETS[name], headers={"Cache-Control": "max-age=3600"})


@data.get(
    "/jobs/{job_id}/inspector",
    summary="The job, its tree without pages, its trajectories as node paths, best value over time",
)
def view(job_id: JobId, service: ServiceDep) -> InspectorView:
    return InspectorQueries(service).view(job_id)


@data.get(
    "/jobs/{job_id}/nodes/{node_id}",
    summary="One node in full: page, diff against its parent's page, model calls",
)
def node(job_id: JobId, node_id: NodeId, service: ServiceDep) -> NodeDetail:
    return InspectorQueries(service).node(job_id, node_id)


@data.get(
    "/jobs/{job_id}/inspector.html",
    # errors are JSON as everywhere (a response_class of HTMLResponse would document them as HTML)
    responses={200: {"content": {"text/html": {"schema": {"type": "string"}}}}},
    response_class=Response,
    summary="The inspector page as one file that opens with no server (websynth show --html)",
)
async def standalone(job_id: JobId, service: ServiceDep) -> Response:
    page = await run_in_threadpool(standalone_html, InspectorQueries(service), job_id)
    return HTMLResponse(page, headers={"Cache-Control": "no-store"})


router.include_router(data)
