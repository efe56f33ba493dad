"""The app factory: ``uvicorn --factory server.main:create_app``."""

from __future__ import annotations

import gc
import logging
import random
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

from fastapi import APIRouter, FastAPI
from fastapi.responses import RedirectResponse
from fastapi.staticfiles import StaticFiles

from server.annotation.fast_path import LabelFastPath
from server.annotation.router import router as annotation_router
from server.body_limit import JsonBodyLimit
from server.config import Settings, get_settings
from server.db.session import database_warnings, engine_from_settings, make_sessionmaker
from server.deps import KnownTokens
from server.errors import ERROR_RESPONSES, register_exception_handlers
from server.export.router import router as export_router
from server.jobs import RENDER_TRAJECTORY, JobDispatcher, ThreadDispatcher
from server.projects.router import router as projects_router
from server.quality.router import router as quality_router
from server.registry.router import router as registry_router
from server.rendering import make_render_job
from server.scoring.fast_path import ScoreFastPath
from server.scoring.grants import GrantCache
from server.scoring.router import router as scoring_router
from server.training.router import router as training_router
from server.trajectories.router import router as trajectories_router

API_PREFIX = "/api/v1"
log = logging.getLogger(__name__)


def create_app(
    settings: Settings | None = None, dispatcher: JobDispatcher | None = None
) -> FastAPI:
    """Build the API and the annotator's page; nothing connects before startup, which reads
    the database's configuration for :func:`server.db.session.database_warnings`."""
    settings = settings or get_settings()
    engine = engine_from_settings(settings)
    factory = make_sessionmaker(engine)
    owned = None
    if dispatcher is None:
        jobs = {RENDER_TRAJECTORY: make_render_job(factory, settings)}
        dispatcher = owned = ThreadDispatcher(jobs, threads=settings.render_threads)

    @asynccontextmanager
    async def lifespan(_: FastAPI) -> AsyncIterator[None]:
        freeze_startup_heap()
        for warning in database_warnings(engine):
            log.warning("%s", warning)
        yield
        if owned is not None:
            owned.shutdown()
        engine.dispose()

    app = FastAPI(title="ReCouPLe Studio", version="0.1.0", lifespan=lifespan)
    app.state.settings, app.state.engine, app.state.sessionmaker = settings, engine, factory
    app.state.dispatcher = dispatcher
    app.state.rng = random.Random(settings.seed)
    app.state.scoring_grants = GrantCache(settings.scoring_cache_seconds)
    app.state.known_tokens = KnownTokens()
    register_exception_handlers(app)
    app.add_middleware(JsonBodyLimit, limit=settings.max_json_bytes)
    if settings.label_fast_path:
        app.add_middleware(LabelFastPath, state=app.state)
    if settings.scoring_fast_path:
        app.add_middleware(ScoreFastPath, state=app.state)  # added last: it runs first
    app.include_router(_api_router(), prefix=API_PREFIX, responses=ERROR_RESPONSES)
    if settings.web_dir.is_dir():
        app.mount("/web", StaticFiles(directory=settings.web_dir, html=True), name="web")

    @app.get("/", include_in_schema=False)
    def index() -> RedirectResponse:
        return RedirectResponse("/web/")

    return app


_heap_frozen = False


def freeze_startup_heap() -> None:
    """Take what the process holds when its first app starts out of the garbage collector's
    view (``gc.freeze``), once per process.

    The imports (torch, SQLAlchemy, pydantic, FastAPI) leave about 300k tracked objects, and
    every full collection walked them all: about 200 ms, during which the event loop stood
    still. A 10,000-pair creation set off two, each a 200 ms stall in every annotator's next
    request (results/annotation/README.md). Frozen objects are never collected, so this runs
    once: later apps in the same process (tests) are collected as usual.
    """
    global _heap_frozen
    if _heap_frozen:
        return
    _heap_frozen = True
    gc.collect()
    gc.freeze()


def _api_router() -> APIRouter:
    api = APIRouter()

    @api.get("/health", tags=["health"])
    def read_health() -> dict[str, str]:
        """Liveness check (open)."""
        return {"status": "ok"}

    for router in (projects_router, trajectories_router, annotation_router, export_router):
        api.include_router(router)
    api.include_router(training_router)
    api.include_router(registry_router)
    api.include_router(scoring_router)
    api.include_router(quality_router)
    return api
