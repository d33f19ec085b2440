"""The Celery application: broker from the settings, one queue for CPU stages and one for GPU stages.

    celery -A workers.celery_app worker -Q cpu,gpu      (what `surgvil-label worker` runs)

A worker on a machine with a GPU listens on `gpu` only; one without listens on both.
Results go to the database (episode progress and jobs), so there is no result backend.
"""

from __future__ import annotations

from celery import Celery
from celery.signals import worker_process_init, worker_ready

from api.config import Settings, get_settings

QUEUES = ("cpu", "gpu")
ROUTES = {"surgvil.segment": {"queue": "gpu"}, "surgvil.fit": {"queue": "gpu"}, "surgvil.finish": {"queue": "cpu"},
          "surgvil.export": {"queue": "cpu"}}


def make_celery(settings: Settings) -> Celery:
    app = Celery("surgvil", broker=settings.broker, include=["workers.tasks"])
    app.conf.update(
        task_routes=ROUTES,
        task_default_queue="cpu",
        task_ignore_result=True,
        # A stage is safe to run twice, so a message is acknowledged only once its stage has
        # finished: a worker that dies mid-stage leaves it for the next one.
        task_acks_late=True,
        task_reject_on_worker_lost=True,
        worker_prefetch_multiplier=1,
        task_time_limit=settings.stage_time_limit_s + 60,
        task_soft_time_limit=settings.stage_time_limit_s,
        broker_connection_retry_on_startup=True,
        broker_transport_options=_transport_options(settings),
        worker_hijack_root_logger=False,
    )
    app.conf.surgvil_settings = settings
    return app


def _transport_options(settings: Settings) -> dict:
    if settings.embedded_broker:
        messages, control = broker_folders(settings)
        return {"data_folder_in": str(messages), "data_folder_out": str(messages), "control_folder": str(control),
                "polling_interval": 0.1}
    return {"visibility_timeout": settings.visibility_timeout_s or settings.stage_time_limit_s + 600}


def broker_folders(settings: Settings) -> tuple:
    """The embedded broker's message and control folders (made by `ensure_broker_folders`)."""
    return settings.broker_folder / "messages", settings.broker_folder / "control"


def ensure_broker_folders(settings: Settings) -> None:
    if settings.embedded_broker:
        for folder in broker_folders(settings):
            folder.mkdir(parents=True, exist_ok=True)


app = make_celery(get_settings())


@worker_ready.connect
def _start_recovery(sender=None, **_) -> None:
    from workers.recovery import start_recovery_thread

    start_recovery_thread(app, app.conf.surgvil_settings)


@worker_process_init.connect
def _own_connections(**_) -> None:
    # The pool's children are forked from a process whose recovery thread holds database
    # connections; two processes on one connection corrupt its protocol state.
    from api.db import forget_inherited_connections

    forget_inherited_connections()
