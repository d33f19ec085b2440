"""Sending an episode's stages to the workers; what the API and the recovery call."""

from __future__ import annotations

from celery import Celery

STAGES = ("segment", "fit", "finish")


def send_stage(celery: Celery, stage: str, episode_id: int, run_id: str) -> None:
    celery.send_task(f"surgvil.{stage}", args=(episode_id, run_id))


def next_stage(stage: str) -> str | None:
    i = STAGES.index(stage) + 1
    return STAGES[i] if i < len(STAGES) else None


def send_export(celery: Celery, export_id: int) -> None:
    celery.send_task("surgvil.export", args=(export_id,))
