"""Motion blur of the colour camera over its exposure (issue 15): sub-frame renders accumulated.

The scene is static, so the blur comes from the camera's motion while the shutter is open. A frame
stamped at time t is exposed over [t - T/2, t + T/2] (T = ``exposure_s``; the pose in
groundtruth.txt is the one at the middle of the exposure). The interval is cut into n equal parts
and the scene rendered at each part's middle along the continuous trajectory; the renders are
averaged in linear light (the renderer encodes sqrt, :data:`RENDER_GAMMA`) and encoded back, which
is the box-filtered image a global-shutter sensor integrates, up to the sampling of the interval.
The frame's image itself is made by :func:`sim.sensors.rolling_shutter.rolling_shutter_color`,
whose zero readout is this global shutter; this module holds the pieces it shares.
n follows the image motion: the largest displacement of the frame's visible points (from its depth)
between the exposure's start and end, divided by ``step_px``, so consecutive sub-frames move the
image by at most about ``step_px`` pixels and the trail has no gaps.
"""

from __future__ import annotations

import math

import numpy as np

from sim.sensors.camera_model import RENDER_GAMMA, linear_from_render

MAX_SUBFRAMES = 64
"""The most sub-frame renders per frame (a 64-pixel smear at 1 px steps)."""
_MOTION_GRID = 16
"""The visible points whose motion sizes the blur: every 16th pixel of the depth map each way."""


def subframe_times(t_mid_s: float, exposure_s: float, n: int) -> np.ndarray:
    """(n,) seconds: the middles of n equal parts of [t - T/2, t + T/2]."""
    return t_mid_s + exposure_s * ((np.arange(n) + 0.5) / n - 0.5)


def _project(T_world_cam: np.ndarray, K: np.ndarray, points_world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """((N, 2) pixels, (N,) in front of the camera) of world points."""
    T_cam_world = np.linalg.inv(T_world_cam)
    p = points_world @ T_cam_world[:3, :3].T + T_cam_world[:3, 3]
    ahead = p[:, 2] > 1e-6
    z = np.where(ahead, p[:, 2], 1.0)
    return np.stack([K[0, 0] * p[:, 0] / z + K[0, 2], K[1, 1] * p[:, 1] / z + K[1, 2]], axis=1), ahead


def max_image_motion_px(T_world_cam_ref: np.ndarray, depth_m: np.ndarray, K: np.ndarray,
                        T_world_cam_a: np.ndarray, T_world_cam_b: np.ndarray) -> float:
    """Largest pixel displacement between poses a and b of the points that the depth map (seen
    from the reference pose, metres, 0 where none) shows, on a 16-pixel grid; 0 when no point has
    depth, inf when a point passes behind a camera."""
    depth = np.asarray(depth_m, dtype=np.float64)[::_MOTION_GRID, ::_MOTION_GRID]
    rows, cols = np.nonzero(np.isfinite(depth) & (depth > 0))
    if rows.size == 0:
        return 0.0
    z = depth[rows, cols]
    u, v = cols * _MOTION_GRID, rows * _MOTION_GRID
    p_ref = np.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z], axis=1)
    p_world = p_ref @ T_world_cam_ref[:3, :3].T + T_world_cam_ref[:3, 3]
    uv_a, ahead_a = _project(T_world_cam_a, K, p_world)
    uv_b, ahead_b = _project(T_world_cam_b, K, p_world)
    if not (ahead_a.all() and ahead_b.all()):
        return float("inf")
    return float(np.max(np.linalg.norm(uv_b - uv_a, axis=1)))


def subframe_count(motion_px: float, step_px: float) -> int:
    """Sub-frames so that consecutive ones move the image by at most ``step_px`` (1..MAX_SUBFRAMES)."""
    if not math.isfinite(motion_px):
        return MAX_SUBFRAMES
    return int(min(MAX_SUBFRAMES, max(1, math.ceil(motion_px / step_px))))


def accumulate_linear(images: list[np.ndarray]) -> np.ndarray:
    """(H, W, 3) uint8: the mean in linear light of rendered uint8 images, encoded as the renderer
    encodes (sqrt), rounded."""
    total = np.zeros(images[0].shape, dtype=np.float64)
    for image in images:
        total += linear_from_render(image)
    encoded = (total / len(images)) ** (1.0 / RENDER_GAMMA)
    return np.clip(np.rint(255.0 * encoded), 0, 255).astype(np.uint8)
