"""The database is the truth about jobs; the reconciler makes the broker agree with it.

A job can lose its broker message without its row saying so: the message was acknowledged by a
worker whose retries against a down database ran out, a broker restart without persistence, a
publish whose confirm never came. The row then stays ``queued`` or ``running`` forever. The
reconciler's sweep finds those jobs and sends each a fresh message:

- **queued, message gone**: sent longer than ``search.queued_grace_s`` ago while the broker's
  queue has held no waiting message for that long too. With one prefetched message per worker,
  acknowledged only when the job ends, a queued job's message is either waiting in the queue or
  in the hands of a worker that is about to claim it (it took it off the queue less than a grace
  period ago), so a queue empty for a grace period means the message is gone. A queue that never
  drains (a backlog, or no worker at all) postpones the check until it does: nothing is lost by
  waiting, since no worker could have run the job sooner.
- **running, lease expired**: no heartbeat from its worker for ``search.lease_timeout_s`` (a
  running delivery beats every batch and every third of the lease in between).

A re-sent job gets a new message id; its row keeps it, and a claim refuses any other message, so
an old copy that was only late (not lost) runs nothing. The lease (``attempts``) of a running job
is bumped as it is re-sent, so a worker that was only partitioned stops at its next write. Each
job is re-sent at most ``search.max_requeues`` times; the next time it is failed, naming why.
Every re-send and give-up is appended to the job's ``history``.

Where it runs: a thread in the search API process (``ReconcilerLoop``, started with the app),
every ``search.reconcile_interval_s``. Not Celery beat: beat is one more process to deploy and
keep single, and it would run through the very broker whose lost messages it must repair; the API
already holds the database and the broker connection, and is up whenever jobs can be submitted.
Several API replicas may sweep at once: each re-send takes the job's row lock and re-checks the
condition, so a job is re-sent once per stranding.

``retry`` is the same re-send asked for by a user (``POST /v1/jobs/{id}/retry``, ``websynth
retry``): for a failed job, or a stranded one (by the rules above, except that a user may re-send
a queued job past its grace period whatever the queue holds).
"""

from __future__ import annotations

import logging
import threading
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import datetime, timedelta

from sqlalchemy import or_, select
from sqlalchemy.orm import InstrumentedAttribute, Session, sessionmaker

from common.db import transaction
from common.db.base import utcnow
from common.settings import Settings
from services.search.jobs.errors import JobConflict, JobNotFound, QueueUnavailable
from services.search.jobs.lifecycle import give_up, not_requeued, requeue
from services.search.jobs.tables import Job, JobStatus

log = logging.getLogger(__name__)

Send = Callable[[str, str], None]  # (job_id, message_id): raises when the broker did not take it


@dataclass
class SweepReport:
    """What one sweep did, by job id."""

    requeued: dict[str, str] = field(default_factory=dict)  # job -> reason
    failed: dict[str, str] = field(default_factory=dict)  # job -> reason (requeues used up)
    unsent: dict[str, str] = field(default_factory=dict)  # job -> broker error (tried next sweep)


class Reconciler:
    """Finds stranded jobs and re-sends them (``sweep``), or one job on request (``retry``)."""

    def __init__(
        self,
        sessions: sessionmaker[Session],
        settings: Settings,
        send: Send,
        ready_messages: Callable[[], int],
    ) -> None:
        self.sessions = sessions
        self.search = settings.search
        self.send = send
        self.ready_messages = ready_messages
        # The last time the queue held a waiting message (as far as this reconciler knows: it
        # starts as now). A message handed to a worker just then may not be claimed yet.
        self._queue_seen_busy = utcnow()

    # --- the periodic sweep ------------------------------------------------------------------------

    def sweep(self, now: datetime | None = None) -> SweepReport:
        now = now or utcnow()
        report = SweepReport()
        expired = self._expired_leases(now)
        log.debug("sweep at %s: %d running jobs past their lease", now.isoformat(), len(expired))
        for job_id in expired:
            self._requeue(job_id, now, report, manual=False)
        if self.ready_messages() > 0:
            self._queue_seen_busy = now
        elif (now - self._queue_seen_busy).total_seconds() > self.search.queued_grace_s:
            for job_id in self._stale_queued(now):
                self._requeue(job_id, now, report, manual=False)
        for job_id, reason in report.requeued.items():
            log.warning("job %s re-queued: %s", job_id, reason)
        for job_id, reason in report.failed.items():
            log.error("job %s failed by the reconciler: %s", job_id, reason)
        return report

    def _expired_leases(self, now: datetime) -> list[str]:
        return self._older(JobStatus.RUNNING, Job.heartbeat_at, self.search.lease_timeout_s, now)

    def _stale_queued(self, now: datetime) -> list[str]:
        return self._older(JobStatus.QUEUED, Job.dispatched_at, self.search.queued_grace_s, now)

    def _older(
        self, status: JobStatus, since: InstrumentedAttribute[datetime | None], seconds: float, now: datetime
    ) -> list[str]:
        """Jobs in ``status`` whose ``since`` column is unset or more than ``seconds`` old."""
        cutoff = now - timedelta(seconds=seconds)
        with self.sessions() as session:
            query = select(Job.id).where(Job.status == status.value, or_(since.is_(None), since < cutoff))
            return list(session.scalars(query))

    # --- a user's retry ----------------------------------------------------------------------------

    def retry(self, job_id: str) -> None:
        """Re-send a failed or stranded job; ``JobConflict`` says why another one is left alone."""
        report = SweepReport()
        self._requeue(job_id, utcnow(), report, manual=True)
        if job_id in report.unsent:
            raise QueueUnavailable(
                f"job {job_id} was not re-queued: the broker did not take it ({report.unsent[job_id]}); "
                "the job is marked failed with that reason"
            )

    # --- the one write -------------------------------------------------------------------------------

    def _requeue(self, job_id: str, now: datetime, report: SweepReport, *, manual: bool) -> None:
        message_id = str(uuid.uuid4())
        with transaction(self.sessions) as session:
            # A row another transaction holds is skipped: that writer is alive, or Postgres ends
            # its transaction within a lease (the workers' idle_in_transaction_session_timeout).
            job = session.get(Job, job_id, with_for_update={"skip_locked": True})
            if job is None:
                if not manual:
                    return
                if session.get(Job, job_id) is None:
                    raise JobNotFound(f"no job with id {job_id!r}")
                raise JobConflict(f"job {job_id} is being written right now; retry it in a moment")
            reason = self._stranded(job, now, manual=manual)
            if reason is None:
                log.debug("job %s: not stranded (%s)", job_id, job.status)
                return
            if not manual and job.requeues >= self.search.max_requeues:
                error = f"stranded {job.requeues + 1} times, gave up: {reason}"
                give_up(job, error, now)
                report.failed[job_id] = error
                return
            requeue(job, message_id, reason, manual=manual, now=now)
            report.requeued[job_id] = reason
        try:
            self.send(job_id, message_id)
        except Exception as exc:
            report.requeued.pop(job_id, None)
            report.unsent[job_id] = str(exc) or type(exc).__name__
            self._unsent(job_id, message_id, f"re-send not taken by the broker: {exc}", fail=manual)

    def _unsent(self, job_id: str, message_id: str, reason: str, *, fail: bool) -> None:
        """The broker refused the re-send: a sweep leaves the job queued (the next sweep tries
        again, counting it); a user's retry fails it again with the reason."""
        with transaction(self.sessions) as session:
            job = session.get(Job, job_id, with_for_update=True)
            if job is None or job.message_id != message_id:
                return
            not_requeued(job, reason, fail=fail)

    def _stranded(self, job: Job, now: datetime, *, manual: bool) -> str | None:
        """Why ``job`` needs a new message, or None; for a user's retry, ``JobConflict`` instead."""
        status = JobStatus(job.status)
        if status is JobStatus.FAILED:
            if manual:
                return f"retried by request after: {job.error or 'no error recorded'}"
            return None
        if status.finished:
            if manual:
                raise JobConflict(
                    f"job {job.id} has {status.value}; only a failed or stranded job is retried"
                )
            return None
        if status is JobStatus.RUNNING:
            beat = job.heartbeat_at
            age = None if beat is None else (now - beat).total_seconds()
            if age is None or age > self.search.lease_timeout_s:
                seen = "never" if age is None else f"{age:.0f} s ago"
                return (
                    f"lease expired: worker {job.worker_id} last beat {seen} "
                    f"(lease {self.search.lease_timeout_s:g} s)"
                )
            if manual:
                raise JobConflict(
                    f"job {job.id} is running on {job.worker_id} (heartbeat {age:.0f} s ago); "
                    f"it is retried only after {self.search.lease_timeout_s:g} s without one"
                )
            return None
        sent = job.dispatched_at
        age = None if sent is None else (now - sent).total_seconds()
        if age is None or age > self.search.queued_grace_s:
            seen = "never" if age is None else f"{age:.0f} s ago"
            return f"queued without a broker message: sent {seen}, no message waiting in the queue"
        if manual:
            raise JobConflict(
                f"job {job.id} was queued {age:.0f} s ago and waits for a worker; "
                f"it is retried only after {self.search.queued_grace_s:g} s"
            )
        return None


class ReconcilerLoop:
    """``reconciler.sweep()`` every ``interval_s`` in a daemon thread, until ``stop``."""

    def __init__(self, reconciler: Reconciler, interval_s: float) -> None:
        self.reconciler = reconciler
        self.interval_s = interval_s
        self.sweeps = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="job-reconciler", daemon=True)

    def start(self) -> ReconcilerLoop:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=10)

    def _run(self) -> None:
        while not self._stop.wait(self.interval_s):
            try:
                self.reconciler.sweep()
            except Exception:  # the database or the broker is down: the next sweep tries again
                log.warning("reconciler sweep failed; next in %.0f s", self.interval_s, exc_info=True)
            self.sweeps += 1
