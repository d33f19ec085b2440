"""`export_dataset`: labelled episode folders -> one dataset folder a stock loader reads.

Built in a staging folder beside `out` and renamed onto it only when complete, so a
failed or interrupted export leaves nothing half-written (a Celery task can retry it).
The dataset's `manifest.json` lists its episodes, frame counts, the sha256 of every other
file, the software version and the config: enough to check a copy and rebuild it.

Camera motion (`ExportConfig.camera_motion`): actions are relative motions in the camera
frame, so one that spans an endoscope turn or a cut is wrong. `split` (the default) cuts
such episodes into their still stretches (stretches.py), `drop` leaves them out, `keep`
exports them whole. Each dataset episode's manifest entry names its source folder, the
video frames [start, end) it covers and which part of the source it is.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Literal, get_args

import surgvil_label
from surgvil_label.actions import DEFAULT_SPEED
from surgvil_label.export import CAMERA_MOTION, FORMATS
from surgvil_label.export.gr00t import write_gr00t
from surgvil_label.export.lerobot import write_lerobot
from surgvil_label.export.sources import SourceEpisode, load_sources, source_part
from surgvil_label.export.stretches import still_stretches
from surgvil_label.files import staged_dir, write_json

Format = Literal["lerobot", "gr00t"]
CameraMotion = Literal["split", "drop", "keep"]
WRITERS = {"lerobot": write_lerobot, "gr00t": write_gr00t}
assert tuple(WRITERS) == FORMATS and get_args(CameraMotion) == CAMERA_MOTION


@dataclass(frozen=True)
class ExportConfig:
    """How episodes become the dataset.

    speed: the paper's resampling factor (1.0 keeps the video's timing); crf: H.264
    quality (lower = better); camera_motion: what to do with episodes whose endoscope
    moved or that hold a cut (module docstring); min_frames: the shortest still stretch
    `split` exports, in source video frames (an episode with no motion goes whole).
    """

    speed: float = DEFAULT_SPEED
    crf: int = 20
    camera_motion: CameraMotion = "split"
    min_frames: int = 10

    def __post_init__(self):
        if not 0.1 <= self.speed <= 10:
            raise ValueError(f"speed factor must be within [0.1, 10], got {self.speed}")
        if not 0 <= self.crf <= 51:
            raise ValueError(f"crf must be within [0, 51] (H.264), got {self.crf}")
        if self.camera_motion not in CAMERA_MOTION:
            raise ValueError(f"camera motion mode must be one of {', '.join(CAMERA_MOTION)}, "
                             f"got {self.camera_motion!r}")
        if not isinstance(self.min_frames, int) or self.min_frames < 2:
            raise ValueError(f"min_frames must be a whole number of source frames, at least 2 (one action needs "
                             f"two), got {self.min_frames!r}")


def export_dataset(episodes: list[str | Path], out: str | Path, format: Format = "lerobot", *,
                   config: ExportConfig = ExportConfig(), overwrite: bool = False,
                   progress: Callable[[int, int], None] | None = None) -> dict:
    """Exports `episodes` (folders with poses.json) to `out` as `format`; returns the manifest.

    Every episode is checked before anything is written (ValueError naming the folder), and
    so is the choice `config.camera_motion` makes (ValueError if it leaves nothing); an
    `out` that holds files is refused unless `overwrite` (FileExistsError).
    `progress(done, total)` counts output frames encoded.
    """
    if format not in WRITERS:
        raise ValueError(f"unknown export format {format!r}; choose one of {', '.join(FORMATS)}")
    out = Path(out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())) and not overwrite:
        raise FileExistsError(f"{out} exists and is not empty; choose another folder or pass --overwrite")
    sources = select_sources(load_sources(list(episodes), config.speed), config)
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


def select_sources(sources: list[SourceEpisode], config: ExportConfig) -> list[SourceEpisode]:
    """The dataset's episodes under `config.camera_motion`, in order; a ValueError if none is left."""
    if config.camera_motion == "keep":
        return sources
    if config.camera_motion == "drop":
        kept = [s for s in sources if not s.corrupted]
        why = "every episode has camera motion or a cut"
        fix = "--camera-motion split exports their still stretches, keep exports them whole"
    else:
        kept = [part for s in sources for part in split_source(s, config.speed, config.min_frames)]
        why = f"no episode has a still stretch of {config.min_frames} frames between camera motion and cuts"
        fix = "lower --min-frames, or --camera-motion keep exports them whole"
    if not kept:
        flagged = "; ".join(f"{s.folder}: frames {_frames(s.corrupted)}" for s in sources[:3])
        raise ValueError(f"camera motion mode {config.camera_motion!r} leaves nothing to export: {why} "
                         f"({flagged}); {fix}")
    return kept


def split_source(source: SourceEpisode, speed: float, min_frames: int) -> list[SourceEpisode]:
    """The still stretches of `source` at least `min_frames` long, each its own episode; a still one whole."""
    if not source.corrupted:
        return [source]
    stretches = still_stretches(source.end - source.start, source.corrupted, min_frames)
    return [source_part(source, a, b, speed, k, len(stretches)) for k, (a, b) in enumerate(stretches)]


def _frames(frames: tuple[int, ...]) -> str:
    shown = ", ".join(map(str, frames[:8]))
    return shown + (f" and {len(frames) - 8} more" if len(frames) > 8 else "")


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
             "end": s.end, "part": s.part, "parts": s.parts, "needle": s.needle is not None}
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
