"""The Celery worker: trains reward models on projects' labels and registers them."""
