"""``mvrope eval-traj EST.txt GT.txt``: ATE and RPE of a TUM trajectory against ground truth (as evo)."""

from __future__ import annotations

import argparse
import json

from mvrope.eval.trajectory_metrics import ALIGN_MODES
from mvrope.io.atomic import write_output_file
from mvrope.io.tum import DEFAULT_MAX_DIFF_S


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "eval-traj", help="ATE/RPE of a TUM trajectory against a reference (agrees with evo)",
        description=__doc__)
    p.add_argument("est", metavar="EST.txt", help="estimated trajectory, TUM format")
    p.add_argument("gt", metavar="GT.txt", help="reference trajectory, TUM format")
    p.add_argument("--json", metavar="FILE", help="write the metrics as JSON")
    p.add_argument("--align", choices=ALIGN_MODES, default="se3",
                   help="Umeyama alignment of the estimate: se3 (default), sim3 (scale unknown), none")
    p.add_argument("--max-diff", type=float, default=DEFAULT_MAX_DIFF_S, metavar="S",
                   help=f"largest timestamp difference of an associated pair, s (default {DEFAULT_MAX_DIFF_S})")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from mvrope.eval.trajectory_files import evaluate_tum_files, format_metrics

    metrics = evaluate_tum_files(args.est, args.gt, args.align, args.max_diff)
    print(format_metrics(metrics))
    if args.json:
        write_output_file(args.json, json.dumps(metrics.to_dict(), indent=2) + "\n")
    return 0
