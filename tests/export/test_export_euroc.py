"""``mvrope export --format euroc``: the ASL folder reads back through the project's EuRoC reader and
evo to the sequence's frames, poses and IMU samples, with the IMU as the body frame; the lens stays
in EuRoC's terms; the SLAM gets the same inputs (and, heavy, gives the same trajectory)."""

import tomllib

import numpy as np
import pytest
from evo.tools.file_interface import read_euroc_csv_trajectory

from export_helpers import NS_TOL_S, POSE_TOL, pose_from
from mvrope.export.source import seconds_to_ns
from mvrope.io.readers import detect_kind, read_euroc, read_mvrope_folder, read_sequence
from mvrope.io.readers.euroc import read_groundtruth_csv, read_sensor_yaml
from mvrope.slam.imu_preintegration import ImuNoise

VELOCITY_TOL_M_S = 1e-5
"""Exported velocity against a central difference (h = 10 us) of the body position along the
simulated path: truncation h^2 |jerk| / 6 stays below 1e-7 m/s for the few-frame sequences'
fast orbits, round-off ~1e-11 m/s."""
DIFF_STEP_S = 1e-5


def test_euroc_export_reads_back_to_the_same_frames_poses_imu_and_extrinsics(generated, exported):
    seq = read_mvrope_folder(generated("pinhole"), undistort=False)
    out = exported("pinhole", "euroc")
    assert detect_kind(out) == "euroc"
    eu = read_euroc(out, undistort=False)
    assert len(eu) == len(seq) and eu.intrinsics == seq.intrinsics
    assert np.array_equal(eu.meta["timestamps_ns"], seconds_to_ns(seq.timestamps_s))
    assert np.abs(eu.timestamps_s - seq.timestamps_s).max() <= NS_TOL_S
    assert np.abs(eu.T_world_cam - seq.T_world_cam).max() < POSE_TOL
    assert np.abs(eu.T_cam_imu - seq.T_cam_imu).max() < POSE_TOL
    assert np.abs(eu.T_left_right - seq.T_left_right).max() < POSE_TOL
    for field in ("timestamps_s", "gyro_rad_s", "accel_m_s2"):
        assert np.array_equal(getattr(eu.imu, field), getattr(seq.imu, field)), field
    for i in range(len(seq)):
        a, b = seq.frame(i), eu.frame(i)
        assert np.array_equal(a.color_rgb, b.color_rgb) and np.array_equal(a.right_rgb, b.right_rgb)
    imu_yaml = read_sensor_yaml(out / "mav0" / "imu0" / "sensor.yaml")
    params = seq.meta["sensors"]["imu"]["params"]
    assert imu_yaml["rate_hz"] == params["rate_hz"]
    assert imu_yaml["gyroscope_noise_density"] == params["gyro_noise_density"] * params["noise_scale"]
    assert np.array_equal(np.reshape(imu_yaml["T_BS"]["data"], (4, 4)), np.eye(4))


def test_evo_reads_the_euroc_ground_truth_as_the_imu_body_trajectory(generated, exported):
    seq = read_mvrope_folder(generated("pinhole"))
    traj = read_euroc_csv_trajectory(exported("pinhole", "euroc") / "mav0" / "state_groundtruth_estimate0" / "data.csv")
    assert np.abs(traj.timestamps - seq.timestamps_s).max() <= NS_TOL_S
    T_world_imu = seq.T_world_cam @ seq.T_cam_imu  # EuRoC's body is the IMU
    assert np.abs(np.stack(traj.poses_se3) - T_world_imu).max() < POSE_TOL


@pytest.mark.parametrize("name", ["pinhole", "d435"])
def test_the_ground_truth_state_has_the_simulated_velocity_and_the_initial_bias(generated, exported, name):
    """d435 has a camera clock error: the state belongs to each frame's true time, as its pose does."""
    from sim.config import scene_config_from_dict
    from sim.generator import camera_trajectory

    seq = read_mvrope_folder(generated(name))
    gt = read_groundtruth_csv(exported(name, "euroc") / "mav0" / "state_groundtruth_estimate0" / "data.csv")
    assert np.all(np.isfinite(gt["v_m_s"])) and np.all(np.isfinite(gt["bias_accel_m_s2"]))  # all 17 columns
    config = scene_config_from_dict(seq.meta["scene"])
    path = camera_trajectory(config, config.seed)
    t_true = np.asarray(seq.meta.get("timestamps_true", seq.meta["timestamps"]))
    assert (name == "d435") == ("timestamps_true" in seq.meta)

    def body_position(t):
        return (path.T_world_cam(t).reshape(-1, 4, 4) @ seq.T_cam_imu)[:, :3, 3]

    v_diff = (body_position(t_true + DIFF_STEP_S) - body_position(t_true - DIFF_STEP_S)) / (2 * DIFF_STEP_S)
    assert np.abs(gt["v_m_s"] - v_diff).max() < VELOCITY_TOL_M_S
    initial = seq.meta["sensors"]["imu"]["initial_bias"]
    assert t_true[0] == 0.0
    assert gt["bias_gyro_rad_s"][0].tolist() == initial["gyro_rad_s"]
    assert gt["bias_accel_m_s2"][0].tolist() == initial["accel_m_s2"]
    assert np.abs(gt["bias_accel_m_s2"][-1]).max() > 0  # the random walk has moved it


@pytest.mark.parametrize("name, model, n_coeffs", [("d435", "radial-tangential", 5), ("fisheye", "equidistant", 4)])
def test_a_lens_is_kept_in_euroc_terms_and_the_images_as_recorded(generated, exported, name, model, n_coeffs):
    seq = read_mvrope_folder(generated(name), undistort=False)
    out = exported(name, "euroc")
    cam0 = read_sensor_yaml(out / "mav0" / "cam0" / "sensor.yaml")
    assert cam0["distortion_model"] == model and cam0["camera_model"] == "pinhole"
    assert cam0["distortion_coefficients"] == seq.meta["distortion"]["coefficients"] and len(cam0["distortion_coefficients"]) == n_coeffs
    I = seq.intrinsics
    assert cam0["intrinsics"] == [I.fx, I.fy, I.cx, I.cy] and cam0["resolution"] == [I.width, I.height]
    eu = read_euroc(out, undistort=False)
    assert eu.meta["distortion"]["model"] == model
    assert np.array_equal(eu.frame(0).color_rgb, seq.frame(0).color_rgb)


def test_a_fisheye_stereo_pair_undistorts_to_what_the_project_reads_from_the_sequence(generated, exported):
    """The EuRoC reader's new equidistant path: undistorted and rectified on load (a rectified
    pair: the rectification is the identity) onto cam0's K, as the sequence reader undistorts it."""
    seq = read_mvrope_folder(generated("fisheye"))
    eu = read_euroc(exported("fisheye", "euroc"))
    assert seq.meta["distortion"]["applied"] == "undistorted on load onto the same K"  # a barrel lens: no zoom
    assert np.array_equal(eu.meta["R_rect_cam0"], np.eye(3)) and eu.intrinsics == seq.intrinsics
    a, b = seq.frame(1), eu.frame(1)
    assert np.array_equal(a.color_rgb, b.color_rgb) and np.array_equal(a.right_rgb, b.right_rgb)


def test_the_slam_reads_the_same_inputs_from_the_euroc_export_as_from_the_sequence(generated, exported):
    """What ``run_slam`` takes with --scale imu or stereo (colour, right image, timestamps, IMU,
    extrinsics, noise model), each read as ``mvrope run`` reads it."""
    seq = read_sequence(generated("pinhole"))
    eu = read_sequence(exported("pinhole", "euroc"))
    assert eu.intrinsics == seq.intrinsics and len(eu) == len(seq)
    assert np.abs(eu.timestamps_s - seq.timestamps_s).max() <= NS_TOL_S
    assert ImuNoise.from_meta(eu.meta) == ImuNoise.from_meta(seq.meta)
    assert np.array_equal(eu.imu.gyro_rad_s, seq.imu.gyro_rad_s) and np.array_equal(eu.imu.accel_m_s2, seq.imu.accel_m_s2)
    assert np.array_equal(eu.imu.timestamps_s, seq.imu.timestamps_s)
    assert np.abs(eu.T_cam_imu - seq.T_cam_imu).max() < POSE_TOL
    assert np.abs(eu.T_left_right - seq.T_left_right).max() < POSE_TOL
    for i in range(len(seq)):
        a, b = seq.frame(i, {"right_rgb"}), eu.frame(i, {"right_rgb"})
        assert np.array_equal(a.color_rgb, b.color_rgb) and np.array_equal(a.right_rgb, b.right_rgb)


SLAM_SAME_TOL = 1e-9
"""The SLAM on the export against the SLAM on the sequence fed the export's nanosecond frame times
(m, rotation-matrix entries): the same images, IMU, extrinsics, noise model and times (measured
2e-15)."""
SLAM_TIME_SENSITIVITY_M = 0.005
"""The SLAM on the export against the SLAM on the sequence as it is: EuRoC's nanoseconds move each
frame time by < 0.5 ns, and the IMU SLAM's keyframe poses move by 1 mm with them (measured 0.95 mm
on this sequence; shifting the sequence's own times by 1e-13 s moves them 0.5 mm): a sensitivity of
the SLAM, not of the export, far below its 3 cm ATE bar."""
IMU_ATE_M = 0.03
"""The IMU SLAM's ATE bar (issue 6), as in tests/mvrope/test_slam_regression.py."""


def with_frame_times(sequence, times_s):
    """``sequence`` with its frames stamped ``times_s`` instead."""
    import dataclasses

    def load(index, parts=None):
        return dataclasses.replace(sequence.frame(index, parts), timestamp_s=float(times_s[index]))

    return dataclasses.replace(sequence, load_frame=load, timestamps_s=np.asarray(times_s))


@pytest.mark.heavy
def test_the_slam_gives_the_same_trajectory_on_the_euroc_export_as_on_the_sequence(tmp_path):
    """3 s of the small preset at 320 x 240 with an EuRoC IMU (as tests/mvrope/test_slam_regression.py's
    IMU test): generation and three SLAM runs, about 2 minutes on 2 cores."""
    from mvrope.eval.trajectory_metrics import trajectory_metrics
    from mvrope.export import export_sequence
    from mvrope.slam.slam import run_slam
    from sim.config import PRESET_DIR, scene_config_from_dict
    from sim.generator import generate_sequence

    d = tomllib.loads((PRESET_DIR / "small.toml").read_text())
    d["frames"], d["seed"] = 90, 0
    d["camera"].update(width=320, height=240, trajectory="orbit", sweep_deg=120.0 * 90 / 300)
    d["sensors"] = {"depth": "ideal", "imu": "euroc"}
    generate_sequence(scene_config_from_dict(d), tmp_path / "seq")
    export_sequence(tmp_path / "seq", "euroc", tmp_path / "euroc")
    seq, euroc = read_sequence(tmp_path / "seq"), read_sequence(tmp_path / "euroc")
    on_seq = run_slam(seq, scale="imu")
    on_export = run_slam(euroc, scale="imu")
    on_seq_ns = run_slam(with_frame_times(seq, euroc.timestamps_s), scale="imu")

    def poses(result):
        return np.stack([k.T_world_cam for k in result.keyframes])

    frames = [k.frame_index for k in on_export.keyframes]
    assert frames == [k.frame_index for k in on_seq.keyframes] == [k.frame_index for k in on_seq_ns.keyframes]
    assert len(frames) >= 10
    same = np.abs(poses(on_export) - poses(on_seq_ns)).max()
    moved = np.abs(poses(on_export) - poses(on_seq)).max()
    ate = [trajectory_metrics(seq.T_world_cam[frames], poses(r), "se3").ate_rmse_m for r in (on_seq, on_export)]
    print(f"{len(frames)} keyframes; export against the sequence at the export's times {same:.1e}, against the "
          f"sequence as it is {moved:.1e}; ATE {1000 * ate[0]:.2f} / {1000 * ate[1]:.2f} mm")
    assert same < SLAM_SAME_TOL
    assert moved < SLAM_TIME_SENSITIVITY_M and max(ate) < IMU_ATE_M


def test_pose_from_is_the_inverse_of_the_exported_quaternion():
    """The helper the bag test reads poses with (an algebraic check: q and -q are one rotation)."""
    from mvrope.export.files import quaternions_xyzw

    T = pose_from([0.1, -0.2, 0.3], [0.3, -0.5, 0.1, 0.8] / np.linalg.norm([0.3, -0.5, 0.1, 0.8]))
    q = quaternions_xyzw(T[None])[0]
    assert q[3] >= 0 and np.abs(pose_from(T[:3, 3], q) - T).max() < 1e-15
    assert np.abs(pose_from(T[:3, 3], -q) - T).max() < 1e-15
