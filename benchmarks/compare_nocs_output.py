"""Bins or regression for the NOCS heads: the same small network trained the same number of steps
on the same views with each output kind, then scored on the same held-out views.

The NOCS authors found 32-bin classification better than regression; MV-ROPE regresses. This
prints, for each kind, the validation error (mean symmetry-aware |NOCS error|, box diagonals) and
the single-view pose scores of the held-out views (RANSAC-Umeyama on ideal depth, the project's
NOCS mAP), so the choice in the README is a measurement.

    python benchmarks/compare_nocs_output.py --data build/nocs-camera --test build/nocs-camera/test
        [--steps 2000] [--input 96x128] [--base-channels 8] [--head-channels 16]

A small network by default, so that both arms train in minutes: it compares the output kinds,
not the shipped network's accuracy.
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path

import torch

from mvrope.objects.nocs_net import NocsNetConfig
from training.nocs_evaluation import single_view_scores
from training.train_nocs import TrainConfig, train


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", nargs="+", required=True, help="training folders (NOCS layout)")
    parser.add_argument("--test", help="held-out views for pose scores (a folder in the NOCS layout)")
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    parser.add_argument("--input", default="96x128", help="network input HxW (small: this compares losses)")
    parser.add_argument("--base-channels", type=int, default=8)
    parser.add_argument("--head-channels", type=int, default=16)
    parser.add_argument("--max-test-views", type=int, default=200)
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    h, w = (int(v) for v in args.input.split("x"))
    base = TrainConfig(steps=args.steps, val_every=args.steps, checkpoint_every=args.steps, val_views=200,
                       warmup_steps=100, workers=0,
                       net=NocsNetConfig(input_height=h, input_width=w, base_channels=args.base_channels,
                                         head_channels=args.head_channels))
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for kind, bins in (("bins (32)", 32), ("regression", 0)):
            config = dataclasses.replace(base, net=dataclasses.replace(base.net, n_bins=bins))
            t0 = time.perf_counter()
            summary = train(args.data, Path(tmp) / f"{bins}.pt", config)
            row = {"kind": kind, "val_l1": summary.val.get("val_l1"), "wall_s": time.perf_counter() - t0}
            if args.test:
                row["scores"] = single_view_scores(Path(tmp) / f"{bins}.pt", args.test,
                                                   max_views=args.max_test_views)["mean"]
            rows.append(row)
            print(row, flush=True)
    print(f"\n{'output':<12} {'val L1':>8} {'IoU50':>6} {'5deg5cm':>8} {'10deg5cm':>9} {'train s':>8}")
    for r in rows:
        s = r.get("scores", {})
        print(f"{r['kind']:<12} {r['val_l1']:8.4f} {s.get('iou50', float('nan')):6.1f} "
              f"{s.get('5deg5cm', float('nan')):8.1f} {s.get('10deg5cm', float('nan')):9.1f} {r['wall_s']:8.0f}")


if __name__ == "__main__":
    main()
