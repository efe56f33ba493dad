#!/usr/bin/env bash
# The whole check: lint, format, types, layering, then the test suite (SQLite and PostgreSQL,
# the embedded and the Redis broker, real Chromium). Extra arguments go to pytest.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/services.sh
export PATH="$PWD/.venv/bin:$PATH"
[ -f .vendor/vulkan.env ] && source .vendor/vulkan.env
export HF_HUB_OFFLINE=1 TRANSFORMERS_OFFLINE=1 MUJOCO_GL=egl
export RECOUPLE_TEST_DATABASE_URL="${RECOUPLE_TEST_DATABASE_URL:-postgresql+psycopg://postgres@127.0.0.1:5432/test}"
export RECOUPLE_TEST_REDIS_URL="${RECOUPLE_TEST_REDIS_URL:-redis://127.0.0.1:6379/15}"
# The services are started above: a test that finds their URL missing fails instead of skipping.
export RECOUPLE_TESTS_REQUIRE_SERVICES=1
echo "== ruff check";  ruff check .
echo "== ruff format"; ruff format --check .
echo "== mypy";        mypy recouple_core recouple server worker experiments
echo "== lint-imports"; lint-imports
echo "== pytest";      pytest "$@"
