"""Choosing the episodes of an export: accepted ones, or ids an admin names."""

from __future__ import annotations

from sqlalchemy import select
from sqlalchemy.orm import Session

from api.lifecycle import Conflict
from api.models import Episode, Role, Status, Video

# An admin may export a labelled episode nobody has reviewed yet; nobody exports a rejected
# or unlabelled one.
EXPORTABLE = {Role.admin: (Status.accepted, Status.labeled)}


def select_episodes(session: Session, role: str, episode_ids: list[int] | None, status: str,
                    task: str | None, instrument: str | None) -> list[Episode]:
    """The episodes an export request names, in id order; Conflict names one that may not go in."""
    allowed = EXPORTABLE.get(role, (Status.accepted,))
    if episode_ids:
        episodes = {e.id: e for e in session.scalars(select(Episode).where(Episode.id.in_(episode_ids)))}
        missing = sorted(set(episode_ids) - set(episodes))
        if missing:
            raise LookupError(f"no episode {missing[0]}")
        for episode in episodes.values():
            if episode.status not in allowed:
                raise Conflict(f"episode {episode.id} is {episode.status}; "
                               f"only {' or '.join(allowed)} episodes can be exported")
        return [episodes[i] for i in sorted(episodes)]
    if status not in allowed:
        raise Conflict(f"a {role} token exports {' or '.join(allowed)} episodes, not {status} ones")
    query = select(Episode).join(Video).where(Episode.status == status)
    if task:
        query = query.where(Video.task == task)
    if instrument:
        query = query.where(Video.instrument == instrument)
    episodes = list(session.scalars(query.order_by(Episode.id)))
    if not episodes:
        raise ValueError("no episodes match; accept some first, or change the filter")
    return episodes
