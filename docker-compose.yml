# ReCouPLe Studio: PostgreSQL, Redis (the Celery broker), the API with the annotator's page and
# the Celery worker(s) that render videos and train and evaluate reward models. `docker compose up` migrates the database and creates the admin token
# given in RECOUPLE_ADMIN_TOKEN before serving on http://localhost:8000/web/.
#   POSTGRES_PASSWORD=... RECOUPLE_ADMIN_TOKEN=rcp_... docker compose up
name: recouple

x-env: &env
  RECOUPLE_DATABASE_URL: postgresql+psycopg://recouple:${POSTGRES_PASSWORD:?Variable not set}@db:5432/recouple
  RECOUPLE_DATA_DIR: /data
  RECOUPLE_BROKER_URL: redis://broker:6379/0
  MUJOCO_GL: egl
  HF_HUB_OFFLINE: "1"

# Shared by the api and (issue 5) the worker service.
x-app: &app
  build:
    context: .
    dockerfile_inline: |
      FROM python:3.11-slim-bookworm
      RUN apt-get update && apt-get install -y --no-install-recommends libegl1 libgl1 \
          && rm -rf /var/lib/apt/lists/*
      WORKDIR /app
      COPY pyproject.toml README.md ./
      COPY recouple ./recouple
      COPY recouple_core ./recouple_core
      COPY server ./server
      COPY migrations ./migrations
      COPY alembic.ini ./
      COPY web ./web
      COPY worker ./worker
      RUN pip install --no-cache-dir torch==2.13.0 \
          && pip install --no-cache-dir -e ".[server,worker]" "metaworld>=3.1"
  environment: *env
  volumes:
    - studio-data:/data
  depends_on:
    db:
      condition: service_healthy
    broker:
      condition: service_healthy

services:
  db:
    image: postgres:16
    # Autovacuum every 10 s instead of every minute: each answer leaves dead index entries
    # that every lease steps over until a vacuum; at simulated annotators' rates PostgreSQL's
    # time a label stayed at 2.3-3.1 ms over 8,000 labels, against a 3.5-7 ms sawtooth with
    # the default (results/annotation/README.md).
    command: ["postgres", "-c", "autovacuum_naptime=10s"]
    environment:
      POSTGRES_USER: recouple
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:?Variable not set}
      POSTGRES_DB: recouple
    volumes:
      - db-data:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U recouple -d recouple"]
      interval: 5s
      timeout: 5s
      retries: 12

  broker:
    image: redis:7
    command: ["redis-server", "--save", "", "--appendonly", "no"]
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 5s
      timeout: 5s
      retries: 12

  api:
    <<: *app
    environment:
      <<: *env
      RECOUPLE_ADMIN_TOKEN: ${RECOUPLE_ADMIN_TOKEN:?Variable not set}
      RECOUPLE_COOKIE_SECURE: ${RECOUPLE_COOKIE_SECURE:-false}
    command:
      - sh
      - -c
      - >-
        recouple admin migrate &&
        recouple admin create-token --name admin --token "$$RECOUPLE_ADMIN_TOKEN" --exist-ok &&
        exec recouple serve --host 0.0.0.0 --port 8000 --no-migrate
    ports:
      - "8000:8000"
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/api/v1/health')"]
      interval: 10s
      timeout: 5s
      retries: 6

  # Workers (renders, training): `docker compose up --scale worker=3` for more. They share the data
  # volume with the api (videos in /data/videos, checkpoints in /data/models); on other machines mount the same
  # storage at /data and point RECOUPLE_DATABASE_URL / RECOUPLE_BROKER_URL here (docs/worker.md).
  worker:
    <<: *app
    environment:
      <<: *env
      RECOUPLE_REDISPATCH_SECONDS: ${RECOUPLE_REDISPATCH_SECONDS:-15}
    command: ["celery", "-A", "worker.celery_app", "worker", "--loglevel=INFO", "--concurrency=1"]
    depends_on:
      db:
        condition: service_healthy
      broker:
        condition: service_healthy
      api:
        condition: service_healthy
    healthcheck:
      test: ["CMD-SHELL", "celery -A worker.celery_app inspect ping -d celery@$$HOSTNAME --timeout 10"]
      interval: 30s
      timeout: 20s
      retries: 3

volumes:
  db-data:
  studio-data:
