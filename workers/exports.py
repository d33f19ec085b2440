"""Building an export for a worker: the dataset folder, its .tar, the manifest in the database.

Safe to run twice: a built export is left alone, one another live worker builds is
skipped, and the dataset and the .tar are each written under a temporary name first.
"""

from __future__ import annotations

import tarfile
import time

from api.config import Settings
from api.db import session_scope
from api.models import Export, utcnow
from api.storage import Storage
from surgvil_label.files import atomic_path


def build_export(settings: Settings, export_id: int) -> None:
    if not _claim(settings, export_id):
        return
    storage = Storage(settings.data_dir)
    with session_scope(settings.database) as session:
        export = session.get(Export, export_id)
        episode_ids, format, camera_motion = list(export.episode_ids), export.format, export.camera_motion
    folder = storage.export_dir(export_id)
    try:
        from surgvil_label.export import ExportConfig, export_dataset

        manifest = export_dataset([storage.episode_dir(i) for i in episode_ids], folder / "dataset", format,
                                  config=ExportConfig(camera_motion=camera_motion), overwrite=True,
                                  progress=_Progress(settings, export_id))
        with atomic_path(folder / "dataset.tar") as tmp, tarfile.open(tmp, "w") as tar:
            tar.add(folder / "dataset", arcname="dataset")
    except Exception as e:  # the export fails with the reason; the episodes are untouched
        _record(settings, export_id, status="failed", error=f"{type(e).__name__}: {e}"
                if not isinstance(e, (ValueError, FileExistsError)) else str(e))
        return
    _record(settings, export_id, status="built", manifest=_public(manifest),
            archive_bytes=(folder / "dataset.tar").stat().st_size)


def _claim(settings: Settings, export_id: int) -> bool:
    with session_scope(settings.database) as session:
        export = session.get(Export, export_id, with_for_update=True)
        if export is None or export.status in ("built", "failed"):
            return False
        if export.status == "building" and (utcnow() - export.updated_at).total_seconds() < settings.stale_job_s:
            return False
        export.status, export.updated_at = "building", utcnow()
        return True


def _record(settings: Settings, export_id: int, **values) -> None:
    with session_scope(settings.database) as session:
        export = session.get(Export, export_id)
        if export is not None:
            for name, value in values.items():
                setattr(export, name, value)


def _public(manifest: dict) -> dict:
    """The manifest without the server's own paths (where episode folders and videos live)."""
    episodes = [{k: v for k, v in e.items() if k not in ("source", "video")} for e in manifest["episodes"]]
    return {**manifest, "episodes": episodes}


class _Progress:
    """export_dataset's progress callback: frames done, at most once a second; it is also the heartbeat."""

    def __init__(self, settings: Settings, export_id: int):
        self.settings, self.export_id, self.last = settings, export_id, 0.0

    def __call__(self, done: int, total: int) -> None:
        if time.monotonic() - self.last >= 1.0 or done == total:
            self.last = time.monotonic()
            _record(self.settings, self.export_id, progress_done=done, progress_total=total, updated_at=utcnow())
