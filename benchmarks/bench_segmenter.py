"""The instance segmenter's figures (issue 13): mask AP on held-out generated views, and what the
predicted masks cost the single-view poses.

On the test split of a CAMERA-style set (other scene seeds and object instances than training):

1. mask AP50 and AP (IoU 0.5:0.95) with pycocotools' COCOeval (segm), overall and AP50 per
   category, of the checkpoint's segmentation head (instances cut by contours and the view's depth
   edges; :mod:`mvrope.objects.instance_segmenter`). Ground truth: every instance of a NOCS class
   with at least 64 pixels (the training's own floor); distractors are background.
2. single-view NOCS mAP (IoU50, 5deg5cm, 10deg5cm, ...) of the same views with predicted masks and,
   as the baseline in the same run, with the ground-truth masks;
3. the time of one ``segment_and_predict`` per view (median), and of ``predict`` on ground-truth
   masks, on this CPU (say whether anything else ran).

    python benchmarks/bench_segmenter.py [--checkpoint CKPT] [--test DIR] [--views N] [--json F]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from mvrope.eval.mask_ap import MaskAP
from mvrope.eval.nocs_eval import TABLE_KEYS, evaluate_nocs
from mvrope.io.readers.nocs_dataset import read_nocs_mask, read_nocs_meta
from mvrope.objects.nocs_predictor import NocsPredictor
from training.nocs_dataset import MIN_INSTANCE_PIXELS, find_views
from training.nocs_evaluation import score_view


def ground_truth_instances(view) -> tuple[list[np.ndarray], list[int]]:
    mask = read_nocs_mask(view.path("mask.png"))
    masks, classes = [], []
    for row in read_nocs_meta(view.path("meta.txt")):
        inst = mask == row.inst_id
        if row.class_id > 0 and inst.sum() >= MIN_INSTANCE_PIXELS:
            masks.append(inst)
            classes.append(row.class_id)
    return masks, classes


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", default=None, help="checkpoint (default: the shipped one)")
    parser.add_argument("--test", default="build/nocs-camera-20k/test", help="test split folder")
    parser.add_argument("--views", type=int, default=400, help="views to score (400)")
    parser.add_argument("--json", default=None, help="write the figures here")
    args = parser.parse_args()

    predictor = NocsPredictor.load(args.checkpoint)
    if not predictor.can_segment:
        raise SystemExit(f"{predictor.source}: this checkpoint has no segmentation head")
    views = [v for v in find_views(args.test) if v.path("gt.pkl").is_file()][: args.views]
    ap = MaskAP()
    predicted_results, gt_mask_results, segment_s, predict_s = [], [], [], []
    rng_a, rng_b = np.random.default_rng(0), np.random.default_rng(0)
    start = time.perf_counter()
    for n, view in enumerate(views, start=1):
        scored = score_view(view, predictor, rng_a, segment=True)
        seg = scored.segmentation
        gt_masks, gt_classes = ground_truth_instances(view)
        ap.add(gt_masks, gt_classes, [seg.mask == i for i in seg.instance_ids], seg.class_ids, seg.scores)
        predicted_results.append(scored.result)
        segment_s.append(scored.predict_s)
        baseline = score_view(view, predictor, rng_b)
        gt_mask_results.append(baseline.result)
        predict_s.append(baseline.predict_s)
        if n % 50 == 0:
            print(f"  {n}/{len(views)} views, {time.perf_counter() - start:.0f} s", flush=True)
    masks = ap.summary()
    with_predicted = evaluate_nocs(predicted_results).summary()
    with_gt = evaluate_nocs(gt_mask_results).summary()
    print(f"\ncheckpoint {predictor.source}, {len(views)} test views of {args.test}")
    print(f"mask AP50 {masks['ap50']:.1f}, AP (0.5:0.95) {masks['ap']:.1f} "
          f"({masks['n_gt']} ground-truth instances, {masks['n_pred']} predicted)")
    print("mask AP50 per class: " + ", ".join(f"{k} {v:.1f}" for k, v in masks["per_class"].items()))
    print(f"\n{'single view':<24} " + " ".join(f"{k:>8}" for k in TABLE_KEYS))
    for name, summary in (("predicted masks", with_predicted), ("ground-truth masks", with_gt)):
        print(f"{name:<24} " + " ".join(f"{summary['mean'][k]:>8.1f}" for k in TABLE_KEYS))
    print(f"\ntime per 640x480 view: segment + NOCS {1000 * np.median(segment_s):.0f} ms median, "
          f"NOCS on given masks {1000 * np.median(predict_s):.0f} ms median")
    if args.json:
        Path(args.json).write_text(json.dumps({
            "checkpoint": predictor.source, "test": str(args.test), "n_views": len(views), "mask_ap": masks,
            "nocs_predicted_masks": with_predicted, "nocs_gt_masks": with_gt,
            "segment_and_predict_ms": 1000 * float(np.median(segment_s)),
            "predict_ms": 1000 * float(np.median(predict_s))}, indent=1))


if __name__ == "__main__":
    main()
