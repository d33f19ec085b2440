"""`export_dataset`: labelled episode folders -> one dataset folder a stock loader reads.

Built in a staging folder beside `out` and renamed onto it only when complete, so a
failed or interrupted export leaves nothing half-written (a Celery task can retry it).
The dataset's `manifest.json` lists its episodes, frame counts, the sha256 of every other
file, the software version and the config: enough to check a copy and rebuild it.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Literal

import surgvil_label
from surgvil_label.actions import DEFAULT_SPEED
from surgvil_label.export import FORMATS
from surgvil_label.export.gr00t import write_gr00t
from surgvil_label.export.lerobot import write_lerobot
from surgvil_label.export.sources import SourceEpisode, load_sources
from surgvil_label.files import staged_dir, write_json

Format = Literal["lerobot", "gr00t"]
WRITERS = {"lerobot": write_lerobot, "gr00t": write_gr00t}
assert tuple(WRITERS) == FORMATS


@dataclass(frozen=True)
class ExportConfig:
    """speed: the paper's resampling factor (1.0 keeps the video's timing); crf: H.264 quality (lower = better)."""

    speed: float = DEFAULT_SPEED
    crf: int = 20

    def __post_init__(self):
        if not 0.1 <= self.speed <= 10:
            raise ValueError(f"speed factor must be within [0.1, 10], got {self.speed}")
        if not 0 <= self.crf <= 51:
            raise ValueError(f"crf must be within [0, 51] (H.264), got {self.crf}")


def export_dataset(episodes: list[str | Path], out: str | Path, format: Format = "lerobot", *,
                   config: ExportConfig = ExportConfig(), overwrite: bool = False,
                   progress: Callable[[int, int], None] | None = None) -> dict:
    """Exports `episodes` (folders with poses.json) to `out` as `format`; returns the manifest.

    Every episode is checked before anything is written (ValueError naming the folder);
    an `out` that holds files is refused unless `overwrite` (FileExistsError).
    `progress(done, total)` counts output frames encoded.
    """
    if format not in WRITERS:
        raise ValueError(f"unknown export format {format!r}; choose one of {', '.join(FORMATS)}")
    out = Path(out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())) and not overwrite:
        raise FileExistsError(f"{out} exists and is not empty; choose another folder or pass --overwrite")
    sources = load_sources(list(episodes), config.speed)
    total, done = sum(s.frames for s in sources), 0

    def tick() -> None:
        nonlocal done
        done += 1
        if progress is not None:
            progress(done, total)

    with staged_dir(out, overwrite=overwrite) as stage:
        WRITERS[format](stage, sources, config.speed, config.crf, tick)
        manifest = _manifest(stage, sources, format, config)
        write_json(stage / "manifest.json", manifest)
    return manifest


def _manifest(root: Path, sources: list[SourceEpisode], format: str, config: ExportConfig) -> dict:
    files = sorted(p for p in root.rglob("*") if p.is_file())
    return {
        "format": format,
        "software": {"name": "surgvil-label", "version": surgvil_label.__version__},
        "config": asdict(config),
        "total_episodes": len(sources),
        "total_frames": sum(s.frames for s in sources),
        "episodes": [
            {"episode_index": i, "source": str(s.folder.resolve()), "task": s.task, "instrument": s.instrument,
             "frames": s.frames, "source_frames": s.end - s.start, "video": str(s.video), "start": s.start,
             "end": s.end, "needle": s.needle is not None}
            for i, s in enumerate(sources)
        ],
        "files": {str(p.relative_to(root)): {"bytes": p.stat().st_size, "sha256": _sha256(p)} for p in files},
    }


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()
