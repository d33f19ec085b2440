"""Synthetic surgical episodes with exact ground truth.

An episode folder holds `video.mp4` (H.264), `camera.json`, `masks/NNNNNN.png`
(0 background, 1 tool, 2 needle and its thread) and `gt.json` in the `poses.json` schema
of DESIGN.md, plus the needle's first-frame centre and tangent when there is one.
Every random choice comes from the seed, so a seed gives the same files.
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
from surgvil_label.synth.needle import sample_needle
from surgvil_label.synth.occluder import sample_border_occluder
from surgvil_label.synth.scene import SceneRenderer, sample_instrument_look
from surgvil_label.synth.tissue import render_tissue, sample_tissue_style
from surgvil_label.synth.trajectory import Trajectory, TrajectoryConfig, sample_trajectory
from surgvil_label.video import Camera, open_video_writer

Progress = Callable[[int, int], None]
STREAMS = ("trajectory", "tissue", "effects", "look", "needle", "occluder", "noise", "shadow")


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

    def __post_init__(self):
        if self.instrument not in available_instruments():
            raise ValueError(f"unknown instrument {self.instrument!r}; available: {', '.join(available_instruments())}")
        if self.frames < 1:
            raise ValueError(f"frames must be >= 1, got {self.frames}")
        if self.width < 64 or self.height < 64 or self.width % 2 or self.height % 2:
            raise ValueError(f"size must be even and at least 64x64, got {self.width}x{self.height}")
        if not 1 <= self.fps <= 240:
            raise ValueError(f"fps must be in [1, 240], got {self.fps}")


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
    instrument = load_instrument(config.instrument)
    camera = Camera.from_fov(config.width, config.height, config.horizontal_fov_deg)
    trajectory = sample_trajectory(instrument, camera, config.frames, config.fps, rngs["trajectory"], config.trajectory)
    needle = sample_needle(camera, rngs["needle"]) if config.needle else None
    with staged_dir(out_dir, overwrite) as stage:
        camera.save(stage / "camera.json")
        (stage / "masks").mkdir()
        with SceneRenderer(instrument, camera, sample_instrument_look(rngs["look"]), needle) as scene, \
                open_video_writer(stage / "video.mp4", camera.width, camera.height, config.fps) as video:
            frames = _FrameMaker(camera, trajectory, scene, config, rngs)
            for i in range(config.frames):
                rgb, labels = frames.make(i)
                video.write(rgb)
                cv2.imwrite(str(stage / "masks" / f"{i:06d}.png"), labels)
                if progress:
                    progress(i + 1, config.frames)
        write_json(stage / "gt.json", _ground_truth(instrument, camera, trajectory, needle, config, frames.occluded))
    return SynthResult(Path(out_dir), config.frames, time.perf_counter() - started)


class _FrameMaker:
    """Composites the rendered instrument over the episode's tissue, frame by frame."""

    def __init__(self, camera: Camera, trajectory: Trajectory, scene: SceneRenderer, config: SynthConfig, rngs):
        self.trajectory, self.scene, self.fps = trajectory, scene, config.fps
        self.tissue = render_tissue(camera.width, camera.height, sample_tissue_style(rngs["tissue"]), rngs["tissue"])
        self.effects = fx.sample_camera_effects(rngs["effects"])
        self.light = fx.light_field(camera.width, camera.height, self.effects)
        self.smoke = fx.Smoke(camera.width, camera.height, self.effects, rngs["effects"])
        occluded = config.border_occlusion
        if occluded is None:
            occluded = bool(rngs["occluder"].random() < 0.4)
        self.occluded = occluded
        self.occluder = None
        if occluded:  # on the border the shaft comes from, where tissue flaps hide it
            side, centre = _shaft_exit(trajectory, camera)
            self.occluder = sample_border_occluder(self.tissue.frame(0.0)[0], side, centre, rngs["occluder"])
        shadow = rngs["shadow"]
        angle = shadow.uniform(0, 2 * math.pi)
        length = shadow.uniform(3, 10) * camera.width / 960
        self.shadow_offset = (round(length * math.cos(angle)), round(length * math.sin(angle)))
        self.shadow_strength, self.shadow_blur = shadow.uniform(0.25, 0.5), shadow.uniform(4, 10)
        self.noise = rngs["noise"]
        wrists = trajectory.T_camera_shaft[:, :3, 3]
        self.wrist_px = camera.project(wrists)

    def make(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """The frame's RGB uint8 (H, W, 3) and its labels uint8 (H, W)."""
        t = i / self.fps
        tool_rgb, labels = self.scene.render(self.trajectory.T_camera_shaft[i], self.trajectory.joints[i])
        alpha = (labels > 0).astype(np.float32)
        # The tissue and effects work in linear-ish units (display value squared).
        tool = np.square(tool_rgb.astype(np.float32) / 255.0)
        tool, blurred_alpha = fx.motion_blur(tool, alpha, self._velocity(i), self.effects.exposure)
        tissue, specular = self.tissue.frame(t)
        background = tissue + specular[:, :, None] * np.asarray(self.effects.light_rgb, np.float32)
        background = fx.add_shadow(background, alpha, self.shadow_offset, self.shadow_strength, self.shadow_blur)
        img = fx.composite(background, tool, blurred_alpha)
        if self.occluder is not None:
            self.occluder.apply(img, labels)
        smoke_alpha, smoke_rgb = self.smoke.frame(t)
        return fx.finish(img, self.light, smoke_alpha, smoke_rgb, self.effects, self.noise), labels

    def _velocity(self, i: int) -> tuple[float, float]:
        """Image velocity of the wrist, px per frame (central difference)."""
        n = len(self.wrist_px)
        a, b = self.wrist_px[max(i - 1, 0)], self.wrist_px[min(i + 1, n - 1)]
        steps = min(i + 1, n - 1) - max(i - 1, 0)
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


def _ground_truth(instrument, camera: Camera, trajectory: Trajectory, needle, config: SynthConfig, occluded: bool) -> dict:
    import torch

    T_shaft = torch.from_numpy(trajectory.T_camera_shaft)
    joints = torch.from_numpy(trajectory.joints)
    T_tool = instrument.tool_pose(T_shaft, joints).numpy()
    tips = instrument.tip_camera(T_shaft, joints).numpy()
    tips_px = camera.project(tips)
    frames = [
        {
            "index": i,
            "T_camera_tool": T_tool[i].tolist(),
            "T_camera_shaft": trajectory.T_camera_shaft[i].tolist(),
            "joints": dict(zip(("pitch", "yaw", "jaw"), trajectory.joints[i].tolist())),
            "tip_camera": tips[i].tolist(),
            "tip_px": tips_px[i].tolist(),
            "quality": None,  # ground truth: no fit to grade
        }
        for i in range(config.frames)
    ]
    return {
        "instrument": instrument.name,
        "fps": config.fps,
        "camera": camera.to_dict(),
        "frames": frames,
        "needle": needle.ground_truth(camera) if needle is not None else None,
        "synthetic": {
            "generator": f"surgvil-label {surgvil_label.__version__}",
            "seed": config.seed,
            "port_camera": trajectory.port_camera.tolist(),
            "border_occlusion": occluded,
        },
    }
