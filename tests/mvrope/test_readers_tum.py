"""TUM RGB-D reader and the timing helpers, on small sequence folders in the benchmark's format."""

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mvrope.errors import InputFileError
from mvrope.io.readers import read_sequence, read_tum_rgbd
from mvrope.io.readers._timing import associate_one_to_one, interpolate_poses
from mvrope.types import Intrinsics

W, H = 640, 480
T0 = 1305031102.175304  # a freiburg1_xyz colour stamp
RGB_T = T0 + np.array([0.0, 0.0333, 0.0667, 0.1, 0.1333])
# Depth partners: r0 +4 ms, r1 -11 ms, a stamp 21 ms after r2 (too far for r2, 12 ms before r3),
# r3 +3 ms (closer, so r3 takes it), r4 -6 ms. Expected pairs: r0-d0, r1-d1, r3-d3, r4-d4.
DEPTH_T = np.array([RGB_T[0] + 0.004, RGB_T[1] - 0.011, RGB_T[2] + 0.021, RGB_T[3] + 0.003, RGB_T[4] - 0.006])
OMEGA = np.array([0.3, -0.8, 0.5])  # rad/s, fixed axis, so slerp is exact
VELOCITY = np.array([0.4, -0.2, 0.1])  # m/s
R0 = Rotation.from_rotvec([0.2, 1.0, -0.4])
P0 = np.array([1.3563, 0.6305, 1.6380])
TIME_POSE_TOL = 1e-6
"""float64 seconds near 1.3e9 resolve 2.4e-7 s; times rates below 1 rad/s or m/s, plus margin."""
FLOAT32_TOL = 1e-6
"""Depth is float32 metres: about 1e-7 relative."""


def true_pose(t):
    T = np.eye(4)
    T[:3, :3] = (R0 * Rotation.from_rotvec((t - T0) * OMEGA)).as_matrix()
    T[:3, 3] = P0 + (t - T0) * VELOCITY
    return T


def gt_stamps():
    t = T0 - 0.05 + np.arange(18) * 0.01  # 100 Hz up to T0 + 0.12
    return t[(t < T0 + 0.05) | (t > T0 + 0.09)]  # a 50 ms motion-capture dropout


def write_sequence(folder, with_gt=True):
    folder.mkdir(parents=True)
    (folder / "rgb").mkdir()
    (folder / "depth").mkdir()
    rgb_lines = ["# color images", "# file: 'rgbd_dataset_freiburg1_xyz.bag'", "# timestamp filename"]
    depth_lines = ["# depth maps", "# file: 'rgbd_dataset_freiburg1_xyz.bag'", "# timestamp filename"]
    rng = np.random.default_rng(1)
    colors, depths = [], []
    for k, (tr, td) in enumerate(zip(RGB_T, DEPTH_T)):
        color = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
        depth_m = 0.5 + 0.1 * k + 0.001 * np.arange(W)[None, :] * np.ones((H, 1))
        depth_m[0, :7] = 0.0
        cv2.imwrite(str(folder / "rgb" / f"{tr:.6f}.png"), cv2.cvtColor(color, cv2.COLOR_RGB2BGR))
        cv2.imwrite(str(folder / "depth" / f"{td:.6f}.png"), np.round(depth_m * 5000).astype(np.uint16))
        rgb_lines.append(f"{tr:.6f} rgb/{tr:.6f}.png")
        depth_lines.append(f"{td:.6f} depth/{td:.6f}.png")
        colors.append(color)
        depths.append(np.round(depth_m * 5000) / 5000)
    (folder / "rgb.txt").write_text("\n".join(rgb_lines) + "\n")
    (folder / "depth.txt").write_text("\n".join(depth_lines) + "\n")
    if with_gt:
        lines = ["# ground truth trajectory", "# file: 'rgbd_dataset_freiburg1_xyz.bag'",
                 "# timestamp tx ty tz qx qy qz qw"]
        for t in gt_stamps():
            T = true_pose(t)
            q = Rotation.from_matrix(T[:3, :3]).as_quat()
            lines.append(" ".join(repr(float(v)) for v in (t, *T[:3, 3], *q)))
        (folder / "groundtruth.txt").write_text("\n".join(lines) + "\n")
    (folder / "accelerometer.txt").write_text(
        "# accelerometer data\n# file: 'rgbd_dataset_freiburg1_xyz.bag'\n# timestamp ax ay az\n"
        f"{T0 - 0.0185:.4f} -0.1069 8.9599 -4.3018\n{T0 - 0.0085:.4f} -0.0958 8.9499 -4.2443\n")
    return colors, depths


@pytest.fixture
def tum(tmp_path):
    folder = tmp_path / "rgbd_dataset_freiburg1_xyz"
    colors, depths = write_sequence(folder)
    return folder, colors, depths


def test_frames_are_the_one_to_one_colour_depth_pairs_at_colour_time(tum):
    folder, colors, depths = tum
    seq = read_sequence(folder)
    assert seq.meta["source"] == "tum"
    assert np.array_equal(seq.timestamps_s, np.round(RGB_T[[0, 1, 3, 4]], 6))
    assert np.allclose(seq.meta["depth_timestamps_s"], DEPTH_T[[0, 1, 3, 4]], atol=1e-6)
    for index, k in enumerate([0, 1, 3, 4]):
        f = seq.frame(index)
        assert np.array_equal(f.color_rgb, colors[k])
        assert np.allclose(f.depth_m, depths[k], rtol=FLOAT32_TOL, atol=0)  # 5000 units per metre
        assert f.depth_m[0, 0] == 0.0
        assert seq.frame(index, set()).depth_m is None  # colour alone when only that is asked for


def test_ground_truth_is_interpolated_at_colour_time_and_held_within_20ms_of_the_end(tum):
    folder, _, _ = tum
    seq = read_tum_rgbd(folder)
    assert seq.meta["T_world_cam_valid"].all()
    for index in range(3):  # r0, r1 interpolated between samples; r3 across the dropout
        assert np.allclose(seq.T_world_cam[index], true_pose(seq.timestamps_s[index]), atol=TIME_POSE_TOL)
        assert np.allclose(seq.frame(index).T_world_cam, seq.T_world_cam[index])
    # r4 is 13 ms after the last sample: the nearest sample is used, not an extrapolation.
    assert np.allclose(seq.T_world_cam[3], true_pose(gt_stamps()[-1]), atol=TIME_POSE_TOL)


def test_intrinsics_follow_the_folder_name_or_the_option(tmp_path):
    expected = {"rgbd_dataset_freiburg1_xyz": (517.3, 516.5, 318.6, 255.3),
                "rgbd_dataset_freiburg2_desk": (520.9, 521.0, 325.1, 249.7),
                "rgbd_dataset_freiburg3_long_office_household": (535.4, 539.2, 320.1, 247.6),
                "my_kinect_recording": (525.0, 525.0, 319.5, 239.5)}
    for name, K in expected.items():
        write_sequence(tmp_path / name, with_gt=False)
        I = read_tum_rgbd(tmp_path / name).intrinsics
        assert (I.fx, I.fy, I.cx, I.cy, I.width, I.height) == (*K, W, H)
    seq = read_tum_rgbd(tmp_path / "my_kinect_recording", intrinsics=Intrinsics(500, 501, 320, 240, W, H))
    assert seq.intrinsics.fy == 501 and seq.meta["intrinsics_source"] == "given" and seq.T_world_cam is None
    fr1 = read_tum_rgbd(tmp_path / "rgbd_dataset_freiburg1_xyz")
    assert fr1.meta["distortion"]["coefficients"] == [0.2624, -0.9531, -0.0054, 0.0026, 1.1633]


def test_accelerometer_readings_go_to_meta_since_there_is_no_gyroscope(tum):
    seq = read_tum_rgbd(tum[0])
    assert seq.imu is None
    acc = seq.meta["accelerometer"]
    assert np.allclose(acc["accel_m_s2"], [[-0.1069, 8.9599, -4.3018], [-0.0958, 8.9499, -4.2443]])
    assert np.allclose(acc["timestamps_s"], [round(T0 - 0.0185, 4), round(T0 - 0.0085, 4)])


def reference_associate(first, second, max_difference):
    """TUM associate.py's algorithm, written out plainly: all candidates, sorted, taken greedily."""
    first_keys, second_keys = list(first), list(second)
    candidates = sorted((abs(a - b), a, b) for a in first_keys for b in second_keys if abs(a - b) < max_difference)
    matches = []
    for _, a, b in candidates:
        if a in first_keys and b in second_keys:
            first_keys.remove(a)
            second_keys.remove(b)
            matches.append((a, b))
    return sorted(matches)


@pytest.mark.parametrize("seed", range(5))
def test_association_equals_the_tum_greedy_algorithm_on_random_streams(seed):
    rng = np.random.default_rng(seed)
    first = np.unique(np.round(1.3e9 + np.sort(rng.uniform(0, 3, 90)), 6))
    second = np.unique(np.round(1.3e9 + np.sort(rng.uniform(0, 3, 70)), 6))
    i1, i2 = associate_one_to_one(first, second, 0.02)
    assert 0 < i1.size < second.size  # some pairs, some left over: the greedy order matters
    assert list(zip(first[i1].tolist(), second[i2].tolist())) == reference_associate(first.tolist(), second.tolist(), 0.02)


def test_interpolation_uses_nearest_sample_only_within_max_diff_across_long_gaps():
    t_src = np.array([0.0, 0.01, 1.0])
    T_src = np.stack([true_pose(T0 + t) for t in t_src])
    T, valid = interpolate_poses(t_src, T_src, np.array([0.005, 0.015, 0.5, 0.99, 1.0, 1.03]), 0.1, 0.02)
    assert valid.tolist() == [True, True, False, True, True, False]
    assert np.allclose(T[0], true_pose(T0 + 0.005), atol=1e-12)
    assert np.allclose(T[1], T_src[1]) and np.allclose(T[3], T_src[2]) and np.allclose(T[4], T_src[2])
    assert np.all(np.isnan(T[2])) and np.all(np.isnan(T[5]))


def _corrupt(path):
    path.write_bytes(path.read_bytes()[:100])


@pytest.mark.parametrize("damage, culprit, problem", [
    (lambda d: (d / "rgb.txt").write_text("# color images\n1305031102.175304\n"), "rgb.txt", "line 2"),
    (lambda d: (d / "depth.txt").write_text("1.0 depth/x.png\n"), "depth.txt", "no depth timestamp"),
    (lambda d: (d / "depth.txt").unlink(), "depth.txt", "file not found"),
    (lambda d: (d / "groundtruth.txt").write_text("1.0 0 0 0 0 0 0 1\n"), "groundtruth.txt", "no pose"),
    (lambda d: (d / "groundtruth.txt").write_text("1.0 0 0 0 0 0 1\n"), "groundtruth.txt", "line 1"),
    (lambda d: (d / "accelerometer.txt").write_text("1.0 0 9.8\n"), "accelerometer.txt", "line 1"),
])
def test_bad_sequence_files_are_input_errors_naming_the_file(tum, damage, culprit, problem):
    damage(tum[0])
    with pytest.raises(InputFileError, match=problem) as info:
        read_tum_rgbd(tum[0])
    assert culprit in str(info.value) and "\n" not in str(info.value)


@pytest.mark.parametrize("damage, problem", [
    (lambda p_rgb, p_depth: _corrupt(p_rgb), "not a readable image"),
    (lambda p_rgb, p_depth: p_depth.unlink(), "file not found"),
    (lambda p_rgb, p_depth: cv2.imwrite(str(p_depth), np.zeros((H, W), np.uint8)), "uint16"),
    (lambda p_rgb, p_depth: cv2.imwrite(str(p_depth), np.zeros((H // 2, W), np.uint16)), "does not match"),
])
def test_bad_frame_images_are_input_errors_naming_the_image(tum, damage, problem):
    folder = tum[0]
    p_rgb, p_depth = folder / "rgb" / f"{RGB_T[1]:.6f}.png", folder / "depth" / f"{DEPTH_T[1]:.6f}.png"
    damage(p_rgb, p_depth)
    seq = read_tum_rgbd(folder)
    with pytest.raises(InputFileError, match=problem) as info:
        seq.frame(1)
    assert (p_rgb.name in str(info.value)) or (p_depth.name in str(info.value))
