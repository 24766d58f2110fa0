"""inspector: where a node's page came from, and which node a model call concerns

Revision ID: inspector_0001
Revises: search_0001
Create Date: 2026-12-15 22:20:00

"""
from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = 'inspector_0001'
down_revision: str | None = 'search_0001'
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table('nodes') as batch:
        batch.add_column(sa.Column('page_cache', sa.String(length=8), nullable=True))
    with op.batch_alter_table('model_calls') as batch:
        batch.add_column(sa.Column('node_index', sa.Integer(), nullable=True))
        batch.create_index('ix_model_calls_job_id_node_index', ['job_id', 'node_index'], unique=False)


def downgrade() -> None:
    with op.batch_alter_table('model_calls') as batch:
        batch.drop_index('ix_model_calls_job_id_node_index')
        batch.drop_column('node_index')
    with op.batch_alter_table('nodes') as batch:
        batch.drop_column('page_cache')
