"""The demo upload of a first start: a synthetic needle-driver clip, labelled like any upload."""

from __future__ import annotations

import hashlib
import shutil

from sqlalchemy import select

from api.config import Settings
from api.db import session_factory, session_scope
from api.models import Video
from api.queueing import queue_episodes
from api.storage import Storage
from api.uploads import ReceivedUpload
from api.videos import UploadForm, register_video
from surgvil_label.video import Camera

DEMO_TASK = "pick up the needle"


def upload_demo(settings: Settings) -> int | None:
    """Synthesises the demo clip and uploads it, unless any video is stored already; returns its id."""
    from surgvil_label.cli import DEMO
    from surgvil_label.synth import SynthConfig, synthesize_episode
    from workers.celery_app import make_celery

    with session_scope(settings.database) as session:
        if session.scalar(select(Video.id).limit(1)) is not None:
            return None
    source = synthesize_episode(settings.data_dir / "demo-source", SynthConfig(**DEMO), overwrite=True).path
    storage = Storage(settings.data_dir)
    part = storage.upload_path()
    shutil.copyfile(source / "video.mp4", part)
    received = ReceivedUpload(path=part, filename="demo.mp4", size=part.stat().st_size,
                              sha256=hashlib.sha256(part.read_bytes()).hexdigest())
    form = UploadForm(DEMO["instrument"], DEMO_TASK, Camera.load(source / "camera.json"), None)
    with session_factory(settings.database)() as session:
        video = register_video(session, storage, received, form, actor="demo")
        session.commit()
        queue_episodes(make_celery(settings), session, video.episodes, actor="demo")
        return video.id
