"""The constant-velocity start of a new keyframe's pose (mvrope.slam.motion_model): closed-form
motions carried on exactly."""

import numpy as np
from scipy.spatial.transform import Rotation

from mvrope.slam.motion_model import constant_velocity_pose

EXACT = 1e-10
"""Double-precision rounding of scipy's matrix logarithm and exponential (~1e-13 measured)."""


def pose(rotvec, t):
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    T[:3, 3] = t
    return T


def test_a_steady_rotation_is_carried_on_over_an_uneven_time_gap():
    axis = np.array([0.2, 1.0, -0.3]) / np.linalg.norm([0.2, 1.0, -0.3])
    rate = np.deg2rad(20.0)  # rad/s
    truth = {t: pose(axis * rate * t, np.zeros(3)) for t in (0.1, 0.15, 0.3)}
    predicted = constant_velocity_pose(truth[0.1], 0.1, truth[0.15], 0.15, 0.3)
    assert np.allclose(predicted, truth[0.3], atol=EXACT, rtol=0)


def test_a_steady_translation_is_carried_on():
    v = np.array([0.03, -0.01, 0.02])  # m/s
    truth = {t: pose(np.zeros(3), v * t) for t in (0.0, 0.05, 0.2)}
    predicted = constant_velocity_pose(truth[0.0], 0.0, truth[0.05], 0.05, 0.2)
    assert np.allclose(predicted, truth[0.2], atol=EXACT, rtol=0)


def test_an_orbit_step_is_predicted_far_closer_than_the_last_pose():
    """A camera circling a point 0.7 m away at 1 deg per frame (the demo's motion) is a steady
    twist: the prediction two frames on is exact, the last pose 24 mm away."""
    def orbit(deg):
        a = np.deg2rad(deg)
        T_world_cam = pose([0, a, 0], [-0.7 * np.sin(a), 0, -0.7 * np.cos(a)])  # R_y(a) about the target
        return np.linalg.inv(T_world_cam)
    predicted = constant_velocity_pose(orbit(0), 0.0, orbit(1), 1 / 30, 3 / 30)
    error = np.linalg.norm(np.linalg.inv(predicted)[:3, 3] - np.linalg.inv(orbit(3))[:3, 3])
    stale = np.linalg.norm(np.linalg.inv(orbit(1))[:3, 3] - np.linalg.inv(orbit(3))[:3, 3])
    assert stale > 0.02 and error < EXACT


def test_no_time_gap_gives_the_last_pose():
    last = pose([0, 0.1, 0], [0.1, 0, 0])
    assert np.array_equal(constant_velocity_pose(np.eye(4), 1.0, last, 1.0, 1.2), last)
