"""`surgvil-label serve`, `worker` and `token`: the service's commands, added to the library's CLI.

The library's CLI finds them through the `surgvil_label.commands` entry point, so the
library itself never imports the service.
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading

from api.config import Settings, get_settings


def add_commands(commands) -> None:
    serve = commands.add_parser("serve", help="the labeling service: API, a worker and, by default, SQLite and "
                                              "an embedded broker (settings: SURGVIL_* variables)")
    serve.add_argument("--no-worker", action="store_true", help="start the API alone (workers run elsewhere)")
    serve.set_defaults(run=_serve)

    worker = commands.add_parser("worker", help="a Celery worker that labels queued episodes")
    worker.add_argument("--queues", default="cpu,gpu", help="cpu, gpu or both (a GPU machine: gpu)")
    worker.add_argument("--concurrency", type=int, default=1, help="stages run at once (each uses all cores)")
    worker.set_defaults(run=_worker)

    token = commands.add_parser("token", help="API tokens: create, list, revoke")
    actions = token.add_subparsers(dest="token_command", required=True)
    create = actions.add_parser("create", help="print a new token (shown once)")
    create.add_argument("--role", required=True, choices=["admin", "uploader", "reviewer", "consumer"])
    create.add_argument("--name", required=True, help="who or what uses it")
    create.set_defaults(run=_token_create)
    listing = actions.add_parser("list", help="the tokens, without their secrets")
    listing.set_defaults(run=_token_list)
    revoke = actions.add_parser("revoke", help="revoke a token by id")
    revoke.add_argument("id", type=int)
    revoke.set_defaults(run=_token_revoke)


def prepare(settings: Settings) -> None:
    """What every command needs before it starts: the newest schema and, embedded, the broker's folders."""
    from api.db import migrate
    from workers.celery_app import ensure_broker_folders

    settings.data_dir.mkdir(parents=True, exist_ok=True)
    migrate(settings.database)
    ensure_broker_folders(settings)


def _serve(args) -> int:
    import uvicorn

    from api.main import create_app

    settings = get_settings()
    settings.check_exposure()
    prepare(settings)
    _print_first_admin_token(settings)
    worker = None if args.no_worker else _spawn_worker(settings)
    if settings.demo:
        threading.Thread(target=_upload_demo, args=(settings,), daemon=True).start()
    print(f"surgvil-label: API on http://{settings.host}:{settings.port} (docs at /docs), data in {settings.data_dir}",
          flush=True)
    viewer = _start_viewer(settings)
    _exit_cleanly_on_sigterm()
    try:
        uvicorn.run(create_app(settings, viewer), host=settings.host, port=settings.port, log_level="warning")
    finally:
        if viewer is not None:
            viewer.stop()
        if worker is not None:
            _stop_worker(worker)
    return 0


def _exit_cleanly_on_sigterm() -> None:
    """uvicorn re-raises the SIGTERM it stopped on once it has shut down; with the default handler that kills
    `serve` before its `finally` stops the worker, which then, orphaned, waits out its running stage alone."""
    import signal

    def stop(signum, frame):
        raise SystemExit(0)

    signal.signal(signal.SIGTERM, stop)


def _start_viewer(settings: Settings):
    """The viser 3D review view beside the API (off with SURGVIL_VIEWER_PORT=0)."""
    if not settings.viewer_port:
        return None
    from ui.decisions import decision_recorder
    from ui.viewer import EpisodeViewer

    viewer = EpisodeViewer(settings.data_dir, settings.viewer_host, settings.viewer_port,
                           decide=decision_recorder(settings.database))
    viewer.start()
    print(f"surgvil-label: 3D view on {viewer.url}", flush=True)
    return viewer


def _spawn_worker(settings: Settings) -> subprocess.Popen:
    env = {**os.environ, "SURGVIL_DATA_DIR": str(settings.data_dir)}
    return subprocess.Popen([sys.executable, "-m", "surgvil_label", "worker"], env=env, preexec_fn=_die_with_parent)


def _stop_worker(worker: subprocess.Popen) -> None:
    """A warm shutdown first; a stage still running after 30 s is stopped cold (stages are safe to repeat)."""
    import signal

    for sig, wait_s in ((signal.SIGTERM, 30), (signal.SIGQUIT, 10), (signal.SIGKILL, 10)):
        worker.send_signal(sig)
        try:
            worker.wait(timeout=wait_s)
            return
        except subprocess.TimeoutExpired:
            continue


def _die_with_parent() -> None:
    """Linux: the worker gets SIGTERM when `serve` dies, however it dies, so no worker is left behind."""
    import ctypes
    import signal

    PR_SET_PDEATHSIG = 1
    ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)


def _worker(args) -> int:
    from workers.celery_app import app

    prepare(get_settings())
    app.worker_main(["worker", "--queues", args.queues, "--concurrency", str(args.concurrency), "--loglevel",
                     "INFO", "--without-gossip", "--without-mingle", "--hostname", f"surgvil-{os.getpid()}@%h"])
    return 0


def _print_first_admin_token(settings: Settings) -> None:
    from api.auth import create_token, has_admin
    from api.db import session_scope

    with session_scope(settings.database) as session:
        if has_admin(session):
            return
        secret = create_token(session, "admin", "first admin", actor="serve")
    print(f"surgvil-label: first start: an admin token (shown once, keep it): {secret}", flush=True)


def _upload_demo(settings: Settings) -> None:
    """Labels a synthetic demo episode on the first start, so a newcomer sees one within minutes."""
    from api.demo import upload_demo

    video_id = upload_demo(settings)
    if video_id is not None:
        print(f"surgvil-label: uploaded a demo video (id {video_id}); watch it at /api/v1/videos/{video_id}",
              flush=True)


def _token_create(args) -> int:
    from api.auth import create_token
    from api.db import session_scope

    settings = get_settings()
    prepare(settings)
    with session_scope(settings.database) as session:
        secret = create_token(session, args.role, args.name)
    print(secret)
    return 0


def _token_list(args) -> int:
    from sqlalchemy import select

    from api.db import session_scope
    from api.models import Token

    settings = get_settings()
    prepare(settings)
    with session_scope(settings.database) as session:
        for t in session.scalars(select(Token).order_by(Token.id)):
            print(f"{t.id}\t{t.role}\t{t.name}\t{'revoked' if t.revoked_at else 'active'}")
    return 0


def _token_revoke(args) -> int:
    from api.auth import revoke_token
    from api.db import session_scope

    settings = get_settings()
    prepare(settings)
    with session_scope(settings.database) as session:
        revoke_token(session, args.id, actor="cli")
    print(f"token {args.id} revoked")
    return 0
