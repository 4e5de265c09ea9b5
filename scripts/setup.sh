#!/usr/bin/env bash
# Make the project runnable on a fresh machine: system libraries, then .venv with the pinned packages.
# Quick when nothing changed: each step is skipped once its stamp is newer than its inputs.
set -euo pipefail
cd "$(dirname "$0")/.."
extras="${1:-dev}"

# ldconfig lives in /sbin, off a non-root user's PATH; grep -c reads all its output, so ldconfig never
# writes into a closed pipe (which pipefail would report as a missing library).
if ! /sbin/ldconfig -p | grep -c 'libOSMesa\.so' >/dev/null; then
  if [ "$(id -u)" -eq 0 ]; then
    echo "installing libosmesa6 (headless OpenGL for the camera renderer)"
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libosmesa6 >/dev/null
  else
    echo "the camera renderer needs OSMesa; run: sudo apt-get update && sudo apt-get install -y libosmesa6" >&2
    exit 1
  fi
fi

# A .venv whose interpreter is gone, is not 3.11 or lacks pip (python3.11-venv missing when it was
# made) is made again; its stamps go with it, so everything is installed again.
venv_works() { .venv/bin/python -c 'import sys, pip; assert sys.version_info[:2] == (3, 11)' 2>/dev/null; }
make_venv() {
  rm -rf .venv
  python="$(command -v python3.11 || command -v python3 || true)"
  [ -n "$python" ] && "$python" -m venv .venv && venv_works
}
if ! venv_works && ! make_venv; then
  if [ "$(id -u)" -eq 0 ]; then
    echo "installing python3.11 and its venv module"
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq python3.11 python3.11-venv >/dev/null
  fi
  if ! make_venv; then
    rm -rf .venv
    echo "needs Python 3.11 with its venv module; run: sudo apt-get install -y python3.11 python3.11-venv" >&2
    exit 1
  fi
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
