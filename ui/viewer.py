"""The viser 3D review view: one labelled episode at a time, in the endoscope's camera frame.

The scene is drawn in the camera frame (OpenCV: +x right, +y down, +z forward, metres),
the frame poses.json is written in and viser's frustums use: the endoscope is a frustum
at the origin showing the current frame, the instrument is one mesh per MJCF geom posed
by the fitted `T_camera_shaft` and joints, and the tool-tip path is a line (flagged frames
in orange). A timeline slider, Play, and Accept / Reject (a reason is required to reject)
sit in the panel; a decision goes to the `decide` callback, which the service wires to
the same database call as the review page.

    viewer = EpisodeViewer(settings.data_dir, port=8080, decide=record_decision)
    viewer.start()
    viewer.show(7, reviewer="alice")   # from the review page's "open in 3D" request
    ...
    viewer.stop()

The view is shared: every browser tab sees the episode last shown, and decisions are
recorded as the reviewer who last opened it. viser, torch and trimesh are imported only
when the viewer starts or shows an episode, so the API can import this module cheaply.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from ui._viewer_scene import (
    EpisodeScene,
    frame_image,
    frustum_scale,
    geom_meshes,
    load_episode_scene,
    needle_ray,
    trajectory_segments,
    vertical_fov,
    wxyz_position,
)

log = logging.getLogger(__name__)

# (episode_id, "accept" | "reject", reason or None, reviewer); raises to refuse, with a message a user can act on.
Decide = Callable[[int, str, str | None, str], None]
NO_EPISODE = "### 3D review\nOpen an episode from its review page to see it here."


@dataclass(eq=False)
class Controls:
    """The panel's handles (viser GUI handles), rebuilt by every show()."""

    header: Any
    slider: Any
    play: Any
    reason: Any
    accept: Any
    reject: Any
    status: Any


@dataclass(eq=False)
class Nodes:
    """The scene's handles: `geoms` in the order of the instrument's geoms."""

    frustum: Any
    geoms: list
    trajectory: Any


class EpisodeViewer:
    """A viser server that shows one episode folder `data_dir/episodes/<id>/` at a time.

    Args:
        data_dir: the service's data folder (episode folders live in `episodes/<id>/`).
        host: interface to bind; loopback by default (viser's own default is 0.0.0.0).
        port: port to bind; 0 picks a free one. viser moves on to the next free port when
            this one is taken, so read `url` for where it really listens.
        decide: records a review decision; without it, the buttons say nothing is recorded.
    """

    def __init__(self, data_dir: Path, host: str = "127.0.0.1", port: int = 8080, decide: Decide | None = None):
        self.data_dir = Path(data_dir)
        self.host = host
        self.port = port
        self.decide = decide
        self._server = None
        self._lock = threading.RLock()  # show(), slider callbacks and the player thread all touch the scene
        self._stopping = threading.Event()
        self._player: threading.Thread | None = None
        self._scene: EpisodeScene | None = None
        self._reviewer = ""
        self._poses: tuple | None = None  # (wxyz (N, G, 4), position (N, G, 3)) of every geom per frame
        self.controls: Controls | None = None
        self.nodes: Nodes | None = None

    # --- lifecycle -------------------------------------------------------------------------------------------

    def start(self) -> None:
        """Starts the server (and the player thread) and shows the "open an episode" hint."""
        if self._server is not None:
            return
        import viser

        self._server = viser.ViserServer(host=self.host, port=self.port, label="surgvil-label 3D review", verbose=False)
        if self.port and self._server.get_port() != self.port:
            log.warning("3D view: port %d is taken; listening on %d instead", self.port, self._server.get_port())
        self._server.scene.set_up_direction("-y")  # OpenCV camera frame: image-up is -y
        self._server.gui.add_markdown(NO_EPISODE)
        self._stopping.clear()
        self._player = threading.Thread(target=self._play_loop, name="viewer-player", daemon=True)
        self._player.start()

    def stop(self) -> None:
        """Stops playback and the server; the port is free when this returns."""
        self._stopping.set()
        if self._player is not None:
            self._player.join(timeout=5.0)
            self._player = None
        if self._server is not None:
            self._server.stop()
            self._server = None
        self._scene = self._poses = self.controls = self.nodes = None

    @property
    def url(self) -> str:
        """Where the server listens, e.g. http://127.0.0.1:8080 (the bound port, not the asked one)."""
        return f"http://{self.host}:{self._running().get_port()}"

    @property
    def current_episode(self) -> int | None:
        return None if self._scene is None else self._scene.episode_id

    @property
    def frame(self) -> int | None:
        """The frame shown, counted from the episode's first frame; None with no episode."""
        return None if self.controls is None else int(self.controls.slider.value)

    # --- showing an episode ----------------------------------------------------------------------------------

    def show(self, episode_id: int, reviewer: str) -> None:
        """Loads `data_dir/episodes/<episode_id>/` and rebuilds the scene and panel at its first frame.

        Raises FileNotFoundError when the episode has no folder or is not labelled yet
        (no poses.json); the scene shown before stays as it was.
        """
        server = self._running()
        scene = load_episode_scene(self.data_dir / "episodes" / str(int(episode_id)), int(episode_id))
        wxyz, position = wxyz_position(scene.T_camera_geom)
        with self._lock:
            self._scene, self._reviewer, self._poses = scene, reviewer, (wxyz, position)
            server.scene.reset()
            server.gui.reset()
            self.nodes = self._build_scene(server, scene)
            self.controls = self._build_panel(server, scene)
            self._aim_cameras(server, scene)
            self._set_frame(0)

    def _build_scene(self, server, scene: EpisodeScene) -> Nodes:
        # The image plane sits beyond the farthest tip so that, seen from the endoscope,
        # the model is drawn over the frame where the fit put it.
        image_depth = max(1.25 * float(scene.tip_camera[:, 2].max()), 0.02)
        frustum = server.scene.add_camera_frustum(
            "/endoscope", fov=vertical_fov(scene.camera), aspect=scene.camera["width"] / scene.camera["height"],
            scale=frustum_scale(scene.camera, image_depth), thickness=2.0, thickness_units="screen",
            color=(60, 60, 200), format="jpeg", jpeg_quality=85)
        geoms = [
            server.scene.add_mesh_simple(f"/instrument/{name}", vertices, faces,
                                         color=tuple(int(255 * c) for c in rgba[:3]),
                                         opacity=None if rgba[3] >= 1.0 else float(rgba[3]))
            for name, vertices, faces, rgba in geom_meshes(scene.instrument)
        ]
        points, colors = trajectory_segments(scene)
        trajectory = server.scene.add_line_segments("/tip_path", points, colors, thickness=3.0,
                                                    thickness_units="screen")
        ray = needle_ray(scene, image_depth)
        if ray is not None:
            server.scene.add_line_segments("/needle_ray", ray, (230, 200, 0), thickness=2.0, thickness_units="screen")
        return Nodes(frustum, geoms, trajectory)

    def _build_panel(self, server, scene: EpisodeScene) -> Controls:
        gui = server.gui
        header = gui.add_markdown("")
        slider = gui.add_slider("Frame", min=0, max=max(scene.frames - 1, 1), step=1, initial_value=0,
                                disabled=scene.frames < 2)
        play = gui.add_checkbox("Play", initial_value=False, hint=f"advance at {scene.fps:g} frames/s")
        reason = gui.add_text("Reason", initial_value="", hint="required to reject")
        accept = gui.add_button("Accept", color="green", icon="check")
        reject = gui.add_button("Reject", color="red", icon="x")
        status = gui.add_markdown("")
        slider.on_update(lambda event: self._set_frame(int(event.target.value)))
        accept.on_click(lambda _: self._decide("accept"))
        reject.on_click(lambda _: self._decide("reject"))
        return Controls(header, slider, play, reason, accept, reject, status)

    def _aim_cameras(self, server, scene: EpisodeScene) -> None:
        """Looks at the tip path from behind and above the endoscope, so the instrument and the frame are in view.

        Set both for new tabs (initial_camera, also the "reset view" pose) and for tabs open now.
        """
        import numpy as np

        target = scene.tip_camera.mean(axis=0)
        depth = max(float(np.linalg.norm(target)), 0.02)
        eye = np.array([target[0] + 0.3 * depth, target[1] - 0.5 * depth, -0.6 * depth])
        up = (0.0, -1.0, 0.0)
        server.initial_camera.position, server.initial_camera.look_at, server.initial_camera.up = eye, target, up
        server.initial_camera.near = 0.001
        for client in server.get_clients().values():
            client.camera.position, client.camera.look_at, client.camera.up_direction = eye, target, up

    # --- per frame ---------------------------------------------------------------------------------------------

    def _set_frame(self, i: int) -> None:
        """Poses the geoms at frame i, puts its image on the frustum and updates the header."""
        with self._lock:
            scene, nodes, controls = self._scene, self.nodes, self.controls
            if scene is None or nodes is None or controls is None:
                return
            i = min(max(i, 0), scene.frames - 1)
            wxyz, position = self._poses
            header = self._header(scene, i)
            try:  # decode before atomic(): the batch should hold only the updates
                image = frame_image(scene, i)
            except (OSError, ValueError) as e:  # video moved or unreadable: the poses are still worth reviewing
                image, header = None, f"{header}\n\n**No frame image**: {e}"
            with self._running().atomic():
                for g, handle in enumerate(nodes.geoms):
                    handle.wxyz, handle.position = wxyz[i, g], position[i, g]
                nodes.frustum.image = image
                controls.header.content = header

    @staticmethod
    def _header(scene: EpisodeScene, i: int) -> str:
        flags = ", ".join(scene.flags[i]) or "none"
        lines = [
            f"### Episode {scene.episode_id}",
            f"**{scene.task}** · instrument `{scene.instrument}`  ",
            f"Frame {i + 1} / {scene.frames} · confidence {scene.confidence[i]:.2f} · flags: {flags}",
        ]
        if scene.needle:
            u, v = scene.needle["center_px"]
            lines.append(f"\nNeedle (first frame, 2D only): centre ({u:.0f}, {v:.0f}) px, the yellow ray")
        return "\n".join(lines)

    def _play_loop(self) -> None:
        """Advances the slider at the episode's fps while Play is ticked, wrapping at the end.

        Setting the slider runs its callback here (viser calls it synchronously), so a frame
        that decodes slower than 1/fps slows playback instead of piling up updates.
        """
        while True:
            scene = self._scene
            if self._stopping.wait(1.0 / scene.fps if scene else 0.1):
                return
            with self._lock:
                controls, scene = self.controls, self._scene
                if controls is None or scene is None or not controls.play.value or scene.frames < 2:
                    continue
                controls.slider.value = (int(controls.slider.value) + 1) % scene.frames

    # --- decisions ---------------------------------------------------------------------------------------------

    def _decide(self, decision: Literal["accept", "reject"]) -> None:
        """Passes the decision to `decide` and shows its outcome (or why it was refused) in the panel."""
        with self._lock:
            scene, controls, reviewer = self._scene, self.controls, self._reviewer
        if scene is None or controls is None:
            return
        reason = controls.reason.value.strip() or None
        if decision == "reject" and reason is None:
            controls.status.content = "**A rejection needs a reason**: type it in *Reason*, then Reject."
            return
        if self.decide is None:
            controls.status.content = "Not recorded: this view was started without a way to record decisions."
            return
        try:
            self.decide(scene.episode_id, decision, reason if decision == "reject" else None, reviewer)
        except Exception as e:  # the API's refusal (e.g. "episode 3 is fitting"): show it, keep the view usable
            log.info("3D view: %s of episode %d refused: %s", decision, scene.episode_id, e)
            controls.status.content = f"**Not recorded**: {e}"
            return
        done = "accepted" if decision == "accept" else f"rejected ({reason})"
        controls.status.content = f"Episode {scene.episode_id} **{done}** by {reviewer}."

    def _running(self):
        if self._server is None:
            raise RuntimeError("the 3D view is not running; call start() first")
        return self._server
