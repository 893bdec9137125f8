"""Tolerances and helpers the export tests share."""

import numpy as np
from scipy.spatial.transform import Rotation

POSE_TOL = 1e-9
"""Poses read back from an export against the sequence's (m and rotation-matrix entries): every
format prints full float64 precision; the quaternion and T_BS round trips leave ~1e-13."""
NS_TOL_S = 0.5e-9 + 1e-15
"""Nanosecond formats (EuRoC, ROS) round the sequence's seconds to the nearest nanosecond."""


def padded_radtan(coeffs) -> np.ndarray:
    """k1 k2 p1 p2 [k3] with k3 = 0 when absent (the same lens)."""
    c = list(coeffs)
    return np.asarray(c + [0.0] * (5 - len(c)), dtype=np.float64)


def pose_from(p_xyz, q_xyzw) -> np.ndarray:
    """A 4x4 pose from a position and a quaternion (x, y, z, w)."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(np.asarray(q_xyzw, dtype=np.float64)).as_matrix()
    T[:3, 3] = p_xyz
    return T
