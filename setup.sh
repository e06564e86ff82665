#!/usr/bin/env bash
# Set up sparsedff on a fresh Debian 12 machine with Python 3.11, then run a command in the
# project's virtual environment (.venv/ in this checkout). Idempotent: a second run only checks.
#
#   ./setup.sh                      set up only
#   ./setup.sh sparsedff demo       set up, then run the main job
#   ./setup.sh pytest               set up, then run the whole test suite
set -euo pipefail
cd "$(dirname "$0")"

# Debian packages: libusb for open3d, Mesa EGL for headless MuJoCo rendering; for the tests
# also headless Chromium (the HTML reports are checked in a real browser).
debs=(libusb-1.0-0 libegl1 libegl-mesa0 libgl1-mesa-dri libopengl0)
if [ "${1:-}" = "pytest" ]; then debs+=(chromium); fi
missing=()
for p in "${debs[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
  echo "setup: installing Debian packages: ${missing[*]}" >&2
  sudo=""; [ "$(id -u)" -eq 0 ] || sudo="sudo"
  $sudo apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
fi

python=${PYTHON:-python3.11}
if [ ! -x .venv/bin/python ]; then
  echo "setup: creating .venv with $python" >&2
  "$python" -m venv .venv
fi

# torch first, the CPU build pinned, so that no dependency can pull a CUDA build.
stamp=.venv/.sparsedff-installed
want=$(sha256sum pyproject.toml | cut -d' ' -f1)
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
  echo "setup: installing pinned Python packages into .venv" >&2
  .venv/bin/python -m pip install -q --disable-pip-version-check torch==2.13.0
  .venv/bin/python -m pip install -q --disable-pip-version-check -e '.[test]'
  # The Inspire hand and the Panda gripper are robosuite's assets (MIT). Only its files are
  # read, so its own dependencies (numba, mink, qpsolvers, opencv-python, pynput) are not
  # installed and the pinned stack stays as it is.
  .venv/bin/python -m pip install -q --disable-pip-version-check --no-deps robosuite==1.5.2
  .venv/bin/python -c "import torch, mujoco, open3d, sparsedff" >/dev/null
  echo "$want" > "$stamp"
fi

if [ $# -gt 0 ]; then
  cmd=$1; shift
  export MUJOCO_GL=${MUJOCO_GL:-egl}
  exec ".venv/bin/$cmd" "$@"
fi
