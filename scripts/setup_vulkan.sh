#!/usr/bin/env bash
# Software Vulkan for SAPIEN / ManiSkill on a machine without a GPU (ENVIRONMENT.md, "ManiSkill 3").
#
# Debian bookworm's own lavapipe (Mesa 22.3) is too old for SAPIEN 3, so this unpacks Mesa 25's
# lavapipe from bookworm-backports into .vendor/vulkan without installing it system-wide, points
# its ICD JSON at the unpacked library and writes .vendor/vulkan.env (VK_ICD_FILENAMES, plus
# LD_LIBRARY_PATH when libraries the system lacks had to be unpacked too). scripts/test.sh
# sources that file. Idempotent: nothing is done when .vendor/vulkan.env exists and resolves.
# Runs as root (apt sources, apt-get update).
set -euo pipefail
cd "$(dirname "$0")/.."

log() { printf '\033[1m[setup_vulkan]\033[0m %s\n' "$*"; }

VENDOR="$PWD/.vendor"
ROOT="$VENDOR/vulkan"
ENV_FILE="$VENDOR/vulkan.env"
ICD_REL="usr/share/vulkan/icd.d/lvp_icd.json"
LIB_REL="usr/lib/x86_64-linux-gnu"
BPO_LIST=/etc/apt/sources.list.d/bookworm-backports.sources

# True when the ICD named by a vulkan.env exists and its library resolves every dependency.
env_works() {
  [ -f "$ENV_FILE" ] || return 1
  local icd lib
  icd=$(
    # shellcheck disable=SC1090
    source "$ENV_FILE"
    printf '%s' "${VK_ICD_FILENAMES:-}"
  )
  [ -f "$icd" ] || return 1
  lib=$(python3 -c 'import json,sys; print(json.load(open(sys.argv[1]))["ICD"]["library_path"])' "$icd")
  [ -f "$lib" ] || return 1
  # shellcheck disable=SC1090
  ! (source "$ENV_FILE" && ldd "$lib" | grep -q 'not found')
}

# Add bookworm-backports as a copy of the machine's main Debian entry (same URIs and key).
add_backports_source() {
  if grep -rqs 'bookworm-backports' /etc/apt/sources.list /etc/apt/sources.list.d/; then
    return 0
  fi
  local src
  src=$(grep -lrs -E '^Suites:.*\bbookworm\b' /etc/apt/sources.list.d/*.sources | head -n1 || true)
  if [ -n "$src" ]; then
    log "adding bookworm-backports (copy of the entry in $src)"
    awk -v RS='' -v ORS='\n\n' '/\nSuites:[^\n]*bookworm( |\n|$)/ && !/security/' "$src" |
      sed -E 's/^Suites:.*/Suites: bookworm-backports/' | awk -v RS='' -v ORS='\n\n' 'NR==1' >"$BPO_LIST"
  else
    log "no deb822 bookworm entry under /etc/apt/sources.list.d: add bookworm-backports to apt's"
    log "sources by hand (same mirror as bookworm), then run this script again"
    return 1
  fi
}

# Packages (name=version) that installing the backported driver would newly install: the driver
# itself and any library the system lacks (e.g. libLLVM). Upgrades of installed libraries are
# left out (the final ldd check says whether the installed versions suffice), and so is the
# Vulkan loader: setup.sh installs libvulkan1 and SAPIEN falls back to its own copy.
packages_to_unpack() {
  apt-get install -s -qq --no-install-recommends mesa-vulkan-drivers/bookworm-backports |
    sed -nE 's/^Inst ([^ ]+) \(([^ ]+) .*/\1=\2/p' | grep -v '^libvulkan1='
}

unpack_driver() {
  local tmp
  tmp=$(mktemp -d)
  chmod 755 "$tmp"
  id _apt >/dev/null 2>&1 && chown _apt "$tmp"
  local packages
  packages=$(packages_to_unpack)
  # shellcheck disable=SC2086
  (cd "$tmp" && apt-get download -qq $packages)
  rm -rf "$ROOT.tmp"
  mkdir -p "$ROOT.tmp"
  printf '%s\n' $packages >"$ROOT.tmp/PACKAGES"
  local deb
  for deb in "$tmp"/*.deb; do
    log "unpacking $(basename "$deb")"
    dpkg-deb -x "$deb" "$ROOT.tmp"
  done
  rm -rf "$tmp" "$ROOT"
  mv "$ROOT.tmp" "$ROOT"
}

write_env() {
  local icd="$ROOT/$ICD_REL" lib="$ROOT/$LIB_REL/libvulkan_lvp.so"
  [ -f "$lib" ] || { log "no libvulkan_lvp.so in the unpacked driver"; exit 1; }
  python3 - "$icd" "$lib" <<'EOF'
import json, sys
path, lib = sys.argv[1:]
with open(path) as fh:
    icd = json.load(fh)
icd["ICD"]["library_path"] = lib
with open(path, "w") as fh:
    json.dump(icd, fh, indent=4)
EOF
  {
    echo "export VK_ICD_FILENAMES=$icd"
    # Only when libraries other than the driver were unpacked (e.g. a missing libLLVM).
    if grep -qv '^mesa-vulkan-drivers=' "$ROOT/PACKAGES"; then
      echo "export LD_LIBRARY_PATH=$ROOT/$LIB_REL\${LD_LIBRARY_PATH:+:\$LD_LIBRARY_PATH}"
    fi
  } >"$ENV_FILE"
}

if env_works; then
  log "software Vulkan already set up ($ENV_FILE)"
  exit 0
fi
add_backports_source
log "apt-get update"
apt-get update -qq
unpack_driver
write_env
if ! env_works; then
  # shellcheck disable=SC1090
  source "$ENV_FILE"
  ldd "$ROOT/$LIB_REL/libvulkan_lvp.so" | grep 'not found' >&2
  log "the unpacked driver does not resolve all its libraries"
  exit 1
fi
log "done: $(cat "$ENV_FILE")"
