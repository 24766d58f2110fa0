"""rel2: delivery bookkeeping on jobs (message id, dispatch and heartbeat times, requeues, poison count, history)

Revision ID: rel2_0001
Revises: data_0001
Create Date: 2026-12-23 18:30:00

"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op
from sqlalchemy.dialects import postgresql

revision: str = "rel2_0001"
down_revision: str | None = "data_0001"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table("jobs") as batch:
        batch.add_column(sa.Column("message_id", sa.String(length=64), nullable=True))
        batch.add_column(sa.Column("dispatched_at", sa.DateTime(timezone=True), nullable=True))
        batch.add_column(sa.Column("heartbeat_at", sa.DateTime(timezone=True), nullable=True))
        batch.add_column(sa.Column("requeues", sa.Integer(), server_default="0", nullable=False))
        batch.add_column(sa.Column("stalled_deliveries", sa.Integer(), server_default="0", nullable=False))
        batch.add_column(sa.Column("claim_iteration", sa.Integer(), nullable=True))
        batch.add_column(
            sa.Column(
                "history",
                sa.JSON().with_variant(postgresql.JSONB(astext_type=sa.Text()), "postgresql"),
                nullable=True,
            )
        )


def downgrade() -> None:
    with op.batch_alter_table("jobs") as batch:
        for name in (
            "history",
            "claim_iteration",
            "stalled_deliveries",
            "requeues",
            "heartbeat_at",
            "dispatched_at",
            "message_id",
        ):
            batch.drop_column(name)
