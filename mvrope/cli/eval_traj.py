"""``mvrope eval-traj EST.txt GT.txt``: ATE and RPE of a TUM trajectory against ground truth (as evo)."""

from __future__ import annotations

import argparse
import json

from mvrope.errors import InputFileError
from mvrope.eval.trajectory_metrics import ALIGN_MODES, TrajectoryMetrics, trajectory_metrics
from mvrope.io.atomic import write_output_file
from mvrope.io.tum import DEFAULT_MAX_DIFF_S, associate_timestamps, read_tum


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


def evaluate_tum_files(est_path, gt_path, align: str = "se3",
                       max_diff_s: float = DEFAULT_MAX_DIFF_S) -> TrajectoryMetrics:
    """Read, associate (evo's nearest time) and score two TUM files; bad input -> InputFileError."""
    est, ref = read_tum(est_path), read_tum(gt_path)
    i_est, i_ref = associate_timestamps(est.timestamps_s, ref.timestamps_s, max_diff_s)
    if i_est.size == 0:
        raise InputFileError(est_path, f"no timestamp within {max_diff_s} s of one in {gt_path}")
    try:
        return trajectory_metrics(ref.subset(i_ref).T_world_body, est.subset(i_est).T_world_body, align)
    except ValueError as exc:
        raise InputFileError(est_path, f"{i_est.size} poses associated with {gt_path}: {exc}") from None


def format_metrics(m: TrajectoryMetrics) -> str:
    def opt(v, fmt):
        return "n/a (path < 1 m)" if v is None else format(v, fmt)
    return "\n".join([
        f"poses associated: {m.n_poses}   alignment: {m.align}   scale: {m.scale:.6f}",
        f"ATE  rmse {m.ate_rmse_m:.6f} m   mean {m.ate_mean_m:.6f} m   median {m.ate_median_m:.6f} m"
        f"   max {m.ate_max_m:.6f} m",
        f"RPE  per frame: {m.rpe_trans_m:.6f} m  {m.rpe_rot_deg:.6f} deg (rmse)",
        f"RPE  per metre: {opt(m.rpe_trans_m_per_m, '.6f')} m  {opt(m.rpe_rot_deg_per_m, '.6f')} deg (rmse)",
    ])


def run(args: argparse.Namespace) -> int:
    metrics = evaluate_tum_files(args.est, args.gt, args.align, args.max_diff)
    print(format_metrics(metrics))
    if args.json:
        write_output_file(args.json, json.dumps(metrics.to_dict(), indent=2) + "\n")
    return 0
