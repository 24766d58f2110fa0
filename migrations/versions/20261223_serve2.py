"""serve2: the phase a running job is in (what it waits on, since when, its last model call)

Revision ID: serve2_0001
Revises: rel2_0001
Create Date: 2026-12-23 18:20:00

"""
from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op
from sqlalchemy.dialects import postgresql

revision: str = 'serve2_0001'
down_revision: str | None = 'rel2_0001'
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table('jobs') as batch:
        batch.add_column(sa.Column(
            'phase',
            sa.JSON().with_variant(postgresql.JSONB(astext_type=sa.Text()), 'postgresql'),
            nullable=True,
        ))


def downgrade() -> None:
    with op.batch_alter_table('jobs') as batch:
        batch.drop_column('phase')
