"""The initial guess of a new keyframe's pose before the motion-only bundle adjustment.

A constant-velocity model: the relative motion between the last two keyframes, T_last T_prev^-1
(camera-from-world poses, metres), is a twist in SE(3); scaled to the new keyframe's time gap
(matrix logarithm, scaled, exponential) and applied again, it carries any steady motion on
exactly, an orbit about a point included, and gives the motion-only BA a start far closer than
the last keyframe's pose.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import expm, logm


def constant_velocity_pose(T_cam_world_prev: np.ndarray, t_prev_s: float, T_cam_world_last: np.ndarray,
                           t_last_s: float, t_new_s: float) -> np.ndarray:
    """(4, 4) T_cam_world predicted at ``t_new_s`` from the last two keyframes' poses and times (s).
    Returns the last pose when the two share a timestamp (no velocity to extrapolate)."""
    last = np.asarray(T_cam_world_last, dtype=np.float64)
    gap = t_last_s - t_prev_s
    if not gap > 0:
        return last.copy()
    alpha = (t_new_s - t_last_s) / gap
    twist = np.real(logm(last @ np.linalg.inv(T_cam_world_prev)))
    step = expm(alpha * twist)
    step[3] = (0.0, 0.0, 0.0, 1.0)
    return step @ last
