#!/usr/bin/env bash
# Makes (or continues) the shipped NOCS predictor: the CAMERA-style training set from seed 0, then
# training with the repository's defaults. Both steps resume: the data set skips complete scene
# folders, training continues from build/nocs_train.pt, or on a fresh machine from the training
# state inside the shipped checkpoint (FROM_SCRATCH=1 starts over). Run it in the background:
#   nohup bash scripts/train_predictor.sh > build/train.log 2>&1 &
# Then score and ship: python benchmarks/bench_nocs_predictor.py --checkpoint build/nocs_train.pt
#                      python -m training.ship build/nocs_train.pt
set -euo pipefail
cd "$(dirname "$0")/.."
images=${IMAGES:-8000}
steps=${STEPS:-30000}
data=build/nocs-camera
ckpt=build/nocs_train.pt
shipped=mvrope/objects/weights/nocs_predictor.pt
mkdir -p build
mvrope dataset make --kind camera --out "$data" --images "$images" --seed 0 --no-progress
if [ ! -f "$ckpt" ] && [ "${FROM_SCRATCH:-0}" != 1 ] && [ -f "$shipped" ]; then
  cp "$shipped" "$ckpt"
fi
resume=()
[ -f "$ckpt" ] && resume=(--resume)
exec mvrope train --data "$data" --out "$ckpt" --steps "$steps" "${resume[@]}"
