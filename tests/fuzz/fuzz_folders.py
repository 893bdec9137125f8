"""Small valid files and folders of every format the project reads, for the fuzz harness and the
untrusted-input tests. Images are 16x12 (W != H), intrinsics have fx != fy and cx != cy."""

from __future__ import annotations

import json
import pickle
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from mvrope.io.imu_csv import format_imu_csv
from mvrope.io.nocs_coord import encode_coord_rgb
from mvrope.io.sequence_folder import FrameRecord, SequenceWriter
from mvrope.types import ImuSamples, Intrinsics

W, H = 16, 12
INTRINSICS = Intrinsics(20.0, 21.0, 7.5, 5.0, W, H)
T_OBJ = np.array([[0.1, 0.0, 0.0, 0.01], [0.0, 0.0, -0.1, 0.02], [0.0, 0.1, 0.0, 0.5], [0.0, 0.0, 0.0, 1.0]])
"""sRT of the one object (a mug, s = 0.1 m) in the camera frame."""


def write_bgr(path, rgb) -> None:
    assert cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))


def _frame_images(k: int, rng: np.random.Generator):
    color = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
    depth_mm = np.full((H, W), 500 + k, np.uint16)
    mask = np.full((H, W), 255, np.uint8)
    mask[3:8, 4:10] = 1
    v, u = np.mgrid[0:H, 0:W].astype(np.float32)
    canonical = np.stack([(u - 7) / 20, (v - 5) / 20, (u + v - 12) / 40], axis=-1)  # a tilted plane
    coord = np.where(mask[..., None] == 1, encode_coord_rgb(canonical), 0).astype(np.uint8)
    return color, depth_mm, mask, coord


def gt_dict() -> dict:
    """One frame's ground truth as the project writes it (one mug, inst_id 1)."""
    return {"gt_class_ids": np.array([6], np.int32), "gt_RTs": T_OBJ[None].copy(),
            "gt_scales": np.array([[0.8, 0.5, 0.4]]), "gt_handle_visibility": np.array([True]),
            "inst_ids": np.array([1], np.int32), "image_path": "0000"}


def result_dict() -> dict:
    """A result pickle's dict (official NOCS format): one ground truth, one prediction."""
    d = gt_dict()
    d.update({"pred_class_ids": np.array([6], np.int32), "pred_RTs": T_OBJ[None].copy(),
              "pred_scales": np.array([[0.8, 0.5, 0.4]]), "pred_scores": np.array([0.9], np.float32)})
    return d


def write_project_sequence(out: Path, n_frames: int = 2, depth_scale: float = 1000.0) -> Path:
    """A sequence folder as ``mvrope generate`` writes it: stereo, IMU, one object."""
    rng = np.random.default_rng(0)
    t = np.arange(n_frames) * 0.1
    T = np.tile(np.eye(4), (n_frames, 1, 1))
    T[:, 0, 3] = 0.05 * np.arange(n_frames)
    imu_t = np.arange(6) * 0.05
    imu = ImuSamples(imu_t, np.zeros((6, 3)), np.tile([0.0, 0.0, 9.81], (6, 1)))
    T_left_right = np.eye(4)
    T_left_right[0, 3] = 0.12
    with SequenceWriter(out) as writer:
        for k in range(n_frames):
            color, depth_mm, mask, coord = _frame_images(k, rng)
            depth = np.round(depth_mm.astype(np.float64) * depth_scale / 1000.0).astype(np.uint16)
            writer.add_frame(k, FrameRecord(color, depth, depth, mask, coord, ("1 6 mug_test",), gt_dict(),
                                            right_rgb=color[:, ::-1].copy()))
        objects = [{"inst_id": 1, "class_id": 6, "category": "mug", "model_name": "mug_test",
                    "T_world_obj": T_OBJ.tolist(), "scale": [0.08, 0.05, 0.04], "nocs_scale": [0.8, 0.5, 0.4],
                    "symmetric": False}]
        return writer.finish({"schema": "mvrope-sequence/1", "seed": 0, "intrinsics": INTRINSICS.to_dict(),
                              "depth_scale": depth_scale, "timestamps": t.tolist(), "sensors": {"imu": "ideal"},
                              "T_cam_imu": np.eye(4).tolist(), "T_left_right": T_left_right.tolist()},
                             t, T, objects, extra_files={"imu.csv": format_imu_csv(imu).encode(),
                                                         "imu_gt.csv": format_imu_csv(imu).encode()})


def write_mask_folder(out: Path, n_frames: int = 2) -> Path:
    """A user's mask folder (``mvrope run --masks DIR``): NNNN_mask.png and NNNN_meta.txt."""
    out.mkdir(parents=True)
    rng = np.random.default_rng(1)
    for k in range(n_frames):
        _, _, mask, _ = _frame_images(k, rng)
        assert cv2.imwrite(str(out / f"{k:04d}_mask.png"), mask)
        (out / f"{k:04d}_meta.txt").write_text("1 6 mug_test\n")
    return out


def tum_trajectory_text(n: int = 4) -> str:
    lines = ["# timestamp tx ty tz qx qy qz qw"]
    for k in range(n):
        q = Rotation.from_rotvec([0.0, 0.1 * k, 0.0]).as_quat()
        lines.append(" ".join(repr(float(v)) for v in (0.1 * k, 0.01 * k, 0.0, 0.5, *q)))
    return "\n".join(lines) + "\n"


def write_tum_rgbd(folder: Path, n_frames: int = 3) -> Path:
    """A TUM RGB-D sequence folder: rgb.txt, depth.txt, groundtruth.txt, accelerometer.txt."""
    (folder / "rgb").mkdir(parents=True)
    (folder / "depth").mkdir()
    rng = np.random.default_rng(2)
    rgb_lines, depth_lines = ["# timestamp filename"], ["# timestamp filename"]
    for k in range(n_frames):
        tr, td = 1305031102.175304 + 0.033 * k, 1305031102.160407 + 0.033 * k
        write_bgr(folder / "rgb" / f"{tr:.6f}.png", rng.integers(0, 256, (H, W, 3), dtype=np.uint8))
        assert cv2.imwrite(str(folder / "depth" / f"{td:.6f}.png"), np.full((H, W), 5000 + k, np.uint16))
        rgb_lines.append(f"{tr:.6f} rgb/{tr:.6f}.png")
        depth_lines.append(f"{td:.6f} depth/{td:.6f}.png")
    (folder / "rgb.txt").write_text("\n".join(rgb_lines) + "\n")
    (folder / "depth.txt").write_text("\n".join(depth_lines) + "\n")
    gt = ["# timestamp tx ty tz qx qy qz qw"]
    for k in range(12):
        t = 1305031102.15 + 0.01 * k
        gt.append(f"{t:.4f} {0.001 * k:.4f} 0.0 1.0 0.0 0.0 {0.01 * k:.4f} 1.0")
    (folder / "groundtruth.txt").write_text("\n".join(gt) + "\n")
    (folder / "accelerometer.txt").write_text("# timestamp ax ay az\n1305031102.1600 -0.1069 8.9599 -4.3018\n"
                                               "1305031102.1700 -0.0958 8.9499 -4.2443\n")
    return folder


EUROC_T0_NS = 1403636579763555584


def _euroc_camera_yaml(T_BS: np.ndarray, K, D, resolution=(W, H)) -> str:
    rows = ",\n         ".join(", ".join(repr(float(v)) for v in T_BS[r]) for r in range(4))
    return ("%YAML:1.0\nsensor_type: camera\ncomment: VI-Sensor cam\nT_BS:\n  cols: 4\n  rows: 4\n"
            f"  data: [{rows}]\nrate_hz: 20\nresolution: [{resolution[0]}, {resolution[1]}]\n"
            f"camera_model: pinhole\nintrinsics: [{', '.join(map(repr, K))}] #fu, fv, cu, cv\n"
            f"distortion_model: radial-tangential\ndistortion_coefficients: [{', '.join(map(repr, D))}]\n")


def write_euroc(root: Path, n_frames: int = 3, cam1_resolution=(W, H)) -> Path:
    """A EuRoC MAV folder (ASL layout): cam0, cam1, imu0, state_groundtruth_estimate0."""
    mav = root / "mav0"
    T0 = np.eye(4)
    T1 = np.eye(4)
    T1[0, 3] = 0.11
    rng = np.random.default_rng(3)
    for cam, T_BS, K, D, size in (("cam0", T0, (20.0, 21.0, 7.5, 5.0), (-0.28, 0.07, 0.0002, 1.7e-05), (W, H)),
                                  ("cam1", T1, (20.5, 21.5, 7.0, 5.5), (-0.28, 0.07, -0.0001, -3.5e-05),
                                   cam1_resolution)):
        (mav / cam / "data").mkdir(parents=True)
        (mav / cam / "sensor.yaml").write_text(_euroc_camera_yaml(T_BS, K, D, size))
        lines = ["#timestamp [ns],filename"]
        for k in range(n_frames):
            ns = EUROC_T0_NS + k * 50_000_000
            assert cv2.imwrite(str(mav / cam / "data" / f"{ns}.png"),
                               rng.integers(0, 256, (size[1], size[0]), dtype=np.uint8))
            lines.append(f"{ns},{ns}.png")
        (mav / cam / "data.csv").write_text("\n".join(lines) + "\n")
    (mav / "imu0").mkdir()
    (mav / "imu0" / "sensor.yaml").write_text(
        "sensor_type: imu\nT_BS:\n  cols: 4\n  rows: 4\n  data: [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0,"
        " 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0]\nrate_hz: 200\ngyroscope_noise_density: 1.6968e-04\n"
        "gyroscope_random_walk: 1.9393e-05\naccelerometer_noise_density: 2.0000e-3\n"
        "accelerometer_random_walk: 3.0000e-3\n")
    imu = ["#timestamp [ns],w_RS_S_x [rad s^-1],w_RS_S_y [rad s^-1],w_RS_S_z [rad s^-1],"
           "a_RS_S_x [m s^-2],a_RS_S_y [m s^-2],a_RS_S_z [m s^-2]"]
    for k in range(6):
        imu.append(f"{EUROC_T0_NS - 5_000_000 + k * 25_000_000},-0.0991,0.1473,0.0272,8.1477,-0.3759,-2.4")
    (mav / "imu0" / "data.csv").write_text("\n".join(imu) + "\n")
    gt_dir = mav / "state_groundtruth_estimate0"
    gt_dir.mkdir()
    gt = ["#timestamp, p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], q_RS_x [], q_RS_y [], q_RS_z [], "
          "v_RS_R_x [m s^-1], v_RS_R_y [m s^-1], v_RS_R_z [m s^-1], b_w_RS_S_x [rad s^-1], b_w_RS_S_y [rad s^-1], "
          "b_w_RS_S_z [rad s^-1], b_a_RS_S_x [m s^-2], b_a_RS_S_y [m s^-2], b_a_RS_S_z [m s^-2]"]
    for k in range(30):
        ns = EUROC_T0_NS + k * 5_000_000
        gt.append(f"{ns},{4.6 + 0.001 * k},-1.78,0.78,0.53,-0.15,-0.82,{-0.01 * k},0.3,-0.1,0.2,"
                  "-0.003172,0.021267,0.078502,-0.025266,0.136696,0.075593")
    (gt_dir / "data.csv").write_text("\n".join(gt) + "\n")
    return root


def write_nocs_real(folder: Path, gt_dir: Path, n_frames: int = 2) -> tuple[Path, Path]:
    """A NOCS REAL275 scene folder (3-column meta, uint16 mm depth) and a folder of its
    ground-truth pickles as the release's nocs_results hold them."""
    folder.mkdir(parents=True)
    gt_dir.mkdir(parents=True)
    rng = np.random.default_rng(4)
    for k in range(n_frames):
        color, depth_mm, mask, coord = _frame_images(k, rng)
        stem = folder / f"{k:04d}"
        write_bgr(f"{stem}_color.png", color)
        assert cv2.imwrite(f"{stem}_depth.png", depth_mm)
        assert cv2.imwrite(f"{stem}_mask.png", mask)
        write_bgr(f"{stem}_coord.png", coord)
        (folder / f"{k:04d}_meta.txt").write_text("1 6 mug_daniel_norm\n2 4 can_arizona_tea_norm\n")
        gt = {"image_path": f"data/real/test/{folder.name}/{k:04d}", "gt_class_ids": np.array([6]),
              "gt_RTs": T_OBJ[None].copy(), "gt_scales": np.array([[0.8, 0.5, 0.4]]),
              "gt_handle_visibility": np.array([1])}
        (gt_dir / f"results_test_{folder.name}_{k:04d}.pkl").write_bytes(pickle.dumps(gt, protocol=2))
    return folder, gt_dir


SCENE_TOML = """\
seed = 3
frames = 4

[objects]
count = [1, 2]
categories = ["mug", "can"]

[[object]]
category = "bowl"

[camera]
width = 64
height = 48
trajectory = "orbit"
radius_m = 0.6

[sensors]
depth = "structure"
stereo = true
imu = "euroc"

[sensors.depth_params]
noise_scale = 2.0
"""


def write_json(path: Path, value) -> None:
    path.write_text(json.dumps(value, indent=2) + "\n")
