"""EuRoC MAV reader, on small mav0 folders written in the ASL layout with the release's calibration."""

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mvrope.errors import InputFileError
from mvrope.io.readers import read_euroc, read_sequence

W, H = 752, 480
T0_NS = 1403636579763555584  # MH_01_easy's first cam0 stamp
FRAME_NS = 50_000_000  # 20 Hz
CAM0_T_BS = [0.0148655429818, -0.999880929698, 0.00414029679422, -0.0216401454975,
             0.999557249008, 0.0149672133247, 0.025715529948, -0.064676986768,
             -0.0257744366974, 0.00375618835797, 0.999660727178, 0.00981073058949,
             0.0, 0.0, 0.0, 1.0]
CAM1_T_BS = [0.0125552670891, -0.999755099723, 0.0182237714554, -0.0198435579556,
             0.999598781151, 0.0130119051815, 0.0251588363115, 0.0453689425024,
             -0.0253898008918, 0.0179005838253, 0.999517347078, 0.00786212447038,
             0.0, 0.0, 0.0, 1.0]
CAM0_K = (458.654, 457.296, 367.215, 248.375)
CAM0_D = (-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05)
CAM1_K = (457.587, 456.134, 379.999, 255.238)
CAM1_D = (-0.28368365, 0.07451284, -0.00010473, -3.55590700e-05)
OMEGA = np.array([0.2, 0.5, -0.3])  # rad/s about a fixed axis: slerp is exact
VELOCITY = np.array([0.3, -0.1, 0.2])  # m/s
R0 = Rotation.from_rotvec([0.4, -0.2, 1.1])
P0 = np.array([4.688319, -1.786938, 0.783338])
TIME_POSE_TOL = 1e-6
"""float64 seconds near 1.4e9 resolve 2.4e-7 s; times rates below 1 rad/s or m/s, plus margin."""
BASELINE_TOL_M = 5e-4
"""EuRoC's stereo baseline is quoted as 0.110 m (3 digits)."""
BLOB_TOL_PX = 0.1
"""Centroid of a 1.5 px Gaussian blob after bilinear remapping (measured 0.02 px): the warp is near-affine."""


def camera_yaml(comment, T_BS, K, D):
    rows = ",\n         ".join(", ".join(repr(v) for v in T_BS[4 * r:4 * r + 4]) for r in range(4))
    return ("# General sensor definitions.\nsensor_type: camera\n"
            f"comment: {comment}\n\n# Sensor extrinsics wrt. the body-frame.\nT_BS:\n  cols: 4\n  rows: 4\n"
            f"  data: [{rows}]\n\n# Camera specific definitions.\nrate_hz: 20\nresolution: [752, 480]\n"
            f"camera_model: pinhole\nintrinsics: [{', '.join(map(repr, K))}] #fu, fv, cu, cv\n"
            "distortion_model: radial-tangential\n"
            f"distortion_coefficients: [{', '.join(map(repr, D))}]\n\n")


IMU_YAML = """#Default imu sensor yaml file
sensor_type: imu
comment: VI-Sensor IMU (ADIS16448)

# Sensor extrinsics wrt. the body-frame.
T_BS:
  cols: 4
  rows: 4
  data: [1.0, 0.0, 0.0, 0.0,
         0.0, 1.0, 0.0, 0.0,
         0.0, 0.0, 1.0, 0.0,
         0.0, 0.0, 0.0, 1.0]
rate_hz: 200

# inertial sensor noise model parameters (static)
gyroscope_noise_density: 1.6968e-04     # [ rad / s / sqrt(Hz) ]   ( gyro "white noise" )
gyroscope_random_walk: 1.9393e-05       # [ rad / s^2 / sqrt(Hz) ] ( gyro bias diffusion )
accelerometer_noise_density: 2.0000e-3  # [ m / s^2 / sqrt(Hz) ]   ( accel "white noise" )
accelerometer_random_walk: 3.0000e-3    # [ m / s^3 / sqrt(Hz) ].  ( accel bias diffusion )
"""
IMU_HEADER = ("#timestamp [ns],w_RS_S_x [rad s^-1],w_RS_S_y [rad s^-1],w_RS_S_z [rad s^-1],"
              "a_RS_S_x [m s^-2],a_RS_S_y [m s^-2],a_RS_S_z [m s^-2]")
GT_HEADER = ("#timestamp, p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], q_RS_x [], q_RS_y [], q_RS_z [], "
             "v_RS_R_x [m s^-1], v_RS_R_y [m s^-1], v_RS_R_z [m s^-1], b_w_RS_S_x [rad s^-1], "
             "b_w_RS_S_y [rad s^-1], b_w_RS_S_z [rad s^-1], b_a_RS_S_x [m s^-2], b_a_RS_S_y [m s^-2], "
             "b_a_RS_S_z [m s^-2]")
GT_START_NS = T0_NS + 62_000_000  # ground truth starts after frame 1, as in EuRoC
GT_NS = GT_START_NS + np.arange(60, dtype=np.int64) * 5_000_000  # 200 Hz


def body_pose(t_ns):
    dt = (t_ns - T0_NS) * 1e-9
    T = np.eye(4)
    T[:3, :3] = (R0 * Rotation.from_rotvec(dt * OMEGA)).as_matrix()
    T[:3, 3] = P0 + dt * VELOCITY
    return T


def write_mav0(root, n_frames=5, images=None, right_images=None):
    """The mav0 folder; cam1 records 255 - cam0's image unless right_images are given, and drops frame 3."""
    mav = root / "mav0"
    for cam, T_BS, K, D, comment in (("cam0", CAM0_T_BS, CAM0_K, CAM0_D, "VI-Sensor cam0 (MT9M034)"),
                                     ("cam1", CAM1_T_BS, CAM1_K, CAM1_D, "VI-Sensor cam1 (MT9M034)")):
        (mav / cam / "data").mkdir(parents=True)
        (mav / cam / "sensor.yaml").write_text(camera_yaml(comment, T_BS, K, D))
    rng = np.random.default_rng(2)
    images = images or [rng.integers(0, 256, (H, W), dtype=np.uint8) for _ in range(n_frames)]
    lines0, lines1 = ["#timestamp [ns],filename"], ["#timestamp [ns],filename"]
    for k, image in enumerate(images):
        ns = T0_NS + k * FRAME_NS
        cv2.imwrite(str(mav / "cam0" / "data" / f"{ns}.png"), image)
        lines0.append(f"{ns},{ns}.png")
        if k != 3:  # cam1 dropped one image
            cv2.imwrite(str(mav / "cam1" / "data" / f"{ns}.png"), 255 - image if right_images is None else right_images[k])
            lines1.append(f"{ns},{ns}.png")
    (mav / "cam0" / "data.csv").write_text("\n".join(lines0) + "\n")
    (mav / "cam1" / "data.csv").write_text("\n".join(lines1) + "\n")
    (mav / "imu0").mkdir()
    (mav / "imu0" / "sensor.yaml").write_text(IMU_YAML)
    imu_rows = [IMU_HEADER]
    for k in range(8):
        imu_rows.append(f"{T0_NS - 5_000_000 + k * 5_000_000},-0.099134701513277898,0.14730578886832138,"
                        f"0.02722713633111154,8.1476917083333333,-0.37592158333333331,{-2.4 - 0.01 * k!r}")
    (mav / "imu0" / "data.csv").write_text("\n".join(imu_rows) + "\n")
    gt = mav / "state_groundtruth_estimate0"
    gt.mkdir()
    gt_rows = [GT_HEADER]
    for ns in GT_NS:
        T = body_pose(ns)
        x, y, z, w = Rotation.from_matrix(T[:3, :3]).as_quat()
        values = [*T[:3, 3], w, x, y, z, *VELOCITY, -0.003172, 0.021267, 0.078502, -0.025266, 0.136696, 0.075593]
        gt_rows.append(f"{ns}," + ",".join(repr(float(v)) for v in values))
    (gt / "data.csv").write_text("\n".join(gt_rows) + "\n")
    return images


@pytest.fixture
def euroc(tmp_path):
    root = tmp_path / "MH_01_easy"
    return root, write_mav0(root)


def T_BS(values):
    return np.array(values).reshape(4, 4)


def test_calibration_extrinsics_and_timestamps_come_from_the_asl_files(euroc):
    root, _ = euroc
    seq = read_sequence(root)
    I = seq.intrinsics
    assert seq.meta["source"] == "euroc" and (I.fx, I.fy, I.cx, I.cy, I.width, I.height) == (*CAM0_K, W, H)
    assert seq.meta["distortion"]["coefficients"] == list(CAM0_D)
    assert np.array_equal(seq.meta["timestamps_ns"], T0_NS + FRAME_NS * np.arange(5))
    assert np.allclose(seq.timestamps_s, (T0_NS + FRAME_NS * np.arange(5)) * 1e-9, rtol=0, atol=1e-6)
    # T_left_right maps right-camera points to the left camera: as recorded, the right camera sits
    # ~11 cm to the +x, turned 0.8 deg about x; rectified (the default), a pure x translation of the
    # same length, with R1 and R2 turning each camera onto the rectified pair
    raw = read_euroc(root, undistort=False).T_left_right
    assert np.allclose(raw, np.linalg.inv(T_BS(CAM0_T_BS)) @ T_BS(CAM1_T_BS))
    assert abs(raw[0, 3] - 0.110) < BASELINE_TOL_M and abs(raw[1, 3]) < 0.01
    rectified = np.eye(4)
    rectified[0, 3] = np.linalg.norm(raw[:3, 3])
    assert np.allclose(seq.T_left_right, rectified, rtol=0, atol=1e-12)
    R1, R2 = _block(seq.meta["R_rect_cam0"]), _block(seq.meta["R_rect_cam1"])
    assert np.allclose(R1 @ raw @ R2.T, rectified, rtol=0, atol=1e-12)
    assert np.allclose(seq.T_cam_imu @ T_BS(CAM0_T_BS), R1)  # imu0 is the body frame; the left camera turned by R1
    assert np.allclose(seq.imu.accel_m_s2[:, 0], 8.1476917083333333) and len(seq.imu.timestamps_s) == 8
    assert np.allclose(seq.imu.timestamps_s[1], T0_NS * 1e-9, rtol=0, atol=1e-6)
    # imu0/sensor.yaml's noise model reaches the SLAM's IMU factor
    from mvrope.slam.imu_preintegration import ImuNoise
    noise = ImuNoise.from_meta(seq.meta)
    assert (noise.gyro_noise_density, noise.gyro_random_walk, noise.accel_noise_density,
            noise.accel_random_walk) == (1.6968e-04, 1.9393e-05, 2.0e-3, 3.0e-3)


def _block(R):
    T = np.eye(4)
    T[:3, :3] = R
    return T


def test_camera_poses_are_the_body_ground_truth_times_the_camera_extrinsic(euroc):
    root, _ = euroc
    seq = read_euroc(root, undistort=False)
    assert np.allclose(read_euroc(root).T_world_cam[1:], seq.T_world_cam[1:] @ _block(read_euroc(root).meta["R_rect_cam0"]).T)
    valid = seq.meta["T_world_cam_valid"]
    assert valid.tolist() == [False, True, True, True, True]  # frame 0 is 62 ms before the first state
    assert np.all(np.isnan(seq.T_world_cam[0])) and seq.frame(0).T_world_cam is None
    # Frame 1, 12 ms before the first state, takes it; later frames are interpolated.
    assert np.allclose(seq.T_world_cam[1], body_pose(GT_NS[0]) @ T_BS(CAM0_T_BS), atol=TIME_POSE_TOL)
    for k in (2, 3, 4):
        expected = body_pose(T0_NS + k * FRAME_NS) @ T_BS(CAM0_T_BS)
        assert np.allclose(seq.T_world_cam[k], expected, atol=TIME_POSE_TOL)
    gt = seq.meta["groundtruth"]
    assert np.array_equal(gt["timestamps_ns"], GT_NS) and np.allclose(gt["v_m_s"], VELOCITY)
    assert np.allclose(gt["bias_accel_m_s2"][0], [-0.025266, 0.136696, 0.075593])


def test_grey_images_are_replicated_and_right_images_matched_by_stamp(euroc):
    root, images = euroc
    seq = read_euroc(root, undistort=False)
    for k in range(5):
        f = seq.frame(k)
        assert f.color_rgb.shape == (H, W, 3) and all(np.array_equal(f.color_rgb[..., c], images[k]) for c in range(3))
        if k == 3:
            assert f.right_rgb is None
        else:
            assert np.array_equal(f.right_rgb[..., 1], 255 - images[k])
        left_only = seq.frame(k, set())  # what the SLAM reads with the IMU: colour alone
        assert left_only.right_rgb is None and np.array_equal(left_only.color_rgb, f.color_rgb)
    assert read_euroc(root / "mav0", stereo=False).T_left_right is None  # mav0 itself opens too


def _blob_centroid(image):
    g = image[..., 0].astype(np.float64)
    g = np.where(g > 10, g, 0.0)
    v, u = np.mgrid[:g.shape[0], :g.shape[1]]
    return np.array([(g * u).sum(), (g * v).sum()]) / g.sum()


def test_undistortion_moves_a_point_to_its_pinhole_projection(tmp_path):
    fx, fy, cx, cy = CAM0_K
    K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
    pinhole = np.array([690.0, 430.0])  # near a corner, where radial distortion is large
    ray = np.array([[(pinhole[0] - cx) / fx, (pinhole[1] - cy) / fy, 1.0]])
    distorted = cv2.projectPoints(ray, np.zeros(3), np.zeros(3), K, np.array(CAM0_D))[0].reshape(2)
    assert np.linalg.norm(distorted - pinhole) > 20  # the test means something
    v, u = np.mgrid[:H, :W]
    blob = 250 * np.exp(-((u - distorted[0]) ** 2 + (v - distorted[1]) ** 2) / (2 * 1.5 ** 2))
    write_mav0(tmp_path / "seq", images=[np.round(blob).astype(np.uint8)] * 3)
    raw = read_euroc(tmp_path / "seq", undistort=False).frame(0).color_rgb
    assert np.linalg.norm(_blob_centroid(raw) - distorted) < BLOB_TOL_PX
    mono = read_euroc(tmp_path / "seq", stereo=False).frame(0).color_rgb  # no pair to rectify: onto K itself
    assert np.linalg.norm(_blob_centroid(mono) - pinhole) < BLOB_TOL_PX


def _project(K, D, X):
    return cv2.projectPoints(X.reshape(1, 3), np.zeros(3), np.zeros(3), K, np.asarray(D, np.float64))[0].reshape(2)


def _blob(center):
    v, u = np.mgrid[:H, :W]
    return np.round(250 * np.exp(-((u - center[0]) ** 2 + (v - center[1]) ** 2) / (2 * 1.5 ** 2))).astype(np.uint8)


@pytest.mark.parametrize("X_cam0", [(0.5, 0.3, 2.0), (-0.9, -0.5, 1.5), (0.1, -0.05, 4.0)])
def test_the_rectified_pair_sees_a_point_on_one_row_at_the_disparity_of_its_depth(tmp_path, X_cam0):
    # A point seen by both recorded (distorted, unrectified, unequal-K) cameras: after loading, its
    # images lie on one row, at u_left - u_right = f * baseline / z in the rectified left camera,
    # where K (cam0's) projects R1 X. Measured within 0.04 px on all three (blob centroids after
    # bilinear remaps); as recorded the two images are 13-15 px apart vertically.
    K0 = np.array([[CAM0_K[0], 0, CAM0_K[2]], [0, CAM0_K[1], CAM0_K[3]], [0, 0, 1.0]])
    K1 = np.array([[CAM1_K[0], 0, CAM1_K[2]], [0, CAM1_K[1], CAM1_K[3]], [0, 0, 1.0]])
    X0 = np.array(X_cam0)
    T_c1_c0 = np.linalg.inv(T_BS(CAM1_T_BS)) @ T_BS(CAM0_T_BS)
    X1 = T_c1_c0[:3, :3] @ X0 + T_c1_c0[:3, 3]
    left, right = _blob(_project(K0, CAM0_D, X0)), _blob(_project(K1, CAM1_D, X1))
    raw_rows = _project(K0, (0, 0, 0, 0), X0)[1] - _project(K1, (0, 0, 0, 0), X1)[1]
    assert abs(raw_rows) > 3  # as recorded, the pair is off by pixels vertically: the test means something
    write_mav0(tmp_path / "seq", images=[left] * 3, right_images=[right] * 3)
    seq = read_euroc(tmp_path / "seq")
    frame = seq.frame(0)
    (ul, vl), (ur, vr) = _blob_centroid(frame.color_rgb), _blob_centroid(frame.right_rgb)
    X_rect = seq.meta["R_rect_cam0"] @ X0
    expected = _project(K0, (0, 0, 0, 0), X_rect)
    assert np.linalg.norm([ul, vl] - expected) < BLOB_TOL_PX
    assert abs(vl - vr) < BLOB_TOL_PX
    assert abs((ul - ur) - CAM0_K[0] * seq.T_left_right[0, 3] / X_rect[2]) < BLOB_TOL_PX


def _replace(path, old, new):
    path.write_text(path.read_text().replace(old, new))


@pytest.mark.parametrize("damage, culprit, problem", [
    (lambda m: (m / "cam0" / "data.csv").write_text("#timestamp [ns],filename\n1,1.png\nx,2.png\n"),
     "cam0/data.csv", "line 3"),
    (lambda m: (m / "cam0" / "sensor.yaml").unlink(), "cam0/sensor.yaml", "file not found"),
    (lambda m: _replace(m / "cam0" / "sensor.yaml", "intrinsics:", "intrinsic:"), "cam0/sensor.yaml",
     "missing key 'intrinsics'"),
    (lambda m: _replace(m / "cam0" / "sensor.yaml", "rows: 4", "rows: [4"), "cam0/sensor.yaml", "not valid YAML"),
    (lambda m: _replace(m / "cam1" / "sensor.yaml", "0.999598781151", "1.999598781151"), "cam1/sensor.yaml",
     "not a rigid"),
    (lambda m: _replace(m / "state_groundtruth_estimate0" / "data.csv", "14036", "24036"),
     "state_groundtruth_estimate0/data.csv", "no ground-truth state"),
    (lambda m: (m / "state_groundtruth_estimate0" / "data.csv").write_text(GT_HEADER + "\n1,2,3\n"),
     "state_groundtruth_estimate0/data.csv", "line 2: expected 17"),
    (lambda m: (m / "imu0" / "data.csv").write_text(IMU_HEADER + "\n1,2,3\n"), "imu0/data.csv", "line 2"),
    (lambda m: (m / "cam1" / "data.csv").write_text("#timestamp [ns],filename\n7,7.png\n"), "cam1/data.csv",
     "no timestamp in common"),
])
def test_bad_sequence_files_are_input_errors_naming_the_file(euroc, damage, culprit, problem):
    root, _ = euroc
    damage(root / "mav0")
    with pytest.raises(InputFileError, match=problem) as info:
        read_euroc(root)
    assert culprit in str(info.value) and "\n" not in str(info.value)


@pytest.mark.parametrize("damage, problem", [
    (lambda p: p.unlink(), "file not found"),
    (lambda p: p.write_bytes(p.read_bytes()[:120]), "not a readable image"),
    (lambda p: cv2.imwrite(str(p), np.zeros((240, 376), np.uint8)), "does not match"),
])
def test_bad_images_are_input_errors_naming_the_image(euroc, damage, problem):
    root, _ = euroc
    path = root / "mav0" / "cam0" / "data" / f"{T0_NS + 2 * FRAME_NS}.png"
    damage(path)
    seq = read_euroc(root)
    with pytest.raises(InputFileError, match=problem) as info:
        seq.frame(2)
    assert path.name in str(info.value)
