"""``/healthz`` (the database answers) and ``/metrics``; neither needs the token."""

# No ``from __future__ import annotations``: FastAPI reads the endpoint annotations at runtime.

from fastapi import APIRouter
from fastapi.responses import Response
from prometheus_client import CONTENT_TYPE_LATEST
from sqlalchemy import text

from services.http import ApiError
from services.search.api.deps import MetricsDep, ServiceDep

router = APIRouter(tags=["ops"])


@router.get("/healthz")
def healthz(service: ServiceDep) -> dict[str, str]:
    try:
        with service.sessions() as session:
            session.execute(text("SELECT 1"))
    except Exception as exc:
        raise ApiError(503, f"database unreachable: {type(exc).__name__}", "unavailable") from exc
    return {"status": "ok", "role": "search"}


@router.get("/metrics", response_class=Response)
def prometheus(metrics: MetricsDep) -> Response:
    return Response(metrics.render(), media_type=CONTENT_TYPE_LATEST)
