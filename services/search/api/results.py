"""What jobs found: a job's tree and trajectories, and the SFT export of one job or of many."""

# No ``from __future__ import annotations``: FastAPI reads the endpoint annotations at runtime.

import functools
import tempfile
from collections.abc import Iterator
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import IO, Annotated, Any, Literal

from fastapi import APIRouter, Depends, Query
from fastapi.responses import StreamingResponse

from common.prompts.fit import FitError, TokenCounter, load_token_counter
from services.search.api.deps import ServiceDep, require_token
from services.search.api.errors import ERRORS, JSONL
from services.search.api.jobs import JobId
from services.search.jobs import JobError
from services.search.schemas import ExportCard, JobStatusName, StoredText, TrajectoryList, TreeView
from services.search.trajectories import ExportStats

router = APIRouter(prefix="/v1", tags=["results"], dependencies=[Depends(require_token)], responses=ERRORS)
TrajectoryKindName = Literal["valuable", "rollback"]
MIN_TOKENS = 16  # no policy record fits in fewer (the same floor as `websynth dataset --max-tokens`)
SPOOL_BYTES = 8 * 2**20  # an export larger than this is spooled on disk, not in memory

MaxTokens = Annotated[
    int | None,
    Query(ge=MIN_TOKENS, description="fit every record into this many tokens (needs tokenizer)"),
]
Tokenizer = Annotated[
    str | None,
    Query(
        min_length=1,
        max_length=1000,
        description="a tokenizer folder on the API server to count tokens with (the base model you train)",
    ),
]
FileName = Annotated[
    str,
    Query(
        min_length=7,
        max_length=200,
        pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]*\.jsonl$",
        description="the name the export is saved under (the card's data file)",
    ),
]
REST_BUILT_BY = "the search API's export (`GET /v1/export.jsonl`; one file, both kinds: filter on `kind`)"
Unfinished = Annotated[
    bool, Query(description="also export trajectories that do not end in stop (left out by default)")
]


class InvalidExport(JobError):
    status = 422
    kind = "invalid_export"


@router.get("/jobs/{job_id}/tree", summary="The job's search tree")
def tree(job_id: JobId, service: ServiceDep) -> TreeView:
    return service.tree(job_id)


@router.get("/jobs/{job_id}/trajectories", summary="The valuable and rollback trajectories of the tree")
def trajectories(
    job_id: JobId, service: ServiceDep, kind: TrajectoryKindName | None = None
) -> TrajectoryList:
    return service.trajectories(job_id, kind)


@functools.lru_cache(maxsize=4)
def _token_counter(path: str) -> TokenCounter:
    """The counter for a tokenizer folder, loaded once per folder (a load takes a second or two)."""
    try:
        is_folder = Path(path).is_dir()
    except (OSError, ValueError):  # a NUL byte, a name too long
        is_folder = False
    if not is_folder:
        raise InvalidExport(f"tokenizer {path!r} is not a folder on the API server")
    try:
        return load_token_counter(path)
    except ImportError as exc:
        raise InvalidExport(f"the API server cannot load tokenizers ({exc.name} is not installed)") from None
    except FitError as exc:
        raise InvalidExport(str(exc)) from None


def _counter(max_tokens: int | None, tokenizer: str | None) -> TokenCounter | None:
    if max_tokens is not None and tokenizer is None:
        raise InvalidExport("max_tokens needs tokenizer (the folder of the tokenizer to count tokens with)")
    return _token_counter(tokenizer) if tokenizer is not None else None


@dataclass
class JobExport:
    """The query of one job's export (and of its card)."""

    kind: TrajectoryKindName | None = None
    min_value: float | None = None
    unfinished: Unfinished = False
    max_tokens: MaxTokens = None
    tokenizer: Tokenizer = None

    def filters(self) -> dict[str, Any]:
        """What selects the records (``export_lines``'s filters), not how they are fitted."""
        out = asdict(self)
        del out["max_tokens"], out["tokenizer"]
        return out


@dataclass
class AllExport(JobExport):
    """The query of the export over all matching jobs: also by their status and task."""

    status: JobStatusName | None = None
    task_id: StoredText | None = None


def _export(service: ServiceDep, query: JobExport, **scope: Any) -> tuple[Iterator[str], ExportStats]:
    """The export's lines (written as they are read) and the stats they fill in."""
    count = _counter(query.max_tokens, query.tokenizer)
    stats = ExportStats()
    lines = service.export_lines(
        **scope, **query.filters(), max_tokens=query.max_tokens, count=count, stats=stats
    )
    return lines, stats


def _export_response(lines: Iterator[str], stats: ExportStats) -> StreamingResponse:
    """The export, written out first (so the headers can say what it holds), then streamed.

    ``X-Websynth-Records``, ``-Dropped`` (could not fit), ``-Unfinished`` (trajectories left out),
    ``-Longest-Chars`` and, with a tokenizer, ``-Longest-Tokens``: what a trainer's ``max_length``
    needs to be set right.
    """
    # closed by body() once sent (or here, when writing it fails)
    spool: IO[bytes] = tempfile.SpooledTemporaryFile(max_size=SPOOL_BYTES)  # noqa: SIM115
    try:
        for line in lines:
            spool.write(line.encode("utf-8"))
    except BaseException:
        spool.close()
        raise
    spool.seek(0)
    headers = {
        "X-Websynth-Records": str(stats.total),
        "X-Websynth-Dropped": str(sum(stats.dropped.values())),
        "X-Websynth-Unfinished": str(stats.unfinished),
        "X-Websynth-Longest-Chars": str(stats.longest_chars),
    }
    if stats.longest_tokens is not None:
        headers["X-Websynth-Longest-Tokens"] = str(stats.longest_tokens)

    def body() -> Iterator[bytes]:
        with spool:
            while chunk := spool.read(2**16):
                yield chunk

    return StreamingResponse(body(), media_type=JSONL, headers=headers)


@router.get(
    "/jobs/{job_id}/export.jsonl",
    response_class=StreamingResponse,
    summary="One job's trajectories as SFT JSON Lines",
)
def export_job(
    job_id: JobId, service: ServiceDep, query: Annotated[JobExport, Depends()]
) -> StreamingResponse:
    return _export_response(*_export(service, query, job_id=job_id))


@router.get(
    "/export.jsonl", response_class=StreamingResponse, summary="SFT JSON Lines over all matching jobs"
)
def export_all(service: ServiceDep, query: Annotated[AllExport, Depends()]) -> StreamingResponse:
    return _export_response(*_export(service, query))


def _card(service: ServiceDep, query: JobExport, file_name: str, **scope: Any) -> ExportCard:
    """Runs the export to its end (the card counts what it holds), then renders its card."""
    from training.card import export_report, render_card

    lines, stats = _export(service, query, **scope)
    for _ in lines:
        pass
    settings = {j: service.get(j).settings for j in stats.jobs}
    report = export_report(
        Path(file_name),
        stats,
        job_settings=settings,
        tokenizer=query.tokenizer,
        max_tokens=query.max_tokens,
        built_by=REST_BUILT_BY,
    )
    readme, info = render_card(report)
    return ExportCard(file_name=file_name, records=stats.total, readme=readme, dataset_info=info)


@router.get(
    "/jobs/{job_id}/export/card",
    summary="The dataset card of one job's export (the same filters as export.jsonl)",
)
def export_job_card(
    job_id: JobId,
    service: ServiceDep,
    query: Annotated[JobExport, Depends()],
    file_name: FileName = "export.jsonl",
) -> ExportCard:
    return _card(service, query, file_name, job_id=job_id)


@router.get("/export/card", summary="The dataset card of the export over all matching jobs (same filters)")
def export_all_card(
    service: ServiceDep, query: Annotated[AllExport, Depends()], file_name: FileName = "export.jsonl"
) -> ExportCard:
    return _card(service, query, file_name)
