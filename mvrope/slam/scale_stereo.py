"""The stereo scale factor: each keyframe's left-to-right correspondence for the fixed-extrinsic terms.

Paper Sec. III-A, eq. (2): E = E_r + sum_i ||P_ii' - Pi(tau(T_c'c, Pi^-1(d_i)))||^2. The right
camera's extrinsic is fixed, so these terms touch only the depths (DROID-SLAM's stereo edge
(i, i), with the true baseline instead of its hard-coded 0.1). The pair must be rectified with
equal intrinsics (T_left_right a pure translation along x). P_ii' comes from the keyframe's dense
stereo depth (:mod:`mvrope.slam.stereo_depth`). It is pooled to the grid the way the depth factor
pools sensor depth (:func:`mvrope.slam.scale_depth.depth_prior`): a cell lands at
u - (f b / 8) / z in the right image. The full-resolution depth is the keyframe's output depth.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mvrope.errors import MvropeError
from mvrope.slam.grid import Grid
from mvrope.slam.scale_depth import DepthPriorConfig, depth_prior
from mvrope.slam.stereo_depth import StereoDepthConfig, stereo_depth

RECTIFIED_TOL = 1e-6
"""T_left_right must be a pure translation along x (rectified pair), to round-off."""


class StereoSetupError(MvropeError):
    """The stereo pair is not rectified with a baseline along x."""


@dataclass(frozen=True)
class StereoKeyframe:
    """A keyframe's stereo measurement.

    target_uv : (M, 2) grid px where each cell lands in the right image; weight : (M,) confidence
    in [0, 1] (0 = no measurement); inv_depth : (M,) 1/m, the pooled stereo inverse depth (0 where
    none), the initial BA depth; depth_m : (H, W) float32 full-resolution stereo depth (m), 0 where
    invalid.
    """

    target_uv: np.ndarray
    weight: np.ndarray
    inv_depth: np.ndarray
    depth_m: np.ndarray


def baseline_m(T_right_left: np.ndarray) -> float:
    """Baseline (m) of a rectified pair: the right camera sits at +x of the left one."""
    R, t = T_right_left[:3, :3], T_right_left[:3, 3]
    if np.abs(R - np.eye(3)).max() > RECTIFIED_TOL or abs(t[1]) > RECTIFIED_TOL or abs(t[2]) > RECTIFIED_TOL:
        raise StereoSetupError(f"stereo extrinsic is not a rectified x baseline: T_right_left = {T_right_left.tolist()}")
    return float(-t[0])


def stereo_keyframe(rgb_left: np.ndarray, rgb_right: np.ndarray, K: np.ndarray, grid: Grid,
                    T_right_left: np.ndarray, depth_config: DepthPriorConfig = DepthPriorConfig(),
                    stereo_config: StereoDepthConfig = StereoDepthConfig()) -> StereoKeyframe:
    """Dense stereo depth of a keyframe and its pooled right-image targets (see the module docstring)."""
    b = baseline_m(T_right_left)
    depth = stereo_depth(rgb_left, rgb_right, float(K[0, 0]), b, stereo_config).depth_m
    pooled = depth_prior(depth, grid, depth_config)
    q = pooled.inv_depth
    target = grid.uv().copy()
    target[..., 0] -= grid.fx * b * q           # rectified: the right camera sees the cell b f q px to the left
    weight = (pooled.info > 0).astype(np.float64)
    return StereoKeyframe(target.reshape(-1, 2), weight.reshape(-1), q.reshape(-1), depth)

