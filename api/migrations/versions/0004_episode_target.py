"""episodes.target: the instrument to fit, the video's at first, changed by a rerun with a target

Revision ID: 0004
Revises: 0003
"""

import sqlalchemy as sa
from alembic import op

revision = "0004"
down_revision = "0003"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("episodes") as batch_op:
        batch_op.add_column(sa.Column("target", sa.String(length=32), nullable=True))
    # Episodes so far were labelled with their video's target (episode.json has it).
    op.execute("UPDATE episodes SET target = (SELECT videos.target FROM videos WHERE videos.id = episodes.video_id)")


def downgrade() -> None:
    with op.batch_alter_table("episodes") as batch_op:
        batch_op.drop_column("target")
