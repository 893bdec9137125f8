"""``mvrope eval-pose RESULTS_DIR``: NOCS mAP of a folder of result pickles (official NOCS rules)."""

from __future__ import annotations

import argparse
import json
import logging

from mvrope.eval.iou3d import IOU_MODES
from mvrope.eval.nocs_eval import TABLE_KEYS, NocsEvaluation, evaluate_nocs
from mvrope.io.atomic import write_output_file
from mvrope.io.nocs_results import load_results_dir
from mvrope.types import CATEGORIES

log = logging.getLogger(__name__)


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "eval-pose", help="NOCS mAP (3D IoU 25/50/75, 5/10 deg x 2/5 cm) of result pickles",
        description=__doc__)
    p.add_argument("results_dir", metavar="RESULTS_DIR", help="folder of *.pkl in the NOCS results format")
    p.add_argument("--json", metavar="FILE", help="write {mean, per_class} in percent")
    p.add_argument("--iou", choices=IOU_MODES, default="official",
                   help="3D IoU: official (the NOCS code, as published tables), aabb (per-axis "
                        "fix), oriented (exact box IoU); default official")
    p.add_argument("--plot", metavar="FILE.png", help="write AP curves over IoU, rotation, translation")
    p.set_defaults(func=run)


def format_table(evaluation: NocsEvaluation) -> str:
    """The summary as a fixed-width text table (percent)."""
    summary = evaluation.summary()
    header = f"{'class':<8} {'n_gt':>6} " + " ".join(f"{k:>8}" for k in TABLE_KEYS)
    lines = [f"NOCS mAP, {evaluation.n_images} images, IoU mode {evaluation.iou_mode}", header]
    for c, name in enumerate(CATEGORIES):
        row = summary["per_class"][name]
        lines.append(f"{name:<8} {int(evaluation.n_gt[c]):>6} " + " ".join(f"{row[k]:>8.1f}" for k in TABLE_KEYS))
    lines.append(f"{'mean':<8} {int(evaluation.n_gt.sum()):>6} "
                 + " ".join(f"{summary['mean'][k]:>8.1f}" for k in TABLE_KEYS))
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    paths, results = load_results_dir(args.results_dir)
    log.info("evaluating %d result files from %s", len(paths), args.results_dir)
    evaluation = evaluate_nocs(results, iou_mode=args.iou)
    report = dict(evaluation.summary(), iou_mode=evaluation.iou_mode, n_images=evaluation.n_images,
                  n_gt={name: int(n) for name, n in zip(CATEGORIES, evaluation.n_gt)})
    png = None
    if args.plot:
        from mvrope.eval.plots import nocs_ap_curves_png
        png = nocs_ap_curves_png(evaluation)
    print(format_table(evaluation))
    if args.json:
        write_output_file(args.json, json.dumps(report, indent=2) + "\n")
    if png is not None:
        write_output_file(args.plot, png)
    return 0
