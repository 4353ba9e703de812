#!/usr/bin/env bash
# Set up coopsar on a fresh machine: OS libraries, a .venv, and the package with its
# dependencies. Idempotent; `make` calls it when .venv is missing or pyproject changed.
#   scripts/setup.sh          runtime (libusb for open3d)
#   scripts/setup.sh --test   also the test tools (Debian's chromium for browser tests)
set -euo pipefail
cd "$(dirname "$0")/.."
want_test=0
[ "${1:-}" = "--test" ] && want_test=1

apt_install() {  # apt_install PKG...: install Debian packages, or say exactly how to
  if [ "$(id -u)" = "0" ] && command -v apt-get >/dev/null; then
    echo "setup: apt-get install -y $*"
    DEBIAN_FRONTEND=noninteractive apt-get install -y -q "$@" >/dev/null 2>&1 || {
      DEBIAN_FRONTEND=noninteractive apt-get update -q >/dev/null &&
      DEBIAN_FRONTEND=noninteractive apt-get install -y -q "$@" >/dev/null; }
  else
    echo "setup: missing OS packages. Run:  sudo apt-get install -y $*" >&2
    exit 1
  fi
}

if ! ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then
  apt_install libusb-1.0-0
fi
if [ "$want_test" = 1 ] && [ ! -x /usr/bin/chromium ]; then
  apt_install chromium
fi

PY="${PYTHON:-python3}"
if ! "$PY" -c 'import sys; sys.exit(sys.version_info < (3, 11))'; then
  echo "setup: coopsar needs Python >= 3.11 (found $("$PY" --version 2>&1)); set PYTHON=..." >&2
  exit 1
fi
if [ ! -x .venv/bin/python ]; then
  echo "setup: creating .venv"
  "$PY" -m venv .venv
fi
# pip's own notes about this machine's unused package locations, and build-backend
# deprecation pages, are not set-up steps: keep them off the console (errors still fail).
export PYTHONWARNINGS=ignore
pip_quiet() {  # pip_quiet ARGS...: pip install, less the per-package location notes
  .venv/bin/python -m pip install -q "$@" 2>&1 | { grep -v "^WARNING: Location '.*' is ignored" || true; }
}
echo "setup: pip (latest)"
pip_quiet --upgrade pip
# The CPU build of torch 2.13.0 first, so nothing later pulls a multi-GB CUDA build.
echo "setup: torch (CPU build)"
pip_quiet -c constraints.txt "torch==2.13.0"
# Every other version comes from constraints.txt, the set the suite last passed with
# (`make lock` refreshes it); pyproject.toml keeps the compatible ranges.
echo "setup: coopsar and its locked dependencies (constraints.txt)"
pip_quiet -c constraints.txt -e ".[dev]"
.venv/bin/python -m pip check -q >/dev/null || { .venv/bin/python -m pip check; exit 1; }
# The planner's numba kernels compile once per machine into their disk cache (about 10 s),
# here rather than inside the first mission's first plan.
echo "setup: compiling the planner's kernels"
.venv/bin/python -c "from gcs.allocation.ruin_recreate import warm_up; warm_up()"
echo "setup: ready (.venv)"
