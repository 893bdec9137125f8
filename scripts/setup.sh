#!/usr/bin/env bash
# Installs MV-ROPE Sim on a fresh machine: the system libraries for headless OpenGL rendering
# (Mesa's EGL) and the Python package with its dependencies. `--test` adds the test extras;
# `--bench` adds the benchmark-only extra (Open3D, for benchmarks/bench_slam.py) and the
# libusb runtime its wheel links against.
# Usage: bash scripts/setup.sh [--test] [--bench]
set -euo pipefail
cd "$(dirname "$0")/.."

with_test=0
with_bench=0
for arg in "$@"; do
  case "$arg" in
    --test) with_test=1 ;;
    --bench) with_bench=1 ;;
    *) ;;  # other arguments are ignored, as before --bench existed
  esac
done
extras=()
[ "$with_test" = 1 ] && extras+=(test ray view)  # ray: the Ray test of mvrope dataset make --ray; view: the viewer's tests
[ "$with_bench" = 1 ] && extras+=(bench)
extras_spec=""
[ ${#extras[@]} -gt 0 ] && extras_spec="[$(IFS=,; echo "${extras[*]}")]"

# Mesa EGL for headless rendering (pyrender with PYOPENGL_PLATFORM=egl).
packages=(libegl1 libegl-mesa0 libgl1-mesa-dri libgles2 libgbm1)
# open3d's wheel loads libusb-1.0.so.0 at import ("cannot open shared object file" without it).
[ "$with_bench" = 1 ] && packages+=(libusb-1.0-0)
source scripts/apt_missing.sh
install_missing "${packages[@]}"

python3 -m pip install --quiet --disable-pip-version-check -e ".${extras_spec}"
