#!/usr/bin/env bash
# The README's viewer screenshot: `mvrope demo`'s depth run in rerun's viewer, in the layout the
# recording stores (mvrope/viewer/layout.py), rendered headless on the CPU (Xvfb, Mesa's lavapipe
# Vulkan driver) and written to docs/images/viewer_run.png.
#   bash scripts/viewer_screenshot.sh [DEMO_OUT]     (default build/demo; made with `mvrope demo` if missing)
set -euo pipefail
cd "$(dirname "$0")/.."
demo=${1:-build/demo}

packages=(xvfb xauth mesa-vulkan-drivers libvulkan1)
source scripts/apt_missing.sh
install_missing "${packages[@]}"

[ -f "$demo/run-depth/metrics.json" ] || mvrope demo --out "$demo"
rrd="$demo/run-depth.rrd"
mvrope view "$demo/run-depth" --save "$rrd" --no-progress
raw=$(mktemp --suffix .png)
runtime=$(mktemp -d)
# 1600 x 900 logical points; the viewer renders at twice that (its scale factor on Xvfb)
xvfb-run -a -s "-screen 0 1600x1000x24" env WGPU_BACKEND=vulkan XDG_RUNTIME_DIR="$runtime" \
  rerun --window-size 1600x900 --screenshot-to "$raw" "$rrd" > "$runtime/rerun.log" 2>&1 \
  || { tail -5 "$runtime/rerun.log" >&2; exit 1; }
mkdir -p docs/images
python3 - "$raw" docs/images/viewer_run.png <<'PY'
import sys
from PIL import Image
image = Image.open(sys.argv[1]).convert("RGB")
image = image.resize((image.width // 2, image.height // 2), Image.LANCZOS)
image.quantize(colors=256, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE).save(sys.argv[2], optimize=True)
PY
rm -rf "$raw" "$runtime"
echo "viewer_screenshot: wrote docs/images/viewer_run.png"
