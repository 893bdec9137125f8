"""`mvrope run` on a EuRoC MAV recording whose images carry radial-tangential lens distortion
(issue 13): a generated stereo sequence with an IMU written out in the ASL layout
(mav0/cam0, cam1: data.csv, data/<ns>.png, sensor.yaml with T_BS, intrinsics and radtan
coefficients; imu0; state_groundtruth_estimate0), each image distorted with the coefficients its
sensor.yaml gives, and cam1 recorded as the release's is: turned 0.8 deg from cam0 (MH_01's
relative rotation) with its own K, so the pair is not rectified. The reader undistorts and
rectifies on load; the whole pipeline runs on the stereo pair (``--scale stereo``), and the
trajectory and objects are scored against the generated truth.

Masks: the pipeline pairs a ``--masks DIR`` mask with the frame as the reader loads it (the
predictor reads ``frame.color_rgb`` under it, registration the keyframe's depth, both in the
undistorted, rectified pinhole image ``Sequence.intrinsics`` describes), so a user's segmenter
runs on the loaded frames. The generated masks are turned into that image (the rectifying
rotation R1, a homography; nearest neighbour).
"""

import json
import shutil
import tomllib

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fused_objects import nearest_fused_objects
from mvrope.cli import main as mvrope_main
from mvrope.geometry.transforms import invert_transform
from mvrope.io.readers import read_euroc, read_sequence
from mvrope.io.tum import read_tum
from sim.config import PRESET_DIR, scene_config_from_dict
from sim.generator import generate_sequence

W, H = 376, 240
"""Half EuRoC's 752x480, which keeps the run short."""
CAM0_K = (229.327, 228.648, 183.3575, 123.9375)
"""EuRoC cam0's (458.654, 457.296, 367.215, 248.375) at half size (cx' = (cx + 0.5) / 2 - 0.5):
the same 79 deg field of view, so the same normalised radii the coefficients act on."""
CAM0_D = (-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05)
CAM1_D = (-0.28368365, 0.07451284, -0.00010473, -3.55590700e-05)
"""EuRoC cam0 and cam1 radtan coefficients (k1, k2, p1, p2; MH_01_easy sensor.yaml): barrel
distortion moving the image corners 48 px inwards at this size (the median pixel 9 px). They act
on normalised coordinates, so they need no scaling with the image. cam1 gets its own, as in the
release, so a reader that undistorted it with cam0's would show."""
CAM1_K = (228.7935, 228.067, 189.7495, 127.369)
"""EuRoC cam1's (457.587, 456.134, 379.999, 255.238) at half size: 6 px right of cam0's centre."""
CAM1_ROTVEC_DEG = (0.80733943, -0.02061003, 0.1326214)
"""MH_01's cam0-to-cam1 rotation (of inv(T_BS cam0) @ T_BS cam1) as a rotation vector: 0.8 deg
about x, 3 px of vertical disparity at this size if left unrectified."""
CAM1_ROTATION = Rotation.from_rotvec(np.radians(CAM1_ROTVEC_DEG)).as_matrix()
BASELINE_M = 0.110
"""EuRoC's stereo baseline (the release quotes 0.110 m)."""
T0_NS = 1403636579763555584  # MH_01_easy's first cam0 stamp
FPS = 20.0  # EuRoC's camera rate
FRAMES = 30
UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
"""cv2.undistortPoints's default 5 iterations leave up to 0.15 px at the corners with k1 = -0.28
(measured by projecting back); these leave 1e-12 px."""

INTERIOR_PX = 6
"""Image differences are taken this far inside the border (bilinear resampling near the edge
and the anti-aliasing blur mix in the outside)."""
UNDISTORTED_MAD_DN = 1.0
"""Loaded frames against the rendering turned onto the rectified camera, mean absolute difference
over the interior (8-bit levels): measured 0.57-0.61 on both cameras, first and last frame. Not 0:
the image went through two bilinear resamplings (the lens model here, the reader's undistortion
and rectification), which soften the textured table."""
RAW_MAD_DN = 20.0
"""The same frames as recorded (``undistort=False``) differ by 34-39 levels (measured 33.9-39.3):
the interior moves by 9 px (median) to 44 px. The bound sits far from both measurements."""
ATE_M = 0.0015
"""1.5 mm: measured 0.31 mm over the 8 keyframes (all 30 frames integrated). With SE(3) alignment
a scale error s over this ~0.34 m arc gives an ATE of about s * 0.1 m, so the bound catches a
scale off by 1.5 % (EuRoC's 0.110 m baseline read as the generator's default 0.12 m would be 9 %).
Before the reader rectified the pair, the stereo factor refused this recording (StereoSetupError)."""
CENTRE_ERROR_M = 0.03
"""Every generated object is found, of its class, near its true centre: within 3 cm (measured with
the shipped predictor: bowl 4.5 mm, bottle 7.6 mm, can 22 mm), the camera within CAMERA_CENTRE_ERROR_M."""
CAMERA_CENTRE_ERROR_M = 0.10
"""The camera's NOCS map is the shipped predictor's weakest (test_recording_runs.py measures 8.0 cm
on TUM); here 7.8 cm. The nearest object of another class is 15 cm away, so a swap still fails."""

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
GT_HEADER = ("#timestamp, p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], q_RS_x [], q_RS_y [], q_RS_z [], "
             "v_RS_R_x [m s^-1], v_RS_R_y [m s^-1], v_RS_R_z [m s^-1], b_w_RS_S_x [rad s^-1], "
             "b_w_RS_S_y [rad s^-1], b_w_RS_S_z [rad s^-1], b_a_RS_S_x [m s^-2], b_a_RS_S_y [m s^-2], "
             "b_a_RS_S_z [m s^-2]")


def camera_yaml(comment, T_BS, K, D):
    """A cam0/cam1 sensor.yaml as the release writes it (T_BS row-major, 17 digits here)."""
    rows = ",\n         ".join(", ".join(repr(float(v)) for v in T_BS[r]) for r in range(4))
    return ("# General sensor definitions.\nsensor_type: camera\n"
            f"comment: {comment}\n\n# Sensor extrinsics wrt. the body-frame.\nT_BS:\n  cols: 4\n  rows: 4\n"
            f"  data: [{rows}]\n\n# Camera specific definitions.\nrate_hz: 20\nresolution: [{W}, {H}]\n"
            f"camera_model: pinhole\nintrinsics: [{', '.join(map(repr, K))}] #fu, fv, cu, cv\n"
            "distortion_model: radial-tangential\n"
            f"distortion_coefficients: [{', '.join(map(repr, D))}]\n\n")


def K_matrix(fx, fy, cx, cy):
    return np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])


def record(image, K_rendered, K, D, R=np.eye(3), interpolation=cv2.INTER_LINEAR):
    """What a camera at the rendering's centre, turned by R (x_rendered = R x_camera), with K and
    radtan coefficients D records: each recorded pixel's undistorted ray, turned into the rendered
    camera, samples the rendering (a homography for the turn). The corners, which see beyond the
    rendered field of view, stay black; the reader's undistortion onto K never reads them."""
    u, v = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    pinhole = cv2.undistortPoints(np.stack([u, v], -1).reshape(-1, 1, 2), K, np.asarray(D), P=K,
                                  criteria=UNDISTORT_CRITERIA).reshape(-1, 2)
    rays = np.linalg.inv(K) @ np.c_[pinhole, np.ones(len(pinhole))].T
    src = K_rendered @ R @ rays
    src = (src[:2] / src[2]).T.reshape(H, W, 2).astype(np.float32)
    return cv2.remap(image, src[..., 0], src[..., 1], interpolation, borderMode=cv2.BORDER_CONSTANT)


def turn(image, K, R, interpolation=cv2.INTER_LINEAR, border=0):
    """The pinhole image on K of a camera turned by R (x_new = R x_old) about its centre."""
    return cv2.warpPerspective(image, K @ R @ np.linalg.inv(K), (W, H), flags=interpolation,
                               borderMode=cv2.BORDER_CONSTANT, borderValue=border)


def write_euroc(generated, root):
    """The generated sequence as root/mav0 in the ASL layout; returns (mav0 folder, generated Sequence).

    Colour PNGs: a real EuRoC camera records 8-bit grey, which the reader replicates to RGB, but
    the reader keeps colour PNGs as colour and the shipped NOCS predictor was trained on colour.
    The body frame is the IMU's (its T_BS the identity); cam0's T_BS is the rig's inv(T_cam_imu)
    (EuRoC cam0's own calibration in the generator) and cam1's is cam0's times T_left_right.
    """
    seq = read_sequence(generated)
    mav = root / "mav0"
    K = K_matrix(*CAM0_K)
    T_B_cam0 = invert_transform(seq.T_cam_imu)
    T_rendered_cam1 = np.eye(4)
    T_rendered_cam1[:3, :3] = CAM1_ROTATION
    cameras = (("cam0", T_B_cam0, CAM0_K, CAM0_D, np.eye(3)),
               ("cam1", T_B_cam0 @ seq.T_left_right @ T_rendered_cam1, CAM1_K, CAM1_D, CAM1_ROTATION))
    ns = T0_NS + np.round(seq.timestamps_s * 1e9).astype(np.int64)
    for cam, T_BS, K_cam, D, R in cameras:
        (mav / cam / "data").mkdir(parents=True)
        (mav / cam / "sensor.yaml").write_text(camera_yaml(f"VI-Sensor {cam} (MT9M034)", T_BS, K_cam, D))
        lines = ["#timestamp [ns],filename"]
        for k, t in enumerate(ns):
            frame = seq.frame(k)
            rgb = frame.color_rgb if cam == "cam0" else frame.right_rgb
            recorded = record(rgb, K, K_matrix(*K_cam), D, R)
            cv2.imwrite(str(mav / cam / "data" / f"{t}.png"), cv2.cvtColor(recorded, cv2.COLOR_RGB2BGR))
            lines.append(f"{t},{t}.png")
        (mav / cam / "data.csv").write_text("\n".join(lines) + "\n")
    (mav / "imu0").mkdir()
    (mav / "imu0" / "sensor.yaml").write_text(IMU_YAML)
    imu_lines = (generated / "imu.csv").read_text().splitlines()  # integer ns from t = 0, EuRoC's columns
    shifted = [f"{T0_NS + int(ns)},{rest}" for ns, rest in (line.split(",", 1) for line in imu_lines[1:])]
    (mav / "imu0" / "data.csv").write_text("\n".join([imu_lines[0], *shifted]) + "\n")
    gt = mav / "state_groundtruth_estimate0"
    gt.mkdir()
    T_world_body = seq.T_world_cam @ seq.T_cam_imu
    velocity = np.gradient(T_world_body[:, :3, 3], seq.timestamps_s, axis=0)
    rows = [GT_HEADER]
    for t, T, v in zip(ns, T_world_body, velocity):
        x, y, z, w = Rotation.from_matrix(T[:3, :3]).as_quat()
        rows.append(f"{t}," + ",".join(repr(float(a)) for a in (*T[:3, 3], w, x, y, z, *v, *[0.0] * 6)))
    (gt / "data.csv").write_text("\n".join(rows) + "\n")
    return mav, seq


def write_masks(sequence_dir, out, R_rect):
    """A user's segmenter output on the loaded (undistorted, rectified) frames: the generated masks
    turned by the rectifying rotation, NNNN_mask.png and NNNN_meta.txt."""
    out.mkdir()
    for path in sorted(sequence_dir.glob("*_mask.png")):
        mask = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        cv2.imwrite(str(out / path.name), turn(mask, K_matrix(*CAM0_K), R_rect, cv2.INTER_NEAREST, border=255))
    for path in sorted(sequence_dir.glob("*_meta.txt")):
        shutil.copy(path, out / path.name)


def make_recording(root):
    d = tomllib.loads((PRESET_DIR / "small.toml").read_text())
    d.update(frames=FRAMES, seed=5)
    fx, fy, cx, cy = CAM0_K
    d["camera"].update(sweep_deg=1.0 * FRAMES, width=W, height=H, fx=fx, fy=fy, cx=cx, cy=cy, fps=FPS)
    d["sensors"] = {"depth": "ideal", "stereo": True, "stereo_baseline_m": BASELINE_M, "imu": "euroc"}
    generate_sequence(scene_config_from_dict(d), root / "generated")
    mav, seq = write_euroc(root / "generated", root / "MH_00_mvrope")
    write_masks(root / "generated", root / "masks", read_euroc(mav.parent).meta["R_rect_cam0"])
    return mav.parent, seq


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    root = tmp_path_factory.mktemp("euroc")
    euroc, seq = make_recording(root)
    return root, euroc, seq


def interior_mad(a, b):
    m = INTERIOR_PX
    return float(np.abs(a[m:-m, m:-m].astype(np.float64) - b[m:-m, m:-m]).mean())


def test_loaded_frames_are_the_rendering_turned_onto_the_rectified_pair_and_raw_ones_are_not(recording):
    _, euroc, generated = recording
    loaded, raw = read_euroc(euroc), read_euroc(euroc, undistort=False)
    R1, R2 = loaded.meta["R_rect_cam0"], loaded.meta["R_rect_cam1"]
    T_rect = np.eye(4)
    T_rect[:3, :3] = R1
    assert np.allclose(loaded.T_left_right, generated.T_left_right, atol=1e-9)  # rectified: the rendered baseline
    assert not np.allclose(raw.T_left_right[:3, :3], np.eye(3), atol=1e-3)  # as recorded: turned
    assert np.allclose(loaded.T_cam_imu, T_rect @ generated.T_cam_imu, atol=1e-9)
    assert loaded.meta["distortion"]["coefficients"] == list(CAM0_D)
    assert loaded.meta["right_distortion"]["coefficients"] == list(CAM1_D)
    # body pose times cam0's T_BS, turned onto the rectified left camera
    assert np.allclose(loaded.T_world_cam, generated.T_world_cam @ invert_transform(T_rect), atol=1e-9)
    K = K_matrix(*CAM0_K)
    expected_turn = {"color_rgb": R1, "right_rgb": R2 @ CAM1_ROTATION.T}  # rendered camera -> rectified one
    for k in (0, FRAMES - 1):
        truth, u, r = generated.frame(k), loaded.frame(k), raw.frame(k)
        for side, R in expected_turn.items():
            expected = turn(getattr(truth, side), K, R)
            mad_u, mad_r = interior_mad(getattr(u, side), expected), interior_mad(getattr(r, side), expected)
            print(k, side, "mean abs difference to the turned rendering (DN): loaded", mad_u, "raw", mad_r)
            assert mad_u < UNDISTORTED_MAD_DN and mad_r > RAW_MAD_DN


def test_distorted_euroc_stereo_recording_runs_the_whole_pipeline(recording, capsys):
    root, euroc, generated = recording
    out = root / "out"
    assert mvrope_main(["run", str(euroc), "--out", str(out), "--scale", "stereo", "--masks", str(root / "masks"),
                        "--no-progress"]) == 0
    assert "keyframes" in capsys.readouterr().out
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["config"]["oracle_poses"] is False and metrics["config"]["oracle_nocs"] is False
    assert metrics["slam"]["n_frames"] == FRAMES and metrics["slam"]["frames_not_integrated"] == []
    print("trajectory:", metrics["trajectory"])
    assert metrics["trajectory"]["ate_rmse_m"] < ATE_M
    trajectory = read_tum(out / "trajectory.txt")
    assert len(trajectory.timestamps_s) == metrics["n_keyframes"]
    nearest = nearest_fused_objects(out, root / "generated")
    print("nearest fused object per generated one (m, class, true class):", nearest)
    assert all(d < (CAMERA_CENTRE_ERROR_M if true == "camera" else CENTRE_ERROR_M) and found == true
               for d, found, true in nearest), nearest
