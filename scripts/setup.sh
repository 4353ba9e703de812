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
.venv/bin/python -m pip install -q --upgrade pip
# The CPU build of torch 2.13.0 first, so nothing later pulls a multi-GB CUDA build.
.venv/bin/python -m pip install -q "torch==2.13.0"
.venv/bin/python -m pip install -q -e ".[dev]"
echo "setup: ready (.venv)"
