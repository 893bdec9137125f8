"""``mvrope export --format tum``: the TUM RGB-D folder reads back through the project's TUM reader
and evo to the sequence's frames, depth, poses and accelerometer; the lens stays in ORB-SLAM3's and
DROID-SLAM's terms, and the images stay as recorded."""

import shutil

import cv2
import numpy as np
import pytest
from evo.tools.file_interface import read_tum_trajectory_file

from export_helpers import POSE_TOL, padded_radtan
from mvrope.errors import InputFileError
from mvrope.export.tum_rgbd import TUM_DEPTH_MAX_M, depth_to_tum_png
from mvrope.io.readers import detect_kind, read_mvrope_folder, read_tum_rgbd


def test_tum_export_reads_back_to_the_same_frames_depth_poses_and_accelerometer(generated, exported):
    seq = read_mvrope_folder(generated("pinhole"), undistort=False)
    out = exported("pinhole", "tum")
    assert detect_kind(out) == "tum"
    tum = read_tum_rgbd(out)
    assert len(tum) == len(seq) and np.array_equal(tum.timestamps_s, seq.timestamps_s)
    assert tum.intrinsics == seq.intrinsics and tum.meta["intrinsics_source"] == "calibration.yaml"
    assert np.abs(tum.T_world_cam - seq.T_world_cam).max() < POSE_TOL
    for i in range(len(seq)):
        a, b = seq.frame(i), tum.frame(i)
        assert np.array_equal(a.color_rgb, b.color_rgb)
        # millimetres in the sequence, 1/5000 m in TUM: the same numbers, so the same float32 metres
        assert b.depth_m.dtype == np.float32 and np.array_equal(a.depth_m, b.depth_m)
    accel = tum.meta["accelerometer"]
    assert np.array_equal(accel["timestamps_s"], seq.imu.timestamps_s)
    assert np.array_equal(accel["accel_m_s2"], seq.imu.accel_m_s2)


def test_tum_depth_pngs_hold_5000_units_per_metre_and_zero_where_there_is_no_reading(generated, exported):
    seq = read_mvrope_folder(generated("pinhole"))
    out = exported("pinhole", "tum")
    name = (out / "depth.txt").read_text().splitlines()[4].split()[1]  # frame 1, after 3 comment lines
    raw = cv2.imread(str(out / name), cv2.IMREAD_UNCHANGED)
    mm = cv2.imread(str(generated("pinhole") / "0001_depth.png"), cv2.IMREAD_UNCHANGED)
    assert raw.dtype == np.uint16 and np.array_equal(raw.astype(np.int64), 5 * mm.astype(np.int64))
    assert np.any(raw == 0) and np.array_equal(raw == 0, seq.frame(1).depth_m == 0)


def test_depth_beyond_what_a_tum_png_holds_becomes_no_reading_and_is_counted():
    depth_m = np.array([[0.0, 1.0, TUM_DEPTH_MAX_M, TUM_DEPTH_MAX_M + 0.001, np.nan]], dtype=np.float32)
    png, lost = depth_to_tum_png(depth_m)
    assert png.dtype == np.uint16 and png.tolist() == [[0, 5000, 65535, 0, 0]] and lost == 1


def test_evo_reads_the_exported_tum_ground_truth_as_the_same_trajectory(generated, exported):
    seq = read_mvrope_folder(generated("pinhole"))
    traj = read_tum_trajectory_file(exported("pinhole", "tum") / "groundtruth.txt")
    assert np.array_equal(traj.timestamps, seq.timestamps_s)
    assert np.abs(np.stack(traj.poses_se3) - seq.T_world_cam).max() < POSE_TOL


def _opencv_settings(path):
    """calibration.yaml as ORB-SLAM3 reads it: OpenCV's FileStorage."""
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    assert fs.isOpened()
    return fs


def test_a_d435_lens_is_kept_in_orb_slam3_and_droid_slam_terms_and_its_images_as_recorded(generated, exported):
    seq = read_mvrope_folder(generated("d435"), undistort=False)
    lens = seq.meta["distortion"]
    assert lens["model"] == "radtan" and len(lens["coefficients"]) == 5
    out = exported("d435", "tum")
    fs = _opencv_settings(out / "calibration.yaml")
    I = seq.intrinsics
    assert fs.getNode("Camera.type").string() == "PinHole" and fs.getNode("File.version").string() == "1.0"
    assert [fs.getNode(f"Camera1.{k}").real() for k in ("fx", "fy", "cx", "cy")] == [I.fx, I.fy, I.cx, I.cy]
    assert [fs.getNode(f"Camera1.{k}").real() for k in ("k1", "k2", "p1", "p2", "k3")] == lens["coefficients"]
    assert fs.getNode("RGBD.DepthMapFactor").real() == 5000.0
    assert fs.getNode("Camera.width").isInt() and fs.getNode("Camera.fps").isInt()
    calib = np.loadtxt(out / "camera.txt")  # DROID-SLAM's demo reads it so: fx fy cx cy k1 k2 p1 p2 k3
    assert calib.tolist() == [I.fx, I.fy, I.cx, I.cy, *lens["coefficients"]]
    tum = read_tum_rgbd(out)
    assert tum.intrinsics == I and tum.meta["distortion"]["model"] == "radtan"
    assert np.array_equal(padded_radtan(tum.meta["distortion"]["coefficients"]), padded_radtan(lens["coefficients"]))
    undistorted = read_mvrope_folder(generated("d435")).frame(0).color_rgb
    exported_image = tum.frame(0).color_rgb
    assert np.array_equal(exported_image, seq.frame(0).color_rgb) and not np.array_equal(exported_image, undistorted)


def test_a_fisheye_lens_is_kannala_brandt_for_orb_slam3_and_gets_no_droid_calib_line(generated, exported):
    seq = read_mvrope_folder(generated("fisheye"), undistort=False)
    out = exported("fisheye", "tum")
    fs = _opencv_settings(out / "calibration.yaml")
    assert fs.getNode("Camera.type").string() == "KannalaBrandt8"
    assert [fs.getNode(f"Camera1.k{i}").real() for i in (1, 2, 3, 4)] == seq.meta["distortion"]["coefficients"]
    assert not (out / "camera.txt").exists()  # DROID-SLAM's calib line is OpenCV radtan only
    tum = read_tum_rgbd(out)
    assert tum.meta["distortion"]["model"] == "equidistant"
    assert tum.meta["distortion"]["coefficients"] == seq.meta["distortion"]["coefficients"]


@pytest.mark.parametrize("damage, problem", [
    ("Camera.type: \"PinHole\"", "Camera.type 'Omni' is not supported"),
    ("Camera.width: 160", "differs from the images' 160x120"),
])
def test_a_bad_calibration_file_is_an_input_error_naming_it(exported, tmp_path, damage, problem):
    out = tmp_path / "tum"
    shutil.copytree(exported("pinhole", "tum"), out)
    text = (out / "calibration.yaml").read_text()
    assert damage in text
    replacement = {"Camera.type": 'Camera.type: "Omni"', "Camera.width": "Camera.width: 161"}[damage.split(":")[0]]
    (out / "calibration.yaml").write_text(text.replace(damage, replacement))
    with pytest.raises(InputFileError, match="calibration.yaml") as info:
        read_tum_rgbd(out)
    assert problem in str(info.value)


ORB_SLAM2_SETTINGS = """%YAML:1.0
# ORB-SLAM2's Examples/RGB-D/TUM1.yaml keys, and a matrix in OpenCV's tagged form
Camera.fx: 517.306408
Camera.fy: 516.469215
Camera.cx: 318.643040
Camera.cy: 255.313989
Camera.k1: 0.262383
Camera.k2: -0.953104
Camera.p1: -0.005358
Camera.p2: 0.002628
Camera.k3: 1.163314
Camera.width: 640
Camera.height: 480
Tbc: !!opencv-matrix
   rows: 4
   cols: 4
   dt: f
   data: [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0]
"""


def test_the_tum_reader_also_takes_an_orb_slam2_settings_file_with_an_opencv_matrix(tmp_path):
    from mvrope.io.readers.tum_rgbd import read_tum_calibration

    path = tmp_path / "calibration.yaml"
    path.write_text(ORB_SLAM2_SETTINGS)
    intrinsics, lens = read_tum_calibration(path)
    assert (intrinsics.fx, intrinsics.cy, intrinsics.width, intrinsics.height) == (517.306408, 255.313989, 640, 480)
    assert lens.model == "radtan" and lens.coeffs == (0.262383, -0.953104, -0.005358, 0.002628, 1.163314)
