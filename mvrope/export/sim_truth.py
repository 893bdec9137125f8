"""The IMU body's velocity and biases at the frames, from the generator's own simulation.

A sequence folder holds the IMU readings with and without noise and bias (imu.csv, imu_gt.csv) and
the camera poses at the frames, but not the body's velocity or the bias at each moment, which
EuRoC's ground-truth state and a ROS odometry message carry. The generator draws them from
sequence.json alone (the scene config, the seed), so they are recomputed here: the camera path
(:func:`sim.generator.camera_trajectory`) and the IMU simulation
(:func:`sim.sensors.imu_model.simulate_imu`). They are used only if the recomputation gives back
the folder's own files: every reading of imu.csv and imu_gt.csv and every pose of groundtruth.txt
within :data:`REPRODUCTION_TOL`; otherwise (another generator version, a folder not made by
``mvrope generate``) the state is the pose alone, and a warning says so.

Velocities and angular rates are exact (the trajectory's derivatives) at the frames' true times
(sequence.json "timestamps_true" with a camera clock error, else "timestamps"); the biases are the
simulated random walk, linear between its samples.
"""

from __future__ import annotations

import logging

import numpy as np

from mvrope.errors import MvropeError
from mvrope.export.source import BodyState, ExportSource

log = logging.getLogger(__name__)

REPRODUCTION_TOL = 1e-9
"""Largest difference (rad/s, m/s^2, m and rotation-matrix entries) between the recomputed
simulation and the folder's files for it to count as the same: the files print full float64
precision (measured: 0 on the machine that generated them)."""


def reproduce_body_state(source: ExportSource) -> BodyState:
    """The body state at ``source``'s frames (see the module docstring)."""
    T_world_imu = source.T_world_cam @ source.T_cam_imu
    try:
        extra = _simulated_state(source)
    except (MvropeError, KeyError, TypeError, ValueError) as exc:
        extra, why = None, f"{type(exc).__name__}: {exc}"
    else:
        why = "the recomputed simulation differs from the folder's files" if extra is None else ""
    if extra is None:
        log.warning("%s: IMU velocity and biases unknown (%s); exporting the pose alone", source.path, why)
        return BodyState(T_world_imu)
    return BodyState(T_world_imu, *extra)


def _simulated_state(source: ExportSource):
    from mvrope.io.imu_csv import read_imu_csv
    from sim.config import scene_config_from_dict
    from sim.generator import camera_trajectory
    from sim.sensors import SensorRig
    from sim.sensors.imu_model import imu_kinematics

    meta = source.meta
    config = scene_config_from_dict(meta["scene"])
    if config.seed != meta.get("seed"):
        return None
    rig = SensorRig.from_config(config.sensors, config.camera.fps)
    if rig.imu is None:
        return None
    t_true = np.asarray(meta.get("timestamps_true", meta["timestamps"]), dtype=np.float64)
    trajectory = camera_trajectory(config, config.seed)
    simulated = rig.simulate_imu(trajectory, float(t_true[-1]), config.seed)
    recorded, truth = source.imu, read_imu_csv(source.path / "imu_gt.csv")
    if not (np.array_equal(simulated.measured.timestamps_s, recorded.timestamps_s)
            and _close(simulated.measured.gyro_rad_s, recorded.gyro_rad_s)
            and _close(simulated.measured.accel_m_s2, recorded.accel_m_s2)
            and _close(simulated.truth.gyro_rad_s, truth.gyro_rad_s)
            and _close(simulated.truth.accel_m_s2, truth.accel_m_s2)
            and _close(trajectory.T_world_cam(t_true).reshape(-1, 4, 4), source.T_world_cam)
            and _close(rig.T_cam_imu, source.T_cam_imu)):
        return None
    _, velocity, gyro, _ = imu_kinematics(trajectory, source.T_cam_imu, t_true)
    t_imu = simulated.truth.timestamps_s
    bias_gyro = np.stack([np.interp(t_true, t_imu, simulated.gyro_bias_rad_s[:, i]) for i in range(3)], axis=1)
    bias_accel = np.stack([np.interp(t_true, t_imu, simulated.accel_bias_m_s2[:, i]) for i in range(3)], axis=1)
    return velocity, gyro, bias_gyro, bias_accel


def _close(a: np.ndarray, b: np.ndarray) -> bool:
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    return a.shape == b.shape and bool(np.all(np.abs(a - b) <= REPRODUCTION_TOL))
