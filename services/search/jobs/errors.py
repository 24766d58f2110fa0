"""The requests the job service refuses; ``status`` is the HTTP status the API answers with."""

from __future__ import annotations


class JobError(Exception):
    status = 400
    kind = "bad_request"

    def __init__(self, detail: str) -> None:
        super().__init__(detail)
        self.detail = detail


class JobNotFound(JobError):
    status = 404
    kind = "not_found"


class InvalidJob(JobError):
    status = 422
    kind = "invalid_job"


class JobConflict(JobError):
    status = 409
    kind = "conflict"


class QueueUnavailable(JobError):
    status = 503
    kind = "queue_unavailable"


class InputTooLarge(JobError):
    status = 413
    kind = "too_large"
