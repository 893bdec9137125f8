"""``python -m training.ship CKPT [--scores FILE.json | --segmenter-bench FILE.json]``: make CKPT the
package's NOCS predictor (mvrope/objects/weights/nocs_predictor.pt), compacted by
:func:`training.train_nocs.ship_checkpoint`, with the benchmark's scores in its info: a JSON file
of ``{"single_view": {...}, ...}``, or the ``--json`` output of benchmarks/bench_segmenter.py,
whose figures are stored under the same names."""

from __future__ import annotations

import argparse
import json
import sys

from mvrope.errors import MvropeError
from mvrope.objects.nocs_checkpoint import shipped_checkpoint_path
from training.train_nocs import ship_checkpoint


def scores_from_segmenter_bench(bench: dict) -> dict:
    """The checkpoint-info scores from benchmarks/bench_segmenter.py's --json output: single view
    on ground-truth masks (mean and per class), on predicted masks, the mask AP, the views."""
    try:
        return {"single_view": bench["nocs_gt_masks"]["mean"],
                "single_view_per_class": bench["nocs_gt_masks"]["per_class"],
                "single_view_predicted_masks": bench["nocs_predicted_masks"]["mean"], "mask_ap": bench["mask_ap"],
                "n_views": bench["n_views"], "test": f"{bench.get('test', '?')} ({bench['n_views']} views)"}
    except (KeyError, TypeError) as exc:
        raise ValueError(f"not a bench_segmenter.py --json output (no {exc})") from None


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint", help="a training checkpoint (mvrope train --out)")
    source = parser.add_mutually_exclusive_group()
    source.add_argument("--scores", help="JSON file of measured scores to store in the checkpoint's info")
    source.add_argument("--segmenter-bench", metavar="FILE.json",
                        help="benchmarks/bench_segmenter.py --json output: its scores go in the info")
    parser.add_argument("--dest", default=str(shipped_checkpoint_path()), help="where to write (the package's file)")
    args = parser.parse_args(argv)
    try:
        scores = json.loads(open(args.scores).read()) if args.scores else None
        if args.segmenter_bench:
            scores = scores_from_segmenter_bench(json.loads(open(args.segmenter_bench).read()))
        ship_checkpoint(args.checkpoint, args.dest, scores)
    except (MvropeError, OSError, ValueError) as exc:
        print(f"training.ship: error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {args.dest}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
