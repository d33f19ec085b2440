"""The data folder: content-addressed videos, one folder per episode, uploads in progress.

    data/videos/ab/<sha256>.<ext>   each distinct file once, whoever uploaded it
    data/episodes/<id>/             the episode folder of DESIGN.md (episode.json, masks/, poses.json ...)
    data/uploads/<random>.part      an upload being received; renamed into videos/ or deleted
    data/exports/<id>/              dataset/ (a built export) and dataset.tar

Names under data/ come from hashes and ids only, never from what a client sent.
"""

from __future__ import annotations

import fcntl
import os
import shutil
import uuid
from pathlib import Path

# PyAV container names -> the extension players expect; anything else keeps a neutral one.
EXTENSIONS = {"mov,mp4,m4a,3gp,3g2,mj2": ".mp4", "matroska,webm": ".mkv", "avi": ".avi", "mpegts": ".ts"}


class Storage:
    def __init__(self, root: Path):
        self.root = Path(root)

    def upload_path(self) -> Path:
        folder = self.root / "uploads"
        folder.mkdir(parents=True, exist_ok=True)
        return folder / f"{uuid.uuid4().hex}.part"

    def keep_video(self, received: Path, sha256: str, container: str) -> Path:
        """Moves a received upload to its content address; a copy already there wins. Returns it relative."""
        relative = Path("videos") / sha256[:2] / f"{sha256}{EXTENSIONS.get(container, '.video')}"
        target = self.root / relative
        if target.exists():
            received.unlink(missing_ok=True)
        else:
            target.parent.mkdir(parents=True, exist_ok=True)
            os.replace(received, target)
        return relative

    def video(self, relative: str) -> Path:
        return self.root / relative

    def drop_video(self, relative: str) -> None:
        (self.root / relative).unlink(missing_ok=True)

    def episode_dir(self, episode_id: int) -> Path:
        return self.root / "episodes" / str(int(episode_id))

    def drop_episode(self, episode_id: int) -> None:
        shutil.rmtree(self.episode_dir(episode_id), ignore_errors=True)

    def export_dir(self, export_id: int) -> Path:
        """Holds `dataset/` (the export) and `dataset.tar` (the same, as one download)."""
        return self.root / "exports" / str(int(export_id))

    def export_file(self, export_id: int, relative: str) -> Path | None:
        """A file of a built export by its path inside the dataset, or None (also for paths leaving it)."""
        root = (self.export_dir(export_id) / "dataset").resolve()
        target = (root / relative).resolve()
        if not target.is_relative_to(root) or not target.is_file():
            return None
        return target

    def clear_partial_uploads(self) -> int:
        """Deletes uploads left by a process that stopped mid-upload; returns how many.

        An upload in progress holds a lock on its part (api/uploads.py), so another API
        process starting on the same data folder leaves it alone; a dead process's lock is gone.
        """
        cleared = 0
        for part in (self.root / "uploads").glob("*.part"):
            try:
                with open(part, "rb") as f:
                    fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
                    part.unlink()
                    cleared += 1
            except (BlockingIOError, FileNotFoundError):
                continue
        return cleared

    def writable(self) -> bool:
        probe = self.root / f".probe-{uuid.uuid4().hex}"
        try:
            self.root.mkdir(parents=True, exist_ok=True)
            probe.write_bytes(b"ok")
            probe.unlink()
            return True
        except OSError:
            return False
