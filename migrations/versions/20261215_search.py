"""search re-cut: the URL cache's savings and notes on jobs, world-model calls by phase; jobs stored
before the job spec knew ``parallel`` keep one leaf per batch

Revision ID: search_0001
Revises: eval_0001
Create Date: 2026-12-15 12:00:00

``jobs.cache_saved`` counts the world-model calls (or their page halves) the URL cache made
unnecessary, ``jobs.notes`` what a job's search had to work around (a world model that could not
continue a reply), ``model_calls.phase`` which phase of a world-model call a row is (full, url,
page). A job row stores its resolved spec; a knob the row lacks takes the spec's default when the job is
run (``common.job_spec.stored_spec``). ``parallel`` (W) defaults to 4, but a queued or running job
stored before it existed was searched, or resumes, one leaf at a time: its row gets ``parallel: 1``
so a resumed job goes on building the tree it started.
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op
from sqlalchemy.dialects import postgresql

revision: str = "search_0001"
down_revision: str | None = "eval_0001"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

_JSON = sa.JSON().with_variant(postgresql.JSONB(astext_type=sa.Text()), "postgresql")
_jobs = sa.table(
    "jobs", sa.column("id", sa.String), sa.column("status", sa.String), sa.column("settings", _JSON)
)
# the knobs a job row held before this revision (what the older worker accepts)
_OLD_KNOBS = {
    "iterations", "max_depth", "wall_time_s", "max_tokens", "seed", "k", "exploration", "value_threshold",
    "trajectory_threshold", "stop_at_goal",
}  # fmt: skip


def _unfinished() -> list[tuple[str, dict]]:
    query = sa.select(_jobs.c.id, _jobs.c.settings).where(_jobs.c.status.in_(["queued", "running"]))
    return [(job_id, dict(settings or {})) for job_id, settings in op.get_bind().execute(query)]


def _store(job_id: str, settings: dict) -> None:
    op.get_bind().execute(_jobs.update().where(_jobs.c.id == job_id).values(settings=settings))


def upgrade() -> None:
    op.add_column("jobs", sa.Column("cache_saved", sa.Integer(), server_default="0", nullable=False))
    op.add_column("jobs", sa.Column("notes", _JSON, nullable=True))
    op.add_column("model_calls", sa.Column("phase", sa.String(length=8), nullable=True))
    for job_id, settings in _unfinished():
        if "parallel" not in settings:
            _store(job_id, {**settings, "parallel": 1})


def downgrade() -> None:
    """The older worker refuses knobs it does not know: unfinished jobs keep only the old ones."""
    for job_id, settings in _unfinished():
        _store(job_id, {k: v for k, v in settings.items() if k in _OLD_KNOBS})
    with op.batch_alter_table("model_calls") as table:
        table.drop_column("phase")
    with op.batch_alter_table("jobs") as table:
        table.drop_column("notes")
        table.drop_column("cache_saved")
