#!/usr/bin/env bash
# One-time setup: the system library headless rendering needs, then .venv with the package.
set -euo pipefail
cd "$(dirname "$0")/.."

have_lib() { ldconfig -p 2>/dev/null | grep -q "$1"; }
# Headless MuJoCo rendering uses EGL on Mesa's software renderer (no GPU, no display).
if ! have_lib libEGL_mesa.so.0 || ! have_lib libGL.so.1; then
    echo "setup: installing Mesa EGL (headless rendering) with apt-get"
    SUDO=""
    [ "$(id -u)" -eq 0 ] || SUDO="sudo"
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq libegl1 libegl-mesa0 libgl1 libgl1-mesa-dri >/dev/null
fi

if [ ! -x .venv/bin/python ]; then
    python3 -m venv .venv
fi
.venv/bin/python -m pip install -q --upgrade pip
# torch first and pinned, so nothing later resolves a CUDA build by accident.
.venv/bin/python -m pip install -q "torch==2.13.0"
.venv/bin/python -m pip install -q -e ".[dev]"
echo "setup: done"
