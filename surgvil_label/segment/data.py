"""Training frames: synthetic episodes cached at the working resolution, and user masks.

Seed ranges keep the splits apart: training draws from `TRAIN_SEEDS`, validation from
`VAL_SEEDS`, and `BENCHMARK_SEEDS` are never trained on (benchmarks/segmentation.py).
Each synthetic episode is cached as `<cache>/w<W>-f<F>/<seed>.npz`, so a re-run (or a
resumed one) renders nothing it already has.
"""

from __future__ import annotations

import tempfile
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from surgvil_label.files import atomic_path

TRAIN_SEEDS = range(100_000, 200_000)
VAL_SEEDS = range(200_000, 201_000)
BENCHMARK_SEEDS = range(800_000, 900_000)
# Frames rendered larger than the working size and shrunk like a real video's frames
# are, so the network sees both native and downscaled blur, noise and edges.
RENDER_SCALES = (1.0, 1.0, 1.5, 2.0, 3.0)
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
Progress = Callable[[int, int], None]


@dataclass(frozen=True)
class FrameSet:
    """Images (N, H, W, 3) uint8 RGB and labels (N, H, W) uint8 in {0, 1, 2}, one working size."""

    images: np.ndarray
    labels: np.ndarray

    def __len__(self) -> int:
        return len(self.images)

    @staticmethod
    def concat(sets: Sequence[FrameSet]) -> FrameSet:
        return FrameSet(np.concatenate([s.images for s in sets]), np.concatenate([s.labels for s in sets]))


def work_size(width: int, height: int, work_width: int) -> tuple[int, int]:
    """(width, height) that a frame of this size is resized to: `work_width` wide, aspect kept, even."""
    return work_width, max(2, round(height * work_width / width / 2) * 2)


def to_working(image: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """An RGB frame resized to `size` (width, height) the way inference resizes it."""
    if image.shape[1::-1] == tuple(size):
        return image
    return cv2.resize(image, size, interpolation=cv2.INTER_AREA)


def labels_to_working(labels: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Labels resized to `size` (width, height) by nearest neighbour (no blended classes)."""
    if labels.shape[::-1] == tuple(size):
        return labels
    return cv2.resize(labels, size, interpolation=cv2.INTER_NEAREST)


def episode_config(seed: int, frames: int, work_width: int):
    """The synthetic episode a seed stands for: instrument, needle, render size and field of view."""
    from surgvil_label.synth import SynthConfig

    rng = np.random.default_rng([seed, 7])
    width, height = work_size(16, 9, round(work_width * rng.choice(RENDER_SCALES) / 2) * 2)
    return SynthConfig(
        instrument=str(rng.choice(["lnd", "mcs"])), frames=frames, seed=seed, width=width, height=height, needle=bool(rng.random() < 0.5), border_occlusion=None,
        horizontal_fov_deg=float(rng.uniform(50, 75)),
    )


def read_episode(folder: str | Path, size: tuple[int, int] | None = None) -> FrameSet:
    """A synthetic episode's decoded video frames and mask labels, optionally resized to `size`."""
    from surgvil_label.video import read_frames

    folder = Path(folder)
    images = list(read_frames(folder / "video.mp4"))
    labels = [cv2.imread(str(p), cv2.IMREAD_GRAYSCALE) for p in sorted((folder / "masks").glob("*.png"))]
    if size is not None:
        images = [to_working(im, size) for im in images]
        labels = [labels_to_working(lb, size) for lb in labels]
    return FrameSet(np.stack(images), np.stack(labels))


def _cache_episode(path: Path, seed: int, frames: int, work_width: int) -> Path:
    """Renders one episode into the cache (a worker process's job)."""
    from surgvil_label.synth import synthesize_episode

    config = episode_config(seed, frames, work_width)
    with tempfile.TemporaryDirectory() as tmp:
        synthesize_episode(Path(tmp) / "ep", config)
        frame_set = read_episode(Path(tmp) / "ep", work_size(16, 9, work_width))
    with atomic_path(path) as out, open(out, "wb") as f:
        np.savez_compressed(f, images=frame_set.images, labels=frame_set.labels)
    return path


def synthetic_frames(cache: str | Path, seeds: Sequence[int], frames: int, work_width: int, workers: int = 2,
                     progress: Progress | None = None) -> FrameSet:
    """The frames of synthetic episodes `seeds`, rendering those the cache lacks first."""
    folder = Path(cache) / f"w{work_width}-f{frames}"
    folder.mkdir(parents=True, exist_ok=True)
    paths = [folder / f"{seed}.npz" for seed in seeds]
    missing = [(p, s) for p, s in zip(paths, seeds) if not p.exists()]
    done = len(paths) - len(missing)
    if missing:
        import multiprocessing

        # spawn, not fork: each worker opens its own OpenGL context for MuJoCo.
        with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as pool:
            for _ in pool.map(_cache_episode, *zip(*missing), [frames] * len(missing), [work_width] * len(missing)):
                done += 1
                if progress:
                    progress(done, len(paths))
    sets = []
    for p in paths:
        with np.load(p) as z:
            sets.append(FrameSet(z["images"], z["labels"]))
    return FrameSet.concat(sets)


def user_frames(folder: str | Path, work_width: int) -> FrameSet:
    """Frames `folder/frames/NAME.(png|jpg)` with masks `folder/masks/NAME.png` at the working width.

    Masks hold 0 background, 1 tool, 2 needle; 255 is read as tool (binary tool masks).
    """
    folder = Path(folder)
    images_dir, masks_dir = folder / "frames", folder / "masks"
    frames = sorted(p for p in images_dir.glob("*") if p.suffix.lower() in IMAGE_SUFFIXES) if images_dir.is_dir() else []
    if not frames:
        raise ValueError(f"{images_dir}: no .png/.jpg frames; put frames in {images_dir} and masks in {masks_dir}")
    images, labels = [], []
    for frame in frames:
        image, mask = _read_pair(frame, masks_dir / f"{frame.stem}.png")
        size = work_size(image.shape[1], image.shape[0], work_width)
        images.append(to_working(image, size))
        labels.append(labels_to_working(mask, size))
    if len({im.shape for im in images}) > 1:
        raise ValueError(f"{images_dir}: frames differ in aspect ratio; use frames of one video size")
    return FrameSet(np.stack(images), np.stack(labels))


def _read_pair(frame: Path, mask_path: Path) -> tuple[np.ndarray, np.ndarray]:
    """One user frame (RGB) and its mask as labels {0, 1, 2}, checked against each other."""
    image = cv2.imread(str(frame), cv2.IMREAD_COLOR)
    if image is None:
        raise ValueError(f"{frame}: not a readable image; use PNG or JPEG")
    mask = cv2.imread(str(mask_path), cv2.IMREAD_UNCHANGED)
    if mask is None:
        raise ValueError(f"{mask_path}: missing or unreadable; every frame needs a same-named PNG mask")
    if mask.ndim != 2 or mask.dtype != np.uint8:
        raise ValueError(f"{mask_path}: mask must be 8-bit single-channel PNG, got shape {mask.shape} {mask.dtype}")
    if mask.shape != image.shape[:2]:
        raise ValueError(f"{mask_path}: mask is {mask.shape[1]}x{mask.shape[0]} but its frame is "
                         f"{image.shape[1]}x{image.shape[0]}; masks must match their frames")
    bad = np.setdiff1d(np.unique(mask), [0, 1, 2, 255])
    if bad.size:
        raise ValueError(f"{mask_path}: label values {bad.tolist()} not allowed; use 0 background, 1 (or 255) tool, 2 needle")
    mask = np.where(mask == 255, 1, mask).astype(np.uint8)
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB), mask
