#!/usr/bin/env bash
# Start the annotation service on SQLite with the demo project (Meta-World push episodes,
# rendered to video before the page opens), then print the page's address and a token.
# Override with RECOUPLE_DATA_DIR, RECOUPLE_HOST, RECOUPLE_PORT (and any RECOUPLE_* setting).
set -euo pipefail
cd "$(dirname "$0")/.."
[ -f .vendor/vulkan.env ] && source .vendor/vulkan.env
export HF_HUB_OFFLINE=1 TRANSFORMERS_OFFLINE=1 MUJOCO_GL="${MUJOCO_GL:-egl}"
export RECOUPLE_DATA_DIR="${RECOUPLE_DATA_DIR:-$PWD/data/studio}"
exec .venv/bin/python -m recouple.cli serve --demo --worker \
  --host "${RECOUPLE_HOST:-127.0.0.1}" --port "${RECOUPLE_PORT:-8000}"
