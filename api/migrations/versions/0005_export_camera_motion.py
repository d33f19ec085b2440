"""exports.camera_motion: split | drop | keep, what an export does with episodes whose camera moved

Revision ID: 0005
Revises: 0004
"""

import sqlalchemy as sa
from alembic import op

revision = "0005"
down_revision = "0004"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("exports") as batch_op:
        batch_op.add_column(sa.Column("camera_motion", sa.String(length=8), server_default="split", nullable=False))
    # Exports made before the option existed exported every episode whole.
    op.execute("UPDATE exports SET camera_motion = 'keep'")


def downgrade() -> None:
    with op.batch_alter_table("exports") as batch_op:
        batch_op.drop_column("camera_motion")
