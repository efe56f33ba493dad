"""Plain, idempotent job functions the Celery tasks call (and the tests call directly)."""
