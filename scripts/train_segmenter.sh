#!/usr/bin/env bash
# Gives the shipped NOCS predictor its instance-segmentation head: the 20,000-image CAMERA-style set
# from seed 0 (its first 8,000 images are scripts/train_predictor.sh's), then the whole network
# fine-tuned from the shipped checkpoint with a fresh head (--init adds one where the checkpoint has
# none), NOCS and segmentation losses together. Both steps resume: the data set skips complete scene
# folders, training continues from build/nocs_train_seg.pt when it exists. Run it in the background:
#   nohup bash scripts/train_segmenter.sh > build/train_seg.log 2>&1 &
# Then score and ship: python benchmarks/bench_segmenter.py --checkpoint build/nocs_train_seg.pt
#                      python benchmarks/bench_nocs_predictor.py --checkpoint build/nocs_train_seg.pt
#                      python -m training.ship build/nocs_train_seg.pt
set -euo pipefail
cd "$(dirname "$0")/.."
images=${IMAGES:-20000}
steps=${STEPS:-4500}
data=build/nocs-camera-20k
ckpt=build/nocs_train_seg.pt
shipped=mvrope/objects/weights/nocs_predictor.pt
mkdir -p build
mvrope dataset make --kind camera --out "$data" --images "$images" --seed 0 --no-progress
if [ -f "$ckpt" ]; then
  exec mvrope train --data "$data" --out "$ckpt" --steps "$steps" --resume
fi
exec mvrope train --data "$data" --out "$ckpt" --init "$shipped" --lr 5e-4 --steps "$steps" --segmentation-channels 24
