"""The instances stage's files in an episode folder (DESIGN.md, "Stage contracts").

`instances/000000.png` (8-bit track ids, 0 = no instrument), `masks_all/` (the masks as
segmented), `masks/` rewritten so that only the target instrument is tool (1); the others
become `OTHER_INSTRUMENT` (3), pixels the fit ignores, as they may hide it. `instances.json`
records the choice, shot by shot: the given target picks the instrument of the first shot;
after a scene cut the instruments are new ones, and the target is the one the new shot
shows longest. It also lists the frames where the target touches another instrument
(`target_touching_frames`): there the split between them is the tracker's guess, and a
reviewer should check it.
"""

from __future__ import annotations

import shutil
from collections.abc import Callable, Sequence
from dataclasses import asdict
from pathlib import Path

import cv2
import numpy as np

from surgvil_label.files import staged_dir, write_json
from surgvil_label.labels import OTHER_INSTRUMENT, TOOL, TOOL_VALUES, copy_segmenter_note
from surgvil_label.segment.instances import (InstanceConfig, Target, choose_target, touching_tracks, track_instances,
                                             track_opening_backwards)

MARKER = ".instances.json"  # inside a rewritten masks/: its originals are in masks_all/
CONTESTED_MARGIN = 0.03  # of the image width: about half a shaft at working distance


def segmented_masks(folder: str | Path) -> Path:
    """The episode's masks with every instrument: masks_all/ once the instances stage rewrote masks/."""
    folder = Path(folder)
    rewritten = (folder / "masks" / MARKER).exists() and (folder / "masks_all").is_dir()
    return folder / ("masks_all" if rewritten else "masks")


def write_instances(folder: str | Path, target: Target = "auto", config: InstanceConfig = InstanceConfig(),
                    progress: Callable[[int, int], None] | None = None, cuts: Sequence[int] = ()) -> dict:
    """Tracks the instruments of an episode folder's masks and keeps only each shot's target as tool.

    Writes `instances/` (ids per frame), `masks_all/` (the masks as segmented, once),
    `masks/` (tool = the target only; needle kept) and `instances.json`, each folder
    staged and renamed into place. Run again (another target), it starts from
    `masks_all/`; after a new segmentation (masks/ without the marker) from `masks/`.
    `cuts`: frames (from the episode's start) where a new shot begins.
    """
    folder = Path(folder)
    source = segmented_masks(folder)
    files = _mask_files(source)
    bounds = sorted({0, len(files), *(c for c in cuts if 0 < c < len(files))})
    with staged_dir(folder / "instances", overwrite=True) as stage:
        tools = (_tool(_read(f)) for f in files)
        next_id = 1
        for i, ids in enumerate(track_instances(tools, config, bounds[1:-1])):
            cv2.imwrite(str(stage / f"{i:06d}.png"), ids)
            next_id = max(next_id, int(ids.max()) + 1)
            if progress:
                progress(i + 1, 2 * len(files))
        for start, end in zip(bounds, bounds[1:]):
            next_id = track_opening_backwards(lambda i: _tool(_read(files[i])), lambda i: _read(stage / files[i].name),
                                              lambda i, ids: cv2.imwrite(str(stage / files[i].name), ids),
                                              start, end, config, next_id)
        seen, touching = _frames_of_tracks(stage, len(files), config)
        shots = _shot_targets(stage, bounds, seen, target, config)
    if source.name == "masks":
        with staged_dir(folder / "masks_all", overwrite=True) as stage:
            for f in files:
                shutil.copyfile(f, stage / f.name)
            copy_segmenter_note(source, stage)
    document = _document(target, shots, seen, _target_touching(shots, touching), len(files), config)
    _write_target_masks(folder, shots, progress)
    write_json(folder / "instances.json", document)
    return document


def _frames_of_tracks(instances: Path, frames: int,
                      config: InstanceConfig) -> tuple[dict[int, list[int]], dict[int, set[int]]]:
    """Track id -> the frames it is seen in, and -> those where it touches another track (`touching_tracks`)."""
    seen: dict[int, list[int]] = {}
    touching: dict[int, set[int]] = {}
    for i in range(frames):
        ids = _read(instances / f"{i:06d}.png")
        for k in np.unique(ids[ids > 0]):
            seen.setdefault(int(k), []).append(i)
        for k in touching_tracks(ids, config):
            touching.setdefault(k, set()).add(i)
    return seen, touching


def _shot_targets(instances: Path, bounds: list[int], seen: dict[int, list[int]], target: Target,
                  config: InstanceConfig) -> list[dict]:
    """Per shot {start, end, target, chosen_by}: the given target in the first shot, "auto" after a cut.

    A later shot without any instrument has target None (no frame of it is tool).
    """
    shots = []
    for n, (start, end) in enumerate(zip(bounds, bounds[1:])):
        rule = target if n == 0 else "auto"
        visible = {k: sum(start <= i < end for i in frames) for k, frames in seen.items()}
        visible = {k: v for k, v in visible.items() if v}
        chosen = None
        if n == 0 or visible:
            chosen = choose_target(_read(instances / f"{start:06d}.png"), visible, rule, config.snap_px)
        shots.append({"start": start, "end": end, "target": chosen, "chosen_by": "auto" if rule == "auto" else "point"})
    return shots


def _target_touching(shots: list[dict], touching: dict[int, set[int]]) -> list[int]:
    """The frames where each shot's target touches another track."""
    return [i for shot in shots for i in range(shot["start"], shot["end"]) if i in touching.get(shot["target"], ())]


def _document(target: Target, shots: list[dict], seen: dict[int, list[int]], touching: list[int], frames: int,
              config: InstanceConfig) -> dict:
    return {
        "target": shots[0]["target"], "chosen_by": shots[0]["chosen_by"],
        "point": None if target == "auto" else [int(v) for v in target], "frames": frames,
        "shots": shots,
        "tracks": [{"id": k, "frames_visible": len(v), "first": v[0], "last": v[-1]} for k, v in sorted(seen.items())],
        "target_touching_frames": touching,
        "identity_switches": None,  # known only against ground truth (benchmarks/instances.py)
        "config": asdict(config),
    }


def _write_target_masks(folder: Path, shots: list[dict], progress) -> None:
    files = _mask_files(folder / "masks_all")
    with staged_dir(folder / "masks", overwrite=True) as stage:
        for shot in shots:
            for i in range(shot["start"], shot["end"]):
                labels, ids = _read(files[i]), _read(folder / "instances" / files[i].name)
                cv2.imwrite(str(stage / files[i].name), target_labels(labels, ids, shot["target"]))
                if progress:
                    progress(len(files) + i + 1, 2 * len(files))
        write_json(stage / MARKER, {"targets": [s["target"] for s in shots]})
        copy_segmenter_note(folder / "masks_all", stage)


def target_labels(labels: np.ndarray, ids: np.ndarray, target: int | None, margin: float = CONTESTED_MARGIN) -> np.ndarray:
    """Label mask (H, W) uint8 with only the `target` track as tool; the other instruments and the
    target's pixels within `margin` (of the width) of them are OTHER_INSTRUMENT.

    Where instruments touch, the split between them is the tracker's guess; a pixel of the
    other instrument taken for the target's would pull the fit onto it, one of the target's
    left out only leaves it less to see.
    """
    tool = _tool(labels)
    other = tool & (ids != target)
    contested = other
    if margin > 0 and other.any():
        r = max(1, round(margin * labels.shape[1]))
        contested = cv2.dilate(other.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1,) * 2)) > 0
    out = np.where(tool, np.where(contested, OTHER_INSTRUMENT, TOOL), labels)
    return out.astype(np.uint8)


def _mask_files(masks: Path) -> list[Path]:
    files = sorted(masks.glob("[0-9]*.png"))
    if not files or [f.name for f in files] != [f"{i:06d}.png" for i in range(len(files))]:
        raise ValueError(f"{masks}: expected masks 000000.png, 000001.png, ... (one per frame); "
                         f"found {len(files)} numbered PNGs; run the segment stage first")
    return files


def _read(path: Path) -> np.ndarray:
    labels = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if labels is None:
        raise ValueError(f"{path}: unreadable mask; re-run the segment stage")
    return labels


def _tool(labels: np.ndarray) -> np.ndarray:
    return np.isin(labels, TOOL_VALUES)
