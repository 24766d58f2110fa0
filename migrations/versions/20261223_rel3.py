"""rel3: model spend recorded as each call returns (pending), and the spend a killed delivery lost

Revision ID: rel3_0001
Revises: serve2_0001
Create Date: 2026-12-23 19:50:00

"""
from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = 'rel3_0001'
down_revision: str | None = 'serve2_0001'
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

COLUMNS = [
    ('pending_prompt_tokens', sa.BigInteger()),
    ('pending_completion_tokens', sa.BigInteger()),
    ('pending_calls', sa.Integer()),
    ('lost_prompt_tokens', sa.BigInteger()),
    ('lost_completion_tokens', sa.BigInteger()),
    ('lost_calls', sa.Integer()),
]


def upgrade() -> None:
    with op.batch_alter_table('jobs') as batch:
        for name, type_ in COLUMNS:
            batch.add_column(sa.Column(name, type_, nullable=False, server_default='0'))


def downgrade() -> None:
    with op.batch_alter_table('jobs') as batch:
        for name, _ in reversed(COLUMNS):
            batch.drop_column(name)
