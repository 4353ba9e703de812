#!/usr/bin/env bash
# Refresh constraints.txt, the versions every fresh machine installs (`make lock`).
# Resolves the newest versions that pyproject.toml's ranges allow, in a throw-away venv,
# and writes them pinned. Before committing the new file, run `make test` on it: setup
# reinstalls .venv from the new pins, and the lock is only good once the suite passes.
set -euo pipefail
cd "$(dirname "$0")/.."
PY="${PYTHON:-python3}"
tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT
echo "lock: resolving in a fresh venv ($tmp)"
"$PY" -m venv "$tmp/venv"
pip=("$tmp/venv/bin/python" -m pip)
export PYTHONWARNINGS=ignore  # build-backend deprecation pages; errors still fail the step
"${pip[@]}" install -q --upgrade pip 2>&1 | grep -v "^WARNING: Location '" || true
"${pip[@]}" install -q "torch==2.13.0" 2>&1 | grep -v "^WARNING: Location '" || true
"${pip[@]}" install -q ".[dev]" 2>&1 | grep -v "^WARNING: Location '" || true
"${pip[@]}" check
{
  echo "# Pinned versions for scripts/setup.sh (pip install -c constraints.txt)."
  echo "# Written by \`make lock\` ($(date -u +%Y-%m-%d), $("$tmp/venv/bin/python" --version), $(uname -m));"
  echo "# refresh with \`make lock\`, then commit only after \`make test\` passes on it."
  "${pip[@]}" freeze --exclude-editable | grep -v -i '^coopsar[= @]' | sed -E 's/^(torch==[^+]+)\+.*/\1/'
} > constraints.txt
echo "lock: wrote constraints.txt ($(grep -c '==' constraints.txt) pins); now run: make test"
