"""The tasks: one per stage, taking an episode id and the run it belongs to. Thin: the work is in stages.py."""

from __future__ import annotations

from workers.celery_app import app
from workers.exports import build_export
from workers.queue import next_stage, send_stage
from workers.stages import run_stage


def _run(stage: str, episode_id: int, run_id: str) -> None:
    if run_stage(app.conf.surgvil_settings, stage, episode_id, run_id):
        following = next_stage(stage)
        if following:
            send_stage(app, following, episode_id, run_id)


@app.task(name="surgvil.segment")
def segment(episode_id: int, run_id: str) -> None:
    """Tool and needle masks for the episode's frames, camera motion and cuts, the target instrument, the needle pose."""
    _run("segment", episode_id, run_id)


@app.task(name="surgvil.fit")
def fit(episode_id: int, run_id: str) -> None:
    """Render-and-compare fitting: poses.json, depth-calibrated."""
    _run("fit", episode_id, run_id)


@app.task(name="surgvil.finish")
def finish(episode_id: int, run_id: str) -> None:
    """The overlay video and the quality summary; the episode is then labeled."""
    _run("finish", episode_id, run_id)


@app.task(name="surgvil.export")
def export(export_id: int) -> None:
    """The dataset of an export (LeRobot v3.0 or GR00T), its .tar and manifest."""
    build_export(app.conf.surgvil_settings, export_id)
