"""data: whether a stored trajectory ends in stop (the export leaves unfinished ones out)

Rows written before this revision count as finished: they were exported as they are until now.

Revision ID: data_0001
Revises: inspector_0001
Create Date: 2026-12-23 18:30:00

"""
from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = 'data_0001'
down_revision: str | None = 'inspector_0001'
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table('trajectories') as batch:
        batch.add_column(sa.Column('finished', sa.Boolean(), server_default=sa.true(), nullable=False))


def downgrade() -> None:
    with op.batch_alter_table('trajectories') as batch:
        batch.drop_column('finished')
