"""Random training views: look-at poses (OpenCV camera, image up = world up before roll) and intrinsics."""

import numpy as np

from sim.view_sampling import ViewRandomization, look_at_T_world_cam, sample_view


def test_look_at_puts_the_target_on_the_optical_axis_with_image_up_towards_world_up():
    eye, target = np.array([0.5, -0.3, 0.4]), np.array([0.05, 0.02, 0.03])
    T = look_at_T_world_cam(eye, target)
    R = T[:3, :3]
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) > 0
    p_cam = R.T @ (target - eye)
    np.testing.assert_allclose(p_cam[:2], 0.0, atol=1e-12)
    assert p_cam[2] > 0
    assert R[2, 1] < 0  # camera +y (image down) points to world -z
    assert abs(R[2, 0]) < 1e-12  # no roll: image rows stay level


def test_roll_turns_the_image_about_the_optical_axis():
    eye, target = np.array([0.0, -0.6, 0.3]), np.zeros(3)
    T0, T1 = look_at_T_world_cam(eye, target), look_at_T_world_cam(eye, target, np.radians(20))
    np.testing.assert_allclose(T0[:3, 2], T1[:3, 2], atol=1e-12)
    assert np.isclose(np.degrees(np.arccos(T0[:3, 0] @ T1[:3, 0])), 20.0)


def test_sampled_views_see_their_target_objects_through_jittered_intrinsics():
    rng = np.random.default_rng(1)
    centres = np.array([[0.1, 0.0, 0.05], [-0.1, 0.05, 0.04]])
    params = ViewRandomization()
    for _ in range(50):
        T, K = sample_view(centres, 640, 480, params, rng)
        p = np.linalg.inv(T)[:3] @ np.append(centres.mean(0), 1.0)
        assert p[2] > 0.2
        assert 0.8 * 577.5 <= K.fx <= 1.25 * 577.5 and abs(K.fy / K.fx - 1) <= params.aspect_jitter
        assert abs(K.cx - 319.5) <= 0.04 * 640 and abs(K.cy - 239.5) <= 0.04 * 480
