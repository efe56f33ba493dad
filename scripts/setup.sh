#!/usr/bin/env bash
# One-time (idempotent) set-up of a fresh machine: Debian packages, the software Vulkan driver
# for ManiSkill, and the project's virtual environment in .venv. Re-running is cheap: each step
# is skipped when its result is already there.
set -euo pipefail
cd "$(dirname "$0")/.."

log() { printf '\033[1m[setup]\033[0m %s\n' "$*"; }

apt_install() {
  local missing=()
  for pkg in "$@"; do dpkg -s "$pkg" >/dev/null 2>&1 || missing+=("$pkg"); done
  if [ ${#missing[@]} -gt 0 ]; then
    log "apt-get install ${missing[*]}"
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq
    apt-get install -y -qq "${missing[@]}" >/dev/null
  fi
}

# Chromium for the browser tests; EGL/OSMesa for MuJoCo rendering; Vulkan loader for SAPIEN.
apt_install chromium chromium-driver libegl1 libgl1 libvulkan1 ffmpeg

if [ -f scripts/setup_vulkan.sh ]; then
  bash scripts/setup_vulkan.sh
fi

stamp=.venv/.setup-stamp
want=$(cat pyproject.toml scripts/setup.sh | sha256sum | cut -d' ' -f1)
if [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want" ]; then
  log "virtual environment up to date"
  exit 0
fi

if [ ! -x .venv/bin/python ]; then
  log "creating .venv"
  python3.11 -m venv .venv 2>/dev/null || python3 -m venv .venv
fi
PIP=".venv/bin/pip --disable-pip-version-check -q"
$PIP install --upgrade pip wheel setuptools
# The CPU wheel first: a bare "torch" requirement would fetch a multi-GB CUDA build.
$PIP install torch==2.13.0
log "installing the project and its extras"
$PIP install -e ".[server,worker,sim,offline,dev]"
# mani-skill depends on opencv-python, which shares the cv2 folder with the headless build we
# want: keep only opencv-python-headless.
if .venv/bin/pip show opencv-python >/dev/null 2>&1; then
  $PIP uninstall -y opencv-python
  $PIP install --force-reinstall --no-deps "opencv-python-headless>=4.9"
fi
echo "$want" > "$stamp"
log "done"
