"""ATE/RPE of one TUM trajectory file against another: read, associate by time (evo's nearest
timestamp within a bound), score (mvrope.eval.trajectory_metrics); and the text report."""

from __future__ import annotations

from mvrope.errors import InputFileError
from mvrope.eval.trajectory_metrics import TrajectoryMetrics, trajectory_metrics
from mvrope.io.tum import DEFAULT_MAX_DIFF_S, associate_timestamps, read_tum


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
    """The metrics as four lines of text (metres, degrees)."""
    def opt(v, fmt):
        return "n/a (path < 1 m)" if v is None else format(v, fmt)
    return "\n".join([
        f"poses associated: {m.n_poses}   alignment: {m.align}   scale: {m.scale:.6f}",
        f"ATE  rmse {m.ate_rmse_m:.6f} m   mean {m.ate_mean_m:.6f} m   median {m.ate_median_m:.6f} m"
        f"   max {m.ate_max_m:.6f} m",
        f"RPE  per frame: {m.rpe_trans_m:.6f} m  {m.rpe_rot_deg:.6f} deg (rmse)",
        f"RPE  per metre: {opt(m.rpe_trans_m_per_m, '.6f')} m  {opt(m.rpe_rot_deg_per_m, '.6f')} deg (rmse)",
    ])
