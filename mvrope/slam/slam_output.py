"""What the dense SLAM outputs per keyframe besides its pose: full-resolution metric depth and
the relative pose covariance."""

from __future__ import annotations

import numpy as np
from scipy.ndimage import maximum_filter, minimum_filter

from mvrope.slam.grid import Grid
from mvrope.slam.lie import adjoint


def output_depth(inv_depth_grid: np.ndarray, grid: Grid, shape_hw: tuple[int, int], depth_m: np.ndarray | None,
                 consistency_rel: float, smooth_rel: float) -> np.ndarray:
    """(H, W) float32 metric depth (m, 0 = none) of a keyframe from its BA inverse depth (h, w)
    1/m and its sensor (or stereo) depth (H, W) m or None: the sensor's where it agrees with the
    BA depth within ``consistency_rel``, else the BA depth upsampled, except across depth edges
    (where neighbouring cells disagree by more than ``smooth_rel``) and where the BA depth is
    unsupported."""
    H, W = shape_hw
    q = inv_depth_grid
    lin = grid.upsample(q, H, W)
    lo = grid.upsample(minimum_filter(q, size=2, mode="nearest"), H, W)
    hi = grid.upsample(maximum_filter(q, size=2, mode="nearest"), H, W)
    smooth = (hi - lo) <= smooth_rel * lin
    depth_ba = np.where(smooth & (lin > 0), 1.0 / np.maximum(lin, 1e-6), 0.0)
    if depth_m is None:
        return depth_ba.astype(np.float32)
    agree = (depth_m > 0) & (np.abs(depth_m * lin - 1.0) <= consistency_rel)
    agree |= (depth_m > 0) & ~smooth
    return np.where(agree, depth_m, depth_ba).astype(np.float32)


def relative_covariance(cov_free: np.ndarray, k: int, T_cw_prev: np.ndarray, T_cw_cur: np.ndarray) -> np.ndarray:
    """Covariance of T_prev_cur (gtsam Pose3 local coordinates [rot, trans], right perturbation)
    from the joint covariance of the free poses 1..N-1 ((v, w) left perturbations of T_cam_world).

    A left perturbation xi of T_cam_world is the right perturbation -xi of T_world_cam, so
    T_prev_cur perturbs by eta_cur - Ad(T_cur_prev) eta_prev (first order); pose 0 is fixed.
    """
    def block(a, b):
        if a == 0 or b == 0:
            return np.zeros((6, 6))
        return cov_free[6 * (a - 1):6 * a, 6 * (b - 1):6 * b]

    joint = np.block([[block(k - 1, k - 1), block(k - 1, k)], [block(k, k - 1), block(k, k)]])
    T_cur_prev = T_cw_cur @ np.linalg.inv(T_cw_prev)
    J = np.hstack([-adjoint(T_cur_prev), np.eye(6)])
    cov_vw = J @ joint @ J.T
    perm = [3, 4, 5, 0, 1, 2]
    return cov_vw[np.ix_(perm, perm)]
