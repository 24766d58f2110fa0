"""Collected transitions in the database (``collection_runs``, ``transitions`` of common.db).

A transition seen again (same pages, URLs and action: the same ``content_hash``) is not stored a
second time; the stored row's ``seen_count`` goes up instead. The insert-or-count is one
``INSERT ... ON CONFLICT (content_hash) DO UPDATE`` statement, so two collectors writing to the
same database at once cannot both insert it.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

from sqlalchemy import func, select
from sqlalchemy.dialects import postgresql, sqlite
from sqlalchemy.orm import Session, sessionmaker

from collection.records import TransitionRecord, write_jsonl
from common.db import CollectionRun, Transition, transaction
from common.db.base import utcnow

_RECORD_COLUMNS = (
    "run_id",
    "episode_index",
    "step_index",
    "start_url",
    "url_before",
    "observation_before",
    "action",
    "url_after",
    "observation_after",
    "screenshot_before",
    "screenshot_after",
    "duration_s",
    "content_hash",
)


class TransitionStore:
    """Writes one collection run and its transitions through the project's session factory."""

    def __init__(self, sessions: sessionmaker[Session]) -> None:
        self.sessions = sessions

    def start_run(self, seed: int | None, config: dict[str, Any]) -> str:
        with transaction(self.sessions) as session:
            run = CollectionRun(seed=seed, config=config, status="running", stats={})
            session.add(run)
            session.flush()
            return run.id

    def finish_run(self, run_id: str, status: str, stats: dict[str, Any]) -> None:
        with transaction(self.sessions) as session:
            run = session.get(CollectionRun, run_id)
            if run is None:
                raise KeyError(f"no collection run {run_id}")
            run.status, run.stats, run.finished_at = status, stats, utcnow()

    def add(self, record: TransitionRecord) -> bool:
        """Store the transition, or count it again if it is known; True when it was new."""
        values = {name: getattr(record, name) for name in _RECORD_COLUMNS}
        with transaction(self.sessions) as session:
            dialect = session.get_bind().dialect.name
            insert = {"postgresql": postgresql.insert, "sqlite": sqlite.insert}.get(dialect)
            if insert is None:
                raise RuntimeError(f"the transition store supports postgresql and sqlite, not {dialect}")
            stmt = insert(Transition).values(**values, seen_count=1)
            stmt = stmt.on_conflict_do_update(
                index_elements=[Transition.content_hash],
                set_={"seen_count": Transition.seen_count + 1},
            ).returning(Transition.seen_count)
            seen = session.execute(stmt).scalar_one()
        return seen == 1

    def count(self, run_id: str | None = None) -> int:
        with self.sessions() as session:
            query = select(func.count()).select_from(Transition)
            if run_id is not None:
                query = query.where(Transition.run_id == run_id)
            return int(session.execute(query).scalar_one())

    def records(self, run_id: str | None = None, batch: int = 500) -> Iterator[TransitionRecord]:
        """Stored transitions in insertion order (all runs, or the rows first stored by one run)."""
        last_id = 0
        while True:
            with self.sessions() as session:
                query = select(Transition).where(Transition.id > last_id).order_by(Transition.id).limit(batch)
                if run_id is not None:
                    query = query.where(Transition.run_id == run_id)
                rows = session.execute(query).scalars().all()
                if not rows:
                    return
                for row in rows:
                    last_id = row.id
                    yield _to_record(row)

    def export_jsonl(self, path: str | Path, run_id: str | None = None) -> int:
        """Write the stored transitions (of one run, or all) as JSONL; returns how many."""
        return write_jsonl(self.records(run_id), path)


def _to_record(row: Transition) -> TransitionRecord:
    return TransitionRecord(
        **{name: getattr(row, name) for name in _RECORD_COLUMNS},
        seen_count=row.seen_count,
        created_at=row.created_at,
    )
