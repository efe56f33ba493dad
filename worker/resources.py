"""Per-process resources of a worker: the database engine and the frozen language encoders.

Built lazily on first use (never at import, never before a prefork child exists) and kept for
the life of the process, so the encoder is loaded once per worker process, not once per task.
"""

from __future__ import annotations

from functools import lru_cache

from sqlalchemy.orm import Session, sessionmaker

from recouple_core.encoders.language import LanguageEncoder, load_language_encoder
from server.db.session import engine_from_settings, make_sessionmaker
from worker.settings import get_worker_settings


@lru_cache
def session_factory() -> sessionmaker[Session]:
    """Sessions on the configured database (one engine per process)."""
    return make_sessionmaker(engine_from_settings(get_worker_settings()))


@lru_cache(maxsize=4)
def language_encoder(spec: str) -> LanguageEncoder:
    """The frozen encoder named ``spec``, loaded once per process."""
    return load_language_encoder(spec, cache_dir=get_worker_settings().encoder_cache_dir)


def reset_after_fork() -> None:
    """In a freshly forked pool process: forget the parent's engine without closing its
    connections (they belong to the parent; SQLAlchemy's recipe for multiprocessing)."""
    if session_factory.cache_info().currsize:
        session_factory().kw["bind"].dispose(close=False)
    session_factory.cache_clear()
