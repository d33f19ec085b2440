"""Synthetic surgical episodes with exact ground truth.

An episode folder holds `video.mp4` (H.264), `camera.json`, `masks/NNNNNN.png`
(0 background, 1 tool, any instrument, 2 needle and its thread), `instances/NNNNNN.png`
(0 none, k where tool k, 1-based, is the front surface) and `gt.json` in the `poses.json`
schema of DESIGN.md plus every tool, the camera's rotations and the needle's first-frame
centre and tangent (synth/ground_truth.py). Every random choice comes from the seed, so
a seed gives the same files; the default single tool with a still camera gives the
video and masks of earlier versions.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

import surgvil_label
from surgvil_label.files import staged_dir, write_json
from surgvil_label.instruments import available_instruments, load_instrument
from surgvil_label.synth import effects as fx
from surgvil_label.synth.camera_path import MOTIONS, CameraPath, background_padding, sample_camera_path, view_background
from surgvil_label.synth.ground_truth import ground_truth
from surgvil_label.synth.needle import sample_needle
from surgvil_label.synth.occluder import sample_border_occluder
from surgvil_label.synth.scene import sample_instrument_look
from surgvil_label.synth.tissue import render_tissue, sample_tissue_style
from surgvil_label.synth.tools import MAX_TOOLS, ToolScenes, concatenate, sample_extra_instruments, \
    sample_tool_trajectories
from surgvil_label.synth.trajectory import Trajectory, TrajectoryConfig
from surgvil_label.video import Camera, open_video_writer

Progress = Callable[[int, int], None]
# New streams go at the end: a stream's draws depend only on its position.
STREAMS = ("trajectory", "tissue", "effects", "look", "needle", "occluder", "noise", "shadow", "tools", "camera", "cut")


@dataclass(frozen=True)
class SynthConfig:
    """One synthetic episode. Sizes in pixels, time in frames and frames per second."""

    instrument: str = "lnd"
    frames: int = 90
    seed: int = 0
    width: int = 960
    height: int = 540
    fps: float = 30.0
    needle: bool = False
    border_occlusion: bool | None = None  # None: a random 40% of episodes
    horizontal_fov_deg: float = 60.0
    trajectory: TrajectoryConfig = field(default_factory=TrajectoryConfig)
    tools: int = 1  # instruments in view; the first is `instrument`, the others lnd or mcs at random
    camera_motion: str = "none"  # none | pan | shake (camera rotations, synth/camera_path.py)
    cut_at: int | None = None  # frame where a new shot starts: new background and tool placement

    def __post_init__(self):
        if self.instrument not in available_instruments():
            raise ValueError(f"unknown instrument {self.instrument!r}; available: {', '.join(available_instruments())}")
        if self.frames < 1:
            raise ValueError(f"frames must be >= 1, got {self.frames}")
        if self.width < 64 or self.height < 64 or self.width % 2 or self.height % 2:
            raise ValueError(f"size must be even and at least 64x64, got {self.width}x{self.height}")
        if not 1 <= self.fps <= 240:
            raise ValueError(f"fps must be in [1, 240], got {self.fps}")
        if not 1 <= self.tools <= MAX_TOOLS:
            raise ValueError(f"tools must be 1 to {MAX_TOOLS}, got {self.tools}")
        if self.camera_motion not in MOTIONS:
            raise ValueError(f"camera motion must be one of {', '.join(MOTIONS)}, got {self.camera_motion!r}")
        if self.cut_at is not None and not 1 <= self.cut_at < self.frames:
            raise ValueError(f"cut_at must be a frame in [1, {self.frames - 1}], got {self.cut_at}")


@dataclass(frozen=True)
class SynthResult:
    path: Path
    frames: int
    seconds: float


def synthesize_episode(out_dir: str | Path, config: SynthConfig, progress: Progress | None = None,
                       overwrite: bool = False) -> SynthResult:
    """Writes one episode into `out_dir`; the folder appears only when it is complete."""
    started = time.perf_counter()
    rngs = dict(zip(STREAMS, (np.random.default_rng(s) for s in np.random.SeedSequence(config.seed).spawn(len(STREAMS)))))
    camera = Camera.from_fov(config.width, config.height, config.horizontal_fov_deg)
    names = [config.instrument, *sample_extra_instruments(config.tools - 1, rngs["tools"])]
    instruments = [load_instrument(name) for name in names]
    trajectories = _trajectories(instruments, camera, config, rngs)
    looks = [sample_instrument_look(rngs["look"])] + [sample_instrument_look(rngs["tools"]) for _ in names[1:]]
    path = sample_camera_path(config.camera_motion, config.frames, config.fps, rngs["camera"], config.cut_at)
    needle = sample_needle(camera, rngs["needle"]) if config.needle else None
    with staged_dir(out_dir, overwrite) as stage:
        camera.save(stage / "camera.json")
        (stage / "masks").mkdir()
        (stage / "instances").mkdir()
        with ToolScenes(instruments, camera, looks, needle) as scenes, \
                open_video_writer(stage / "video.mp4", camera.width, camera.height, config.fps) as video:
            frames = _FrameMaker(camera, trajectories, path, scenes, config, rngs)
            for i in range(config.frames):
                rgb, labels, instances = frames.make(i)
                video.write(rgb)
                cv2.imwrite(str(stage / "masks" / f"{i:06d}.png"), labels)
                cv2.imwrite(str(stage / "instances" / f"{i:06d}.png"), instances)
                if progress:
                    progress(i + 1, config.frames)
        write_json(stage / "gt.json", ground_truth(instruments, camera, trajectories, path, needle, config,
                                                   frames.occluded))
    return SynthResult(Path(out_dir), config.frames, time.perf_counter() - started)


def _trajectories(instruments, camera: Camera, config: SynthConfig, rngs) -> list[Trajectory]:
    """World-frame trajectories of every tool; after a cut, fresh ones for the new shot."""
    args = (camera, config.frames, config.fps)
    trajectories = sample_tool_trajectories(instruments, *args, rngs["trajectory"], rngs["tools"], config.trajectory)
    if config.cut_at is None:
        return trajectories
    rest = config.frames - config.cut_at
    after = sample_tool_trajectories(instruments, camera, rest, config.fps, rngs["cut"], rngs["cut"], config.trajectory)
    return [concatenate(a, b, config.cut_at) for a, b in zip(trajectories, after)]


class _FrameMaker:
    """Composites the rendered instruments over the episode's tissue, frame by frame."""

    def __init__(self, camera: Camera, trajectories: list[Trajectory], path: CameraPath, scenes: ToolScenes,
                 config: SynthConfig, rngs):
        self.camera, self.trajectories, self.path, self.scenes, self.fps = camera, trajectories, path, scenes, config.fps
        self.cut_at = config.cut_at
        # A turning camera sees beyond the first frame's borders: render that much more tissue.
        self.padding = background_padding(camera, path)
        size = (camera.width + 2 * self.padding, camera.height + 2 * self.padding)
        self.tissues = [render_tissue(*size, sample_tissue_style(rngs["tissue"]), rngs["tissue"])]
        if config.cut_at is not None:
            self.tissues.append(render_tissue(*size, sample_tissue_style(rngs["cut"]), rngs["cut"]))
        self.effects = fx.sample_camera_effects(rngs["effects"])
        self.light = fx.light_field(camera.width, camera.height, self.effects)
        self.smoke = fx.Smoke(camera.width, camera.height, self.effects, rngs["effects"])
        occluded = config.border_occlusion
        if occluded is None:
            occluded = bool(rngs["occluder"].random() < 0.4)
        self.occluded = occluded
        self.occluder = None
        if occluded:  # on the border the shaft comes from, where tissue flaps hide it
            side, centre = _shaft_exit(trajectories[0], camera)
            self.occluder = sample_border_occluder(self._background(0)[0], side, centre, rngs["occluder"])
        shadow = rngs["shadow"]
        angle = shadow.uniform(0, 2 * math.pi)
        length = shadow.uniform(3, 10) * camera.width / 960
        self.shadow_offset = (round(length * math.cos(angle)), round(length * math.sin(angle)))
        self.shadow_strength, self.shadow_blur = shadow.uniform(0.25, 0.5), shadow.uniform(4, 10)
        self.noise = rngs["noise"]
        self.wrist_px = [self._wrists_px(trajectory) for trajectory in trajectories]

    def make(self, i: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The frame's RGB uint8 (H, W, 3), labels uint8 (H, W) and instances uint8 (H, W)."""
        t = i / self.fps
        if not self.path.still:
            self.scenes.rotate_camera(self.path.R_camera_world[i])
        frame = self.scenes.render([(tr.T_camera_shaft[i], tr.joints[i]) for tr in self.trajectories])
        labels, instances = frame.labels, frame.instances
        alpha = (labels > 0).astype(np.float32)
        # The tissue and effects work in linear-ish units (display value squared).
        tool = np.square(frame.rgb.astype(np.float32) / 255.0)
        tissue, specular = self._background(i)
        background = tissue + specular[:, :, None] * np.asarray(self.effects.light_rgb, np.float32)
        img = fx.add_shadow(background, alpha, self.shadow_offset, self.shadow_strength, self.shadow_blur)
        # Each instrument blurs along its own image motion; the visible parts are disjoint.
        for k in range(len(self.trajectories)):
            layer = alpha if len(self.trajectories) == 1 else (frame.owner == k).astype(np.float32)
            blurred, blurred_alpha = fx.motion_blur(tool, layer, self._velocity(k, i), self.effects.exposure)
            img = fx.composite(img, blurred, blurred_alpha)
        if self.occluder is not None:
            self.occluder.apply(img, labels)
            instances[labels == 0] = 0
        smoke_alpha, smoke_rgb = self.smoke.frame(t)
        return fx.finish(img, self.light, smoke_alpha, smoke_rgb, self.effects, self.noise), labels, instances

    def _background(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """Tissue rgb (H, W, 3) and specular (H, W) as the camera sees them at frame i."""
        shot = int(self.cut_at is not None and i >= self.cut_at)
        rgb, specular = self.tissues[shot].frame(i / self.fps)
        if not self.padding:
            return rgb, specular
        R = self.path.R_camera_world[i]
        return (view_background(rgb, self.camera, R, self.padding),
                view_background(specular, self.camera, R, self.padding))

    def _wrists_px(self, trajectory: Trajectory) -> np.ndarray:
        """(N, 2) image position of the wrist in the (turning) camera, px."""
        wrists = trajectory.T_camera_shaft[:, :3, 3]
        if not self.path.still:
            wrists = np.einsum("nij,nj->ni", self.path.R_camera_world, wrists)
        return self.camera.project(wrists)

    def _velocity(self, k: int, i: int) -> tuple[float, float]:
        """Image velocity of tool k's wrist, px per frame (central difference within the shot)."""
        first, end = 0, len(self.wrist_px[k])
        if self.cut_at is not None:
            first, end = (self.cut_at, end) if i >= self.cut_at else (0, self.cut_at)
        a, b = self.wrist_px[k][max(i - 1, first)], self.wrist_px[k][min(i + 1, end - 1)]
        steps = min(i + 1, end - 1) - max(i - 1, first)
        return tuple(((b - a) / steps).tolist()) if steps else (0.0, 0.0)


def _shaft_exit(trajectory: Trajectory, camera: Camera) -> tuple[str, float]:
    """Where the first frame's shaft axis leaves the image: the border and the fraction along it."""
    wrist, port = trajectory.T_camera_shaft[0, :3, 3], trajectory.port_camera
    points = wrist + np.linspace(0.0, 1.0, 2000)[:, None] * (port - wrist)
    u, v = camera.project(points[points[:, 2] > 0.005]).T
    outside = (u < 0) | (u >= camera.width) | (v < 0) | (v >= camera.height)
    k = int(np.argmax(outside)) if outside.any() else len(u) - 1
    x, y = u[k] / camera.width, v[k] / camera.height
    distances = {"left": x, "right": 1 - x, "top": y, "bottom": 1 - y}
    side = min(distances, key=distances.get)
    return side, float(np.clip(x if side in ("top", "bottom") else y, 0.0, 1.0))
