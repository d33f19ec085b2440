"""Decisions made in the 3D view, recorded exactly as the review page's are."""

from __future__ import annotations

from collections.abc import Callable

from api.db import session_scope
from api.lifecycle import review
from api.models import Episode


def decision_recorder(database_url: str) -> Callable[[int, str, str | None, str], None]:
    """decide(episode_id, "accept"|"reject", reason, reviewer): an audit event and the new status, or an error."""

    def decide(episode_id: int, decision: str, reason: str | None, reviewer: str) -> None:
        with session_scope(database_url) as session:
            episode = session.get(Episode, episode_id)
            if episode is None:
                raise ValueError(f"episode {episode_id} no longer exists")
            review(session, episode, decision, reason, reviewer)

    return decide
