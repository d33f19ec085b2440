"""One episode, stage by stage: what `surgvil-label label` and the workers both run.

An episode is a frame range of one video. Its folder starts with `episode.json` (which
video, which frames, which instrument, the task) and `camera.json`; each stage reads
the folder and adds its own files (DESIGN.md, "Stage contracts"), written atomically,
so any stage can be run again alone and a failed stage leaves the earlier files intact:

    segment -> masks/      camera -> camera_motion.json (motion and cuts)
    instances -> instances/, masks/ of the target alone (with a target)      needle -> needle.json
    fit -> poses.json (depth-calibrated, each shot fitted afresh)      actions -> actions.parquet
    overlay -> overlay.mp4

Scene cuts found by the camera stage split the episode into shots: instruments are
tracked, and poses fitted, shot by shot; the exporter can split the dataset there too.

Mask files count from the episode's first frame: masks/000000.png is frame `start`.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

from surgvil_label.files import staged_dir, write_json
from surgvil_label.instruments import available_instruments
from surgvil_label.video import Camera, probe_video

STAGES = ("segment", "camera", "instances", "needle", "fit", "actions", "overlay")
StageProgress = Callable[[str, int, int], None]  # (stage, done, total)


@dataclass(frozen=True)
class Episode:
    """What `episode.json` records: enough to run any stage from the folder alone."""

    video: str  # absolute path of the source video
    instrument: str
    task: str
    start: int
    end: int  # one past the last frame
    fps: float
    camera_estimated: bool = False  # intrinsics from a default field of view, not given
    target: str | None = None  # with several instruments in view: "X,Y" on the first frame, or "auto"

    @property
    def frames(self) -> int:
        return self.end - self.start


def create_episode(folder: str | Path, video: str | Path, instrument: str, task: str, camera: Camera | None = None,
                   start: int = 0, end: int | None = None, target: str | None = None) -> Episode:
    """Validates the inputs and writes `episode.json` and `camera.json` into `folder`."""
    episode, camera = plan_episode(video, instrument, task, camera, start, end, target)
    write_episode(folder, episode, camera)
    return episode


def write_episode(folder: str | Path, episode: Episode, camera: Camera) -> None:
    write_json(Path(folder) / "camera.json", camera.to_dict())
    write_json(Path(folder) / "episode.json", asdict(episode))


def plan_episode(video: str | Path, instrument: str, task: str, camera: Camera | None = None, start: int = 0,
                 end: int | None = None, target: str | None = None) -> tuple[Episode, Camera]:
    """The episode and camera the inputs describe, or a ValueError saying what is wrong with them.

    Without a camera the intrinsics are estimated from a 60 degree horizontal field of
    view and the episode says so.
    """
    video = Path(video).resolve()
    if instrument not in available_instruments():
        raise ValueError(f"unknown instrument {instrument!r}; available: {', '.join(available_instruments())}")
    if not task.strip():
        raise ValueError("the task is empty; describe it, e.g. 'pick up the needle'")
    info = probe_video(video)
    end = info.frames if end is None else end
    if not 0 <= start < end <= info.frames:
        raise ValueError(f"{video}: frame range [{start}, {end}) is outside the video's {info.frames} frames")
    estimated = camera is None
    camera = Camera.from_fov(info.width, info.height) if estimated else camera
    if (camera.width, camera.height) != (info.width, info.height):
        raise ValueError(f"the camera is {camera.width}x{camera.height} but {video} is {info.width}x{info.height}; "
                         "give the intrinsics of the camera that recorded it")
    if target is not None:
        from surgvil_label.segment.instances import parse_target

        parse_target(target)  # refused here, before anything is written
    return Episode(str(video), instrument, task.strip(), start, end, info.fps, estimated, target), camera


def load_episode(folder: str | Path) -> Episode:
    path = Path(folder) / "episode.json"
    try:
        return Episode(**json.loads(path.read_text()))
    except (OSError, ValueError, TypeError) as e:
        raise ValueError(f"{path}: not an episode folder ({e}); create it with `surgvil-label label`") from None


def import_masks(folder: str | Path, masks: str | Path) -> None:
    """Copies a mask folder made for this episode's frames (000000.png = its first frame), and its
    note where `segment` made them."""
    from surgvil_label.labels import copy_segmenter_note
    from surgvil_label.pose.episode import mask_files

    folder, episode = Path(folder), load_episode(folder)
    camera = Camera.load(folder / "camera.json")
    files = mask_files(masks, 0, episode.frames, (camera.width, camera.height))
    with staged_dir(folder / "masks", overwrite=True) as stage:
        for f in files:
            shutil.copyfile(f, stage / f.name)
        copy_segmenter_note(masks, stage)


def run_segment(folder: str | Path, progress: StageProgress | None = None, device: str = "cpu",
                checkpoint: str | Path | None = None) -> None:
    from surgvil_label.segment.infer import segment_video

    folder, episode = Path(folder), load_episode(folder)
    segment_video(episode.video, folder / "masks", episode.start, episode.end, checkpoint=checkpoint, device=device,
                  progress=_stage(progress, "segment"), overwrite=True)


def run_instances(folder: str | Path, progress: StageProgress | None = None) -> dict | None:
    """With a target: instances/ and instances.json, and masks/ holding the target alone (originals in masks_all/).

    The other instruments are then unexplained pixels for the fit, as occluders are.
    Without a target nothing changes: every tool pixel is the instrument.
    """
    from surgvil_label.segment.instance_folder import write_instances
    from surgvil_label.segment.instances import parse_target

    folder, episode = Path(folder), load_episode(folder)
    if episode.target is None:
        return None
    return write_instances(folder, parse_target(episode.target), progress=_stage(progress, "instances"),
                           cuts=_cuts(folder))


def run_camera_motion(folder: str | Path, progress: StageProgress | None = None) -> dict:
    """camera_motion.json: per frame whether the endoscope moved, and the cuts (tool pixels excluded)."""
    from surgvil_label.segment.instance_folder import segmented_masks
    from surgvil_label.video.motion import write_camera_motion

    # Every instrument's pixels are excluded, not just the target's.
    path = write_camera_motion(folder, progress=_stage(progress, "camera"), masks=segmented_masks(folder))
    return json.loads(path.read_text())


def run_needle(folder: str | Path, progress: StageProgress | None = None) -> dict:
    """needle.json from the first frame's needle mask; returns its document."""
    from surgvil_label.segment.needle import write_needle_json

    folder = Path(folder)
    first = folder / "masks" / "000000.png"
    if not first.exists():
        raise ValueError(f"{first}: missing; run the segment stage first")
    write_needle_json(first, folder / "needle.json")
    if progress:
        progress("needle", 1, 1)
    return json.loads((folder / "needle.json").read_text())


def run_fit(folder: str | Path, progress: StageProgress | None = None, device: str = "cpu",
            calibrate_depth: bool = True) -> dict:
    """poses.json for the episode's frames; returns its document."""
    from surgvil_label.pose.config import FitConfig
    from surgvil_label.pose.episode import fit_video, load_camera, write_poses

    folder, episode = Path(folder), load_episode(folder)
    document = fit_video(episode.video, episode.instrument, load_camera(folder / "camera.json"), folder / "masks",
                         start=episode.start, end=episode.end, config=FitConfig(device=device),
                         calibrate_depth=calibrate_depth, progress=_stage(progress, "fit"), cuts=_cuts(folder))
    write_poses(folder / "poses.json", document)
    return document


def _cuts(folder: Path) -> list[int]:
    """The scene cuts camera_motion.json found (frames from the episode's start); none before that stage ran."""
    motion = folder / "camera_motion.json"
    return json.loads(motion.read_text())["cuts"] if motion.exists() else []


def run_actions(folder: str | Path, progress: StageProgress | None = None) -> Path:
    """actions.parquet: per-frame state, relative action, timestamp and confidence, resampled by 1.2."""
    from surgvil_label.actions import write_actions

    path = write_actions(folder)
    if progress:
        progress("actions", 1, 1)
    return path


def run_overlay(folder: str | Path, progress: StageProgress | None = None, device: str = "cpu") -> None:
    """overlay.mp4: the fitted model's outline over the episode's frames."""
    from surgvil_label.render.overlay import write_overlay

    folder, episode = Path(folder), load_episode(folder)
    poses = json.loads((folder / "poses.json").read_text())
    write_overlay(episode.video, episode.start, episode.end, poses, folder / "overlay.mp4", device=device,
                  progress=_stage(progress, "overlay"))


def quality_summary(folder: str | Path) -> dict:
    """What a reviewer sorts and filters by, from poses.json and needle.json."""
    folder = Path(folder)
    poses = json.loads((folder / "poses.json").read_text())
    frames = poses["frames"]
    confidences = sorted(f["confidence"] for f in frames)
    dice = [f["quality"]["dice"] for f in frames if f["quality"].get("dice") is not None]
    needle, motion = folder / "needle.json", folder / "camera_motion.json"
    motion = json.loads(motion.read_text()) if motion.exists() else None
    instances = folder / "instances.json"
    instances = json.loads(instances.read_text()) if instances.exists() else None
    return {
        "frames": len(frames),
        "mean_confidence": round(sum(confidences) / max(len(frames), 1), 4),
        "min_confidence": confidences[0] if confidences else None,
        "mean_dice": round(sum(dice) / len(dice), 4) if dice else None,
        "low_confidence_frames": len(poses["low_confidence_frames"]),
        "flagged_frames": sum(1 for f in frames if f["flags"]),
        "needle_seen": needle.exists() and json.loads(needle.read_text()).get("needle") is not None,
        "fit_frames_per_second": poses["fit"]["frames_per_second"],
        "camera_moved_frames": None if motion is None else len(motion["moved_frames"]),
        "cuts": None if motion is None else motion["cuts"],
        "instruments": None if instances is None else len(instances["tracks"]),
        "target": None if instances is None else instances["target"],
        # Runs [first, last] of frames whose split from another instrument is the tracker's guess
        # (None where the instances stage did not run, or ran before it listed them).
        "target_touching": _runs(instances["target_touching_frames"])
        if instances and "target_touching_frames" in instances else None,
    }


def _runs(frames: list[int]) -> list[list[int]]:
    """Sorted frame indices as runs [first, last] of consecutive frames."""
    runs: list[list[int]] = []
    for i in frames:
        if runs and i == runs[-1][1] + 1:
            runs[-1][1] = i
        else:
            runs.append([i, i])
    return runs


def label(folder: str | Path, video: str | Path, instrument: str, task: str, camera: Camera | None = None,
          start: int = 0, end: int | None = None, masks: str | Path | None = None,
          progress: StageProgress | None = None, device: str = "cpu", calibrate_depth: bool = True,
          target: str | None = None) -> dict:
    """Every stage in order; segmentation is skipped when masks are given. Returns poses.json.

    Inputs, given masks included, are checked before the folder is written to.
    """
    episode, camera = plan_episode(video, instrument, task, camera, start, end, target)
    if masks is not None:
        from surgvil_label.pose.episode import mask_files

        mask_files(masks, 0, episode.frames, (camera.width, camera.height))
    write_episode(folder, episode, camera)
    if masks is None:
        run_segment(folder, progress, device)
    else:
        import_masks(folder, masks)
    run_camera_motion(folder, progress)
    run_instances(folder, progress)
    run_needle(folder, progress)
    poses = run_fit(folder, progress, device, calibrate_depth)
    run_actions(folder, progress)
    run_overlay(folder, progress, device)
    return poses


def _stage(progress: StageProgress | None, name: str):
    return None if progress is None else (lambda done, total: progress(name, done, total))


__all__ = ["STAGES", "Episode", "create_episode", "import_masks", "label", "load_episode", "plan_episode", "quality_summary", "run_actions", "run_camera_motion", "run_fit", "run_instances",
           "run_needle", "run_overlay", "run_segment", "write_episode"]
