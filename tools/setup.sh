#!/usr/bin/env bash
# Create or update the project virtual environment (.venv) from requirements.txt.
# Idempotent: make calls it only when requirements.txt is newer than the last install.
set -euo pipefail
cd "$(dirname "$0")/.."

# Debian libraries needed at run time, installed when missing: libusb for Open3D (required at
# import time), and the OpenGL / X11 runtime that pyorbslam3's ORB-SLAM3 and Pangolin link
# (optional: without them ORB-SLAM3 poses are unavailable and their tests skip).
have=$(ldconfig -p)
missing() { ! grep -q "[[:space:]]$1 " <<<"$have"; }
required=()
missing libusb-1.0.so.0 && required+=(libusb-1.0-0 libgomp1)
orbslam=()
for lib_pkg in libOpenGL.so.0:libopengl0 libGLX.so.0:libglx0 libGL.so.1:libgl1 libEGL.so.1:libegl1 \
               libX11.so.6:libx11-6 libXext.so.6:libxext6 libSM.so.6:libsm6 libICE.so.6:libice6; do
  missing "${lib_pkg%%:*}" && orbslam+=("${lib_pkg##*:}")
done
if [ $((${#required[@]} + ${#orbslam[@]})) -gt 0 ]; then
  if [ "$(id -u)" = 0 ]; then
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${required[@]}" "${orbslam[@]}"
  elif [ ${#required[@]} -gt 0 ]; then
    echo "libusb-1.0-0 is missing: install it (sudo apt-get install ${required[*]} ${orbslam[*]})" >&2
    exit 1
  else
    echo "ORB-SLAM3 poses (pyorbslam3) need the Debian libraries ${orbslam[*]}:" \
         "sudo apt-get install ${orbslam[*]} (until then they are unavailable and their tests skip)" >&2
  fi
fi

PYTHON=${PYTHON:-python3}
[ -x .venv/bin/python ] || "$PYTHON" -m venv .venv
.venv/bin/python -m pip install --quiet --upgrade pip
.venv/bin/python -m pip install --quiet -r requirements.txt
.venv/bin/python -c "import torch, transformers, open3d, onnxruntime" >/dev/null
.venv/bin/python -c "import pyorbslam3" >/dev/null 2>&1 ||
  echo "pyorbslam3 does not import: ORB-SLAM3 poses are unavailable (see docs/mapping.md)" >&2
