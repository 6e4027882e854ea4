#!/usr/bin/env bash
# Create or update the project virtual environment (.venv) from requirements.txt.
# Idempotent: make calls it only when requirements.txt is newer than the last install.
set -euo pipefail
cd "$(dirname "$0")/.."

# Open3D needs libusb at import time; install it from Debian when it is missing.
if ! ldconfig -p | grep -q 'libusb-1.0.so.0'; then
  if [ "$(id -u)" = 0 ]; then
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libusb-1.0-0 libgomp1
  else
    echo "libusb-1.0-0 is missing: install it (sudo apt-get install libusb-1.0-0)" >&2
    exit 1
  fi
fi

PYTHON=${PYTHON:-python3}
[ -x .venv/bin/python ] || "$PYTHON" -m venv .venv
.venv/bin/python -m pip install --quiet --upgrade pip
.venv/bin/python -m pip install --quiet -r requirements.txt
.venv/bin/python -c "import torch, transformers, open3d, onnxruntime" >/dev/null
