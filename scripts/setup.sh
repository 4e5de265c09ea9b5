#!/usr/bin/env bash
# Make the project runnable on a fresh machine: system libraries, then .venv with the pinned packages.
# Quick when nothing changed: each step is skipped once its stamp is newer than its inputs.
set -euo pipefail
cd "$(dirname "$0")/.."
extras="${1:-dev}"

if ! ldconfig -p | grep -q 'libOSMesa\.so'; then
  if [ "$(id -u)" -eq 0 ]; then
    echo "installing libosmesa6 (headless OpenGL for the camera renderer)"
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libosmesa6 >/dev/null
  else
    echo "the camera renderer needs OSMesa; run: sudo apt-get update && sudo apt-get install -y libosmesa6" >&2
    exit 1
  fi
fi

if [ ! -x .venv/bin/python ]; then
  python3.11 -m venv .venv 2>/dev/null || python3 -m venv .venv
fi
stamp=".venv/.installed-${extras//,/-}"
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ] || [ setup.py -nt "$stamp" ] ||
  [ stack/bus/_fastpath.c -nt "$stamp" ]; then
  .venv/bin/python -m pip install -q --upgrade pip
  # Also compiles the bus codecs' C part (setup.py); without a C compiler they run in Python.
  .venv/bin/python -m pip install -q -e ".[${extras}]"
  touch "$stamp"
fi
if ! .venv/bin/python -c "import stack.bus._fastpath" 2>/dev/null; then
  echo "warning: the bus codecs' C part did not build (no C compiler or Python headers?); they run" \
    "in Python, slower per sample. Install gcc and python3-dev, then: touch setup.py && $0 $extras" >&2
fi
