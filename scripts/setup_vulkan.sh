#!/usr/bin/env bash
# Software Vulkan for SAPIEN / ManiSkill on a machine without a GPU (docs/environment.md, "ManiSkill 3").
#
# Debian bookworm's own lavapipe (Mesa 22.3) is too old for SAPIEN 3, so this unpacks Mesa 25's
# lavapipe from bookworm-backports into .vendor/vulkan without installing it system-wide, points
# its ICD JSON at the unpacked library and writes .vendor/vulkan.env (VK_ICD_FILENAMES, plus
# LD_LIBRARY_PATH when libraries the system lacks had to be unpacked too). scripts/test.sh
# sources that file. Idempotent: nothing is done when .vendor/vulkan.env exists and resolves.
# Runs as root (apt-get with a private configuration; dpkg-deb -x).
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

# apt runs here with a private configuration under .vendor/apt: its own sources (a copy of the
# machine's bookworm entries plus bookworm-backports on the same mirror and key), its own package
# lists and cache. Nothing under /etc/apt is changed, and whatever else the machine's sources hold
# (a stale or conflicting backports entry, a disabled third-party list) cannot make it fail.
APT_DIR="$VENDOR/apt"
APT_OPTS=(
  -o "Dir::Etc::SourceList=/dev/null"
  -o "Dir::Etc::SourceParts=$APT_DIR/sources"
  -o "Dir::State::Lists=$APT_DIR/lists"
  -o "Dir::Cache=$APT_DIR/cache"
  -o "APT::Sandbox::User=root"
  -o "Debug::NoLocking=1"
)

# Run a command up to three times, five seconds apart (a mirror's hiccup is not a failure).
with_retries() {
  local try
  for try in 1 2 3; do
    "$@" && return 0
    log "failed (try $try of 3): $*"
    [ "$try" -lt 3 ] && sleep 5
  done
  return 1
}

write_private_sources() {
  rm -rf "$APT_DIR/sources"
  mkdir -p "$APT_DIR/sources" "$APT_DIR/lists/partial" "$APT_DIR/cache/archives/partial"
  local src
  src=$(grep -lrs -E '^Suites:(.* )?bookworm( |$)' /etc/apt/sources.list.d/*.sources | head -n1 || true)
  if [ -n "$src" ]; then
    # deb822: the stanza(s) for bookworm itself (not security), then the same with the suite
    # renamed to bookworm-backports.
    awk -v RS='' -v ORS='\n\n' '/\nSuites:[^\n]*bookworm( |\n|$)/ && !/security/' "$src" \
      >"$APT_DIR/sources/bookworm.sources"
    sed -E 's/^Suites:.*/Suites: bookworm-backports/' "$APT_DIR/sources/bookworm.sources" |
      awk -v RS='' -v ORS='\n\n' 'NR==1' >"$APT_DIR/sources/bookworm-backports.sources"
  elif grep -qsE '^deb .* bookworm( |$)' /etc/apt/sources.list; then
    grep -E '^deb .* bookworm( |$)' /etc/apt/sources.list >"$APT_DIR/sources/bookworm.list"
    sed -E 's/ bookworm( |$)/ bookworm-backports\1/' "$APT_DIR/sources/bookworm.list" | head -n1 \
      >"$APT_DIR/sources/bookworm-backports.list"
  else
    log "no bookworm entry in apt's sources (/etc/apt/sources.list or sources.list.d/*.sources):"
    log "this script expects a Debian bookworm machine"
    return 1
  fi
  log "private apt sources: $(cat "$APT_DIR"/sources/* | grep -cE '^(Suites|deb )') entries in $APT_DIR/sources"
}

# Packages (name=version) that installing the backported driver would newly install: the driver
# itself (also when Debian's older one is installed, as chromium's recommends bring it) and any
# library the system lacks (e.g. libLLVM). Upgrades of installed libraries are
# left out (the final ldd check says whether the installed versions suffice), and so is the
# Vulkan loader: setup.sh installs libvulkan1 and SAPIEN falls back to its own copy.
packages_to_unpack() {
  apt-get "${APT_OPTS[@]}" install -s -qq --no-install-recommends \
    mesa-vulkan-drivers/bookworm-backports |
    sed -nE -e 's/^Inst (mesa-vulkan-drivers) (\[[^]]*\] )?\(([^ ]+) .*/\1=\3/p' \
      -e 's/^Inst ([^ ]+) \(([^ ]+) .*/\1=\2/p' | grep -v '^libvulkan1='
}

unpack_driver() {
  local tmp packages
  tmp=$(mktemp -d)
  packages=$(packages_to_unpack)
  [ -n "$packages" ] || { log "apt found no mesa-vulkan-drivers in bookworm-backports"; exit 1; }
  # shellcheck disable=SC2086
  (cd "$tmp" && with_retries apt-get "${APT_OPTS[@]}" download -qq $packages)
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
write_private_sources
log "apt-get update (private lists in $APT_DIR)"
with_retries apt-get "${APT_OPTS[@]}" update -qq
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
