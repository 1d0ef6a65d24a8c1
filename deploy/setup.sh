#!/usr/bin/env bash
# Installs everything Physeme needs on Debian 12 and builds it. Idempotent:
# each step is skipped when its inputs have not changed since it last ran
# (stamps under build/stamps), so a second run takes seconds.
#
#   deploy/setup.sh            system packages + venv + Python package + C++ build
#   SKIP_APT=1 deploy/setup.sh  skip the system packages (no root needed)
#
# Environment: PHYSEME_VENV (default .venv), PHYSEME_BUILD_DIR (default build).
set -euo pipefail

root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
venv="${PHYSEME_VENV:-$root/.venv}"
build="${PHYSEME_BUILD_DIR:-$root/build}"
stamps="$build/stamps"
mkdir -p "$stamps"

log() { printf '\033[1m[setup]\033[0m %s\n' "$*" >&2; }
hash_of() { cat "$@" 2>/dev/null | sha256sum | cut -c1-16; }

# --- 1. System packages -------------------------------------------------------
# libopenblas-dev becomes the BLAS alternative: CHOLMOD is ~3.5x slower on
# Debian's default ATLAS. python3-venv/python3-dev for the virtual environment.
apt_packages=(
  build-essential cmake ninja-build pkg-config git
  python3 python3-venv python3-dev
  libeigen3-dev libceres-dev libsuitesparse-dev libopenblas-dev libtbb-dev
  libtet1.5-dev libopenmesh-dev libpcl-dev libmpich-dev libopenexr-dev
  protobuf-compiler libprotobuf-dev libgtest-dev libgmock-dev
  nlohmann-json3-dev
  espeak-ng sox
  postgresql   # the store's tests run against a real server on loopback
  # --- dashboard (orchestrator/web): headless browser of its tests (tests/web) ---
  chromium chromium-driver
)
if [[ "${SKIP_APT:-0}" != 1 ]]; then
  missing=()
  for p in "${apt_packages[@]}"; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
  done
  if ((${#missing[@]})); then
    log "installing system packages: ${missing[*]}"
    sudo_cmd=(); [[ $(id -u) -ne 0 ]] && sudo_cmd=(sudo)
    "${sudo_cmd[@]}" apt-get update -qq
    DEBIAN_FRONTEND=noninteractive "${sudo_cmd[@]}" apt-get install -y -qq --no-install-recommends "${missing[@]}"
  fi
fi

# --- 2. Python virtual environment and the physeme package --------------------
python_bin="${PHYSEME_PYTHON:-python3.11}"
command -v "$python_bin" >/dev/null || python_bin=python3
py_stamp="$stamps/python-$(hash_of orchestrator/pyproject.toml orchestrator/requirements.lock)"
if [[ ! -x "$venv/bin/python" ]]; then
  log "creating virtual environment $venv"
  "$python_bin" -m venv "$venv"
fi
if [[ ! -f "$py_stamp" ]]; then
  log "installing the physeme package and pinned dependencies (first time: a few minutes)"
  "$venv/bin/python" -m pip install -q --upgrade pip
  "$venv/bin/python" -m pip install -q -c orchestrator/requirements.lock -e "orchestrator[dev]"
  rm -f "$stamps"/python-*; touch "$py_stamp"
fi

# --- 3. Protocol classes for Python (pinned grpcio-tools bundles its protoc) --
proto_stamp="$stamps/proto-$(hash_of proto/physeme/v1/*.proto orchestrator/requirements.lock)"
if [[ ! -f "$proto_stamp" || ! -f orchestrator/src/physeme/v1/__init__.py ]]; then
  log "generating Python protocol classes"
  rm -rf orchestrator/src/physeme/v1
  "$venv/bin/python" -m grpc_tools.protoc -I proto --python_out=orchestrator/src \
    --pyi_out=orchestrator/src proto/physeme/v1/*.proto
  printf '"""Generated from proto/physeme/v1 by deploy/setup.sh; do not edit."""\n' \
    > orchestrator/src/physeme/v1/__init__.py
  rm -f "$stamps"/proto-*; touch "$proto_stamp"
fi

# --- 4. C++ workers (Release, Ninja); ninja itself is incremental -------------
if [[ ! -f "$build/workers/build.ninja" ]]; then
  log "configuring the C++ workers"
  cmake -S workers -B "$build/workers" -G Ninja -DCMAKE_BUILD_TYPE=Release >/dev/null
fi
log "building the C++ workers"
ninja -C "$build/workers" --quiet
test -x "$build/workers/physeme-worker"

# --- 5. Dashboard page (orchestrator/web): npm ci, then the esbuild bundle --------
# Bundles three.js & co. into orchestrator/src/physeme/web/static/dist (gitignored),
# served by `physeme serve` at /ui; nothing is fetched at run time.
web="$root/orchestrator/web"
if ! command -v npm >/dev/null && [[ "${SKIP_APT:-0}" != 1 ]]; then
  log "installing Node.js and npm"
  sudo_cmd=(); [[ $(id -u) -ne 0 ]] && sudo_cmd=(sudo)
  DEBIAN_FRONTEND=noninteractive "${sudo_cmd[@]}" apt-get install -y -qq --no-install-recommends nodejs npm
fi
npm_stamp="$stamps/npm-$(hash_of "$web/package.json" "$web/package-lock.json")"
if [[ ! -f "$npm_stamp" || ! -d "$web/node_modules" ]]; then
  log "installing the dashboard's npm packages"
  (cd "$web" && npm ci --no-audit --no-fund --loglevel=error)
  rm -f "$stamps"/npm-*; touch "$npm_stamp"
fi
page_stamp="$stamps/page-$(hash_of "$web/package-lock.json" "$web/build.mjs" "$web"/src/*)"
if [[ ! -f "$page_stamp" || ! -f orchestrator/src/physeme/web/static/dist/index.html ]]; then
  log "building the dashboard page"
  (cd "$web" && node build.mjs)
  rm -f "$stamps"/page-*; touch "$page_stamp"
fi
# --- end of the dashboard block ------------------------------------------------------
log "ready: $venv/bin/physeme, $build/workers/physeme-worker"
