"""What a running job is doing now: its phase, since when, and how its last model call went.

On a slow model a job spends minutes inside one model call, and its counters (iterations, nodes)
stand still meanwhile: without this a user sees ``running, iterations 0, error null`` for minutes
while the worker waits on the policy, or backs off before a rerun (issue 12). So the runner and
the search report each phase they enter (``PhaseBoard.enter``; the search through its ``on_phase``
hook, so ``mcts`` stays free of I/O), the job's call log reports each finished model call
(``PhaseBoard.call_done``), and one writer task puts the latest state on the job's row
(``jobs.phase``) whenever it changed. The write runs in a thread and only the newest state is
written, so reporting costs the search nothing and a slow database only delays the display. It is
fenced by the delivery's lease like every write of a delivery, but a lost lease is not raised
here: the next batch's commit raises it.

The REST job shows the row's phase as ``progress.phase`` (with the seconds spent in it);
``websynth status`` and ``submit --follow`` print it; the worker logs one line per iteration
(``iteration_line``).
"""

from __future__ import annotations

import asyncio
import contextlib
import enum
import logging
from collections.abc import Callable
from datetime import UTC, datetime
from typing import Any, Self

from sqlalchemy import update
from sqlalchemy.orm import Session, sessionmaker

from services.search.jobs import CallRecord, Job, JobStatus

log = logging.getLogger(__name__)


class Phase(enum.StrEnum):
    """The phases of a job, in the order one batch goes through them."""

    WAITING = "waiting"  # for the model services to answer their health checks
    PROPOSING = "proposing"  # the policy, for each leaf of the batch
    PREDICTING = "predicting"  # the world model (or the page cache), one page per candidate
    SCORING = "scoring"  # the reward model, one score per new page
    COMMITTING = "committing"  # the batch's rows
    BACKING_OFF = "backing_off"  # a service was unavailable: rerun n of m after a pause
    EXTRACTING = "extracting"  # trajectories and rollback reflections, after the search


def _now() -> datetime:
    return datetime.now(UTC)


def call_outcome(record: CallRecord) -> dict[str, Any]:
    """A finished model call as the phase shows it: role, outcome, seconds, tokens, error."""
    return {
        "role": record.role,
        "outcome": str(record.outcome),
        "latency_s": round(record.latency_s, 3),
        "tokens": record.prompt_tokens + record.completion_tokens,
        "error": (record.error or "")[:300] or None,
        "at": _now().isoformat(),
    }


Writer = Callable[[dict[str, Any]], None]


def row_writer(sessions: sessionmaker[Session], job_id: str, lease: int) -> Writer:
    """Writes a phase onto the job's row while this delivery holds it (a lost lease writes nothing)."""

    def write(phase: dict[str, Any]) -> None:
        with sessions.begin() as session:
            session.execute(
                update(Job)
                .where(Job.id == job_id, Job.attempts == lease, Job.status == JobStatus.RUNNING.value)
                .values(phase=phase)
            )

    return write


class PhaseBoard:
    """The job's current phase and last model call, written to its row as they change.

    ``async with PhaseBoard(writer):`` runs the writer task; leaving it writes the last state.
    ``enter`` and ``call_done`` are plain calls (the search's hook is synchronous).
    """

    def __init__(self, write: Writer, clock: Callable[[], datetime] = _now) -> None:
        self._write = write
        self._clock = clock
        self.state: dict[str, Any] = {}
        self._changed = asyncio.Event()
        self._task: asyncio.Task[None] | None = None
        self._writing = asyncio.Lock()  # one write at a time, so an older state never lands last
        self.history: list[str] = []  # each phase entered, in order (what tests and logs read)

    def enter(self, phase: Phase, detail: str = "", **extra: Any) -> None:
        """Now in ``phase``; ``detail`` says of what (``3 pages``), ``extra`` adds fields
        (``rerun``/``of``, ``until``)."""
        last_call = self.state.get("last_call")
        self.state = {"name": phase.value, "detail": detail, "since": self._clock().isoformat(), **extra}
        if last_call is not None:
            self.state["last_call"] = last_call
        self.history.append(phase.value)
        self._changed.set()

    def waiting_for(self, why: str) -> None:
        """The environment's hook while the services do not answer: what the job waits for (the
        phase and its start stay; only the detail changes)."""
        if self.state.get("name") != Phase.WAITING.value:
            self.enter(Phase.WAITING, why)
            return
        self.state = {**self.state, "detail": why}
        self._changed.set()

    def on_phase(self, name: str, detail: str) -> None:
        """The search's hook (``mcts.search(on_phase=...)``): its phases by name."""
        self.enter(Phase(name), detail)

    def call_done(self, record: CallRecord) -> None:
        """The call log's hook: a model call finished (well or not)."""
        self.state = {**self.state, "last_call": call_outcome(record)}
        self._changed.set()

    async def __aenter__(self) -> Self:
        self._task = asyncio.create_task(self._run())
        return self

    async def __aexit__(self, *_: object) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
        if self.state:
            await self.flush()

    async def _run(self) -> None:
        while True:
            await self._changed.wait()
            await self.flush()

    async def flush(self) -> None:
        """Write the state now (before the job's end, which no later phase write may follow)."""
        async with self._writing:
            self._changed.clear()
            snapshot = dict(self.state)
            try:
                await asyncio.to_thread(self._write, snapshot)
            except Exception:  # the display only: the batch commits report the database's problems
                log.warning("could not record the job's phase", exc_info=True)


def iteration_line(job_id: str, iterations: int, budget: int, nodes: int, best: float, tokens: int,
                   last_call: dict[str, Any] | None) -> str:  # fmt: skip
    """The worker's log line of one committed batch: where the job is and its last model call."""
    line = f"job {job_id[:8]}: iteration {iterations}/{budget}, nodes {nodes}, best {best:.2f}"
    line += f", tokens {tokens:,}"
    if last_call:
        line += f"; last call {describe_call(last_call)}"
    return line


def describe_call(call: dict[str, Any]) -> str:
    """``policy ok in 41.2 s (1,234 tokens)`` and the error of a failed one."""
    text = f"{call['role']} {call['outcome']} in {call['latency_s']:.1f} s ({call['tokens']:,} tokens)"
    if call.get("error"):
        text += f": {call['error'][:120]}"
    return text


def describe_phase(phase: dict[str, Any] | None, for_s: float | None = None) -> str:
    """One line for the CLI: ``predicting 3 pages for 12 s; last call policy ok in 41.2 s``."""
    if not phase:
        return ""
    name = str(phase.get("name", "")).replace("_", " ")
    text = f"{name} {phase.get('detail') or ''}".strip()
    if for_s is not None:
        text += f" for {for_s:.0f} s"
    if phase.get("last_call"):
        text += f"; last call {describe_call(phase['last_call'])}"
    return text
