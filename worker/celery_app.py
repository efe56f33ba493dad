"""The Celery application, configured from :class:`worker.settings.WorkerSettings`.

Run a worker with ``celery -A worker.celery_app worker`` (or ``recouple worker``). Embedded
default: the SQLAlchemy transport on a SQLite file (no broker service to install);
production: ``RECOUPLE_BROKER_URL=redis://...`` with PostgreSQL as the database.
"""

from __future__ import annotations

from celery import Celery
from kombu.transport import sqlalchemy as kombu_sqlalchemy

from server.jobs import RENDER_TRAJECTORY
from worker.settings import WorkerSettings, get_worker_settings

TRAIN_REWARD_MODEL = "recouple.train_reward_model"
EVALUATE_MODEL = "recouple.evaluate_model"


def make_celery(settings: WorkerSettings) -> Celery:
    """A Celery app for ``settings``; connects to nothing until used."""
    broker, backend = settings.resolved_broker_url, settings.resolved_result_backend
    if broker.startswith("sqla+sqlite") or backend.startswith("db+sqlite"):
        settings.data_dir.mkdir(parents=True, exist_ok=True)
    if broker.startswith("sqla+"):
        # Passing polling_interval through broker_transport_options breaks (kombu hands it to
        # create_engine); the class attribute is what the transport reads.
        kombu_sqlalchemy.Transport.polling_interval = settings.broker_polling_interval
    app = Celery("recouple", broker=broker, backend=backend)
    app.conf.update(
        task_serializer="json",
        result_serializer="json",
        accept_content=["json"],
        task_default_queue=settings.queue,
        task_acks_late=True,
        task_reject_on_worker_lost=True,
        worker_prefetch_multiplier=1,
        task_soft_time_limit=settings.training_soft_time_limit,
        task_time_limit=settings.training_soft_time_limit + 60,
        task_annotations={
            RENDER_TRAJECTORY: {
                "soft_time_limit": settings.render_soft_time_limit,
                "time_limit": settings.render_soft_time_limit + 30,
            }
        },
        broker_connection_retry_on_startup=True,
        broker_connection_max_retries=None,
        result_expires=7 * 24 * 3600,
        worker_hijack_root_logger=False,
    )
    app.conf.imports = ("worker.tasks", "worker.signals")
    return app


app = make_celery(get_worker_settings())
