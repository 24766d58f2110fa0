"""Search jobs: their tables, every status write (``lifecycle``), every read (``queries``) and the
service the REST API and the CLI call (``service``)."""

from services.search.jobs.errors import InvalidJob, JobConflict, JobError, JobNotFound, QueueUnavailable
from services.search.jobs.lifecycle import (
    BatchWrite,
    CallRecord,
    ClaimedJob,
    ClaimRefused,
    JobLifecycle,
    LeaseLost,
)
from services.search.jobs.queries import JobQueries
from services.search.jobs.service import JobService, start_page_problem
from services.search.jobs.tables import (
    CallOutcome,
    Job,
    JobStatus,
    ModelCall,
    Node,
    Trajectory,
    TrajectoryKind,
)

__all__ = [
    "BatchWrite",
    "CallOutcome",
    "CallRecord",
    "ClaimRefused",
    "ClaimedJob",
    "InvalidJob",
    "Job",
    "JobConflict",
    "JobError",
    "JobLifecycle",
    "JobNotFound",
    "JobQueries",
    "JobService",
    "JobStatus",
    "LeaseLost",
    "ModelCall",
    "Node",
    "QueueUnavailable",
    "Trajectory",
    "TrajectoryKind",
    "start_page_problem",
]
