"""The camera-IMU clock offset from the gyroscope and the visual rotations
(mvrope.slam.imu_time_offset), on trajectories whose offset, bias and readings are known exactly."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mvrope.slam.imu_time_offset import MAX_OFFSET_SIGMA_S, estimate_time_offset, shifted_imu
from mvrope.types import ImuSamples

RATE_HZ = 200.0
GYRO_SIGMA = 2.4e-3
"""Per-sample gyroscope white noise (rad/s): EuRoC's 1.7e-4 rad/s/sqrt(Hz) at 200 Hz."""
VISUAL_SIGMA_RAD = np.radians(0.02)
"""Visual rotation error per keyframe: the dense SLAM's is a few hundredths of a degree."""
BIAS = np.array([0.002, -0.001, 0.003])


def hand_held(t: np.ndarray) -> np.ndarray:
    """(N, 3, 3) world-from-IMU rotations of a camera swaying about three axes (0.5-1.1 Hz)."""
    angles = np.stack([0.3 * np.sin(2 * np.pi * 0.7 * t), 0.2 * np.sin(2 * np.pi * 1.1 * t + 1.0),
                       0.25 * np.sin(2 * np.pi * 0.5 * t + 2.0)], axis=1)
    return Rotation.from_rotvec(angles).as_matrix()


def turning(t: np.ndarray) -> np.ndarray:
    """A camera turning at a constant 0.4 rad/s about one axis: no angular acceleration."""
    return Rotation.from_rotvec(np.outer(0.4 * t, [0.0, 0.0, 1.0])).as_matrix()


def recording(trajectory, offset_s: float, seed: int = 0):
    """(reported keyframe times, visual R_world_imu, IMU readings) of 21 keyframes 0.15 s apart."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, 4.0, 1.0 / RATE_HZ)
    h = 1e-5
    rel = np.einsum("nji,njk->nik", trajectory(t - h), trajectory(t + h))
    gyro = Rotation.from_matrix(rel).as_rotvec() / (2 * h) + BIAS + rng.normal(0, GYRO_SIGMA, (len(t), 3))
    imu = ImuSamples(t, gyro, np.zeros((len(t), 3)))
    true_times = 0.3 + 0.15 * np.arange(21)
    noise = Rotation.from_rotvec(rng.normal(0, VISUAL_SIGMA_RAD, (21, 3))).as_matrix()
    return true_times + offset_s, trajectory(true_times) @ noise, imu


@pytest.mark.parametrize("offset_s", [0.015, -0.022, 0.004])
def test_the_offset_and_the_bias_are_recovered_on_a_swaying_camera(offset_s):
    times, R, imu = recording(hand_held, offset_s)
    est = estimate_time_offset(times, R, imu)
    # ~0.1 ms expected from the noise here (the fit's own standard error says so); 0.5 ms bound
    assert abs(est.offset_s - offset_s) < 5e-4, est
    assert abs(est.offset_s - offset_s) < 4 * est.sigma_s + 1e-5
    assert est.sigma_s < MAX_OFFSET_SIGMA_S
    np.testing.assert_allclose(est.gyro_bias, BIAS, atol=3e-4)
    assert est.significant


def test_no_offset_is_found_where_there_is_none():
    times, R, imu = recording(hand_held, 0.0)
    est = estimate_time_offset(times, R, imu)
    assert abs(est.offset_s) < 5e-4
    assert not est.significant


def test_a_constant_turn_does_not_pin_the_offset_and_it_is_not_applied():
    times, R, imu = recording(turning, 0.015)
    est = estimate_time_offset(times, R, imu)
    assert not est.significant
    assert est.sigma_s > MAX_OFFSET_SIGMA_S


def test_shifted_readings_are_on_the_cameras_clock():
    times, R, imu = recording(hand_held, 0.015)
    shifted = shifted_imu(imu, 0.015)
    np.testing.assert_array_equal(shifted.timestamps_s, imu.timestamps_s + 0.015)
    est = estimate_time_offset(times, R, shifted)
    assert abs(est.offset_s) < 5e-4  # once shifted, nothing is left to find


def test_too_few_keyframes_is_a_clear_error():
    times, R, imu = recording(hand_held, 0.0)
    with pytest.raises(ValueError, match="at least 4 keyframes"):
        estimate_time_offset(times[:3], R[:3], imu)


@pytest.mark.parametrize("kind", ["handheld", "orbit"])
def test_on_the_simulator_the_offset_is_found_and_the_alignment_holds(kind):
    """The simulator's paths (the orbit eases in and out: its angular velocity changes there) with
    the EuRoC IMU model, keyframes reported 15 ms late (the phone preset's offset): the estimate
    is within 1 ms (0.1 ms measured, its standard error), and the visual-inertial alignment on
    the IMU read on the camera's clock gets the scale within 1 % (EuRoC noise over 4 s, the
    alignment test's bound)."""
    from mvrope.slam.imu_alignment import align_visual_inertial
    from mvrope.slam.imu_preintegration import ImuNoise
    from sim.sensors.imu_model import IMU_PRESETS, T_CAM_IMU_DEFAULT, simulate_imu
    from sim.trajectory import TrajectoryConfig, make_trajectory

    duration, offset, true_scale = 4.0, 0.015, 2.5
    trajectory = make_trajectory(TrajectoryConfig(kind=kind, duration_s=duration), np.random.default_rng(3))
    sim = simulate_imu(trajectory, T_CAM_IMU_DEFAULT, IMU_PRESETS["euroc"], duration, np.random.default_rng(3))
    true_times = np.arange(0.2, duration - 0.2 + 1e-9, 0.15)
    T_world_cam = trajectory.sample(true_times).T_world_cam
    T_visual = np.linalg.inv(T_world_cam[0]) @ T_world_cam
    T_visual[:, :3, 3] /= true_scale
    reported = true_times + offset
    est = estimate_time_offset(reported, T_visual[:, :3, :3] @ T_CAM_IMU_DEFAULT[:3, :3], sim.measured)
    assert abs(est.offset_s - offset) < 1e-3, est
    assert est.significant
    a = align_visual_inertial(reported, T_visual, T_CAM_IMU_DEFAULT, shifted_imu(sim.measured, est.offset_s), ImuNoise())
    assert a.ok and abs(a.scale / true_scale - 1) < 0.01
