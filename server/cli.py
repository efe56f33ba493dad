"""``recouple serve`` and ``recouple admin ...``: the service's sub-commands."""

from __future__ import annotations

import argparse
import signal
import subprocess
import sys
import uuid
from typing import Any

from server.config import Settings, get_settings
from server.db.models import Role


def register(subparsers: Any) -> None:
    """Add ``serve`` and ``admin`` to the ``recouple`` parser."""
    serve = subparsers.add_parser(
        "serve",
        help="run the annotation service (API + annotator page)",
        description="Start the API and the annotator's page. Configured by RECOUPLE_* variables "
        "(RECOUPLE_DATABASE_URL, default SQLite in RECOUPLE_DATA_DIR).",
    )
    serve.add_argument("--host", default="127.0.0.1")
    serve.add_argument("--port", type=int, default=8000)
    serve.add_argument("--demo", action="store_true", help="create and render the demo project")
    serve.add_argument("--no-migrate", action="store_true", help="skip 'alembic upgrade head'")
    serve.add_argument(
        "--worker",
        action="store_true",
        help="also run an embedded Celery worker (training, evaluation, renders)",
    )
    serve.add_argument(
        "--workers",
        type=int,
        default=1,
        help="API processes (each keeps its own scorers and scoring grants)",
    )
    serve.set_defaults(handler=run_serve)

    admin = subparsers.add_parser("admin", help="service administration").add_subparsers(
        dest="admin", required=True, metavar="ACTION"
    )
    migrate = admin.add_parser("migrate", help="upgrade the database to the latest schema")
    migrate.set_defaults(handler=run_migrate)
    token = admin.add_parser(
        "create-token", help="create an admin (or annotator) and print its token"
    )
    token.add_argument("--name", required=True)
    token.add_argument("--role", choices=[r.value for r in Role], default=Role.ADMIN.value)
    token.add_argument("--project", type=uuid.UUID, help="project id (annotators)")
    token.add_argument("--token", help="use this token instead of a random one (deployments)")
    token.add_argument(
        "--exist-ok", action="store_true", help="succeed quietly if --token is already stored"
    )
    token.set_defaults(handler=run_create_token)


def run_migrate(args: argparse.Namespace, settings: Settings | None = None) -> int:
    """Apply the Alembic revisions to the configured database."""
    from server.migrate import upgrade_database

    settings = settings or get_settings()
    settings.data_dir.mkdir(parents=True, exist_ok=True)
    upgrade_database(settings.resolved_database_url)
    print(f"database at head: {_safe_url(settings)}")
    return 0


def run_create_token(args: argparse.Namespace, settings: Settings | None = None) -> int:
    """Create a token holder and print the token (it is stored hashed, so only now)."""
    from server.db.session import engine_from_settings, make_sessionmaker, unit_of_work
    from server.errors import DomainError
    from server.projects.service import create_annotator

    role = Role(args.role)
    if role is Role.ANNOTATOR and args.project is None:
        print("error: --project is required for an annotator", file=sys.stderr)
        return 2
    settings = settings or get_settings()
    engine = engine_from_settings(settings)
    try:
        with unit_of_work(make_sessionmaker(engine), _NoJobs()) as session:
            _, token = create_annotator(session, args.name, role, args.project, args.token)
    except DomainError as exc:
        if args.exist_ok and args.token:
            print("token already stored", file=sys.stderr)
            return 0
        print(f"error: {exc.detail}", file=sys.stderr)
        return 1
    finally:
        engine.dispose()
    print(token)
    return 0


def run_serve(args: argparse.Namespace) -> int:
    """Migrate, start the embedded worker if asked, optionally seed the demo, then run uvicorn."""
    import uvicorn

    from server.main import create_app
    from server.rendering import requeue_pending

    settings = get_settings()
    if not args.no_migrate:
        run_migrate(args, settings)
    app = create_app(settings)
    renders = _route_to_celery(app, settings)
    state = app.state
    worker = _start_worker() if args.worker else None
    # uvicorn re-raises the SIGTERM it caught once it has shut down; with the default handler
    # that kills this process before ``finally`` could stop the embedded worker.
    signal.signal(signal.SIGTERM, _exit_on_sigterm)
    try:
        requeue_pending(state.sessionmaker, state.dispatcher)
        base = f"http://{args.host}:{args.port}"
        if args.demo:
            from server.demo import seed_demo

            print("preparing the demo project (Meta-World push episodes, rendered)...", flush=True)
            info = seed_demo(state.sessionmaker, state.dispatcher, settings)
            _wait_for_renders(state.sessionmaker, renders, settings)
            print(f"\nAnnotator page:   {base}/web/#token={info.annotator_token}")
            print(f"Annotator token:  {info.annotator_token}")
            print(f"Admin token:      {info.admin_token}")
            print(f"API docs:         {base}/docs\n", flush=True)
        else:
            print(f"Annotator page: {base}/web/   API docs: {base}/docs", flush=True)
        if args.workers > 1:
            factory = "server.cli:create_served_app"
            uvicorn.run(factory, factory=True, host=args.host, port=args.port, workers=args.workers)
        else:
            uvicorn.run(app, host=args.host, port=args.port, log_level="info")
    finally:
        if worker is not None:
            worker.terminate()
            worker.wait(timeout=30)
    return 0


def create_served_app() -> Any:
    """The app as ``recouple serve`` runs it, built in each of ``--workers`` processes."""
    from server.main import create_app

    settings = get_settings()
    app = create_app(settings)
    _route_to_celery(app, settings)
    return app


def _route_to_celery(app: Any, settings: Settings) -> Any:
    """Send training, evaluation and (unless ``render_in_api``) render jobs to Celery."""
    from server.jobs import RENDER_TRAJECTORY, ThreadDispatcher
    from server.registry.service import EVALUATE_MODEL
    from server.training.dispatch import CeleryDispatcher
    from server.training.service import TRAIN_REWARD_MODEL

    renders = app.state.dispatcher
    assert isinstance(renders, ThreadDispatcher)
    routed = [TRAIN_REWARD_MODEL, EVALUATE_MODEL]
    if not settings.render_in_api:
        routed.append(RENDER_TRAJECTORY)
    app.state.dispatcher = CeleryDispatcher(
        settings.resolved_broker_url, renders, routed=routed, queue=settings.queue
    )
    return renders


def _wait_for_renders(factory: Any, renders: Any, settings: Settings) -> None:
    """Block until the demo's videos exist (on the API's threads, or in the worker)."""
    from server.rendering import wait_rendered

    if settings.render_in_api:
        renders.wait()
        return
    print("waiting for the worker to render the videos...", flush=True)
    left = wait_rendered(factory, timeout=900)
    if left:
        print(
            f"{left} videos are still pending: is a worker running (`recouple worker`, or "
            "`recouple serve --worker`)?",
            flush=True,
        )


def _exit_on_sigterm(signum: int, _frame: Any) -> None:
    raise SystemExit(128 + signum)


def _start_worker() -> subprocess.Popen[bytes]:
    """An embedded worker process (solo pool) on the same RECOUPLE_* settings."""
    print("starting an embedded worker (training, evaluation, renders)", flush=True)
    command = [sys.executable, "-m", "recouple.cli", "worker", "--pool", "solo"]
    return subprocess.Popen([*command, "--loglevel", "WARNING"])


class _NoJobs:
    """A dispatcher for commands that queue no jobs."""

    def send(self, name: str, kwargs: Any) -> None:
        """Refuse: nothing here should enqueue work."""
        raise RuntimeError(f"unexpected job {name} from an admin command")


def _safe_url(settings: Settings) -> str:
    from sqlalchemy import make_url

    return make_url(settings.resolved_database_url).render_as_string(hide_password=True)
