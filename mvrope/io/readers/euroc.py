"""EuRoC MAV sequences in the ASL folder layout (Burri et al., IJRR 2016).

::

    MH_01_easy/mav0/
      cam0/sensor.yaml    T_BS (sensor-to-body, 4x4 row-major "data"), resolution [w, h],
                          camera_model pinhole, intrinsics [fu, fv, cu, cv],
                          distortion_model radial-tangential, distortion_coefficients [k1, k2, p1, p2]
                          (a fifth, k3, is accepted), or distortion_model equidistant (Kalibr's
                          Kannala-Brandt fisheye, OpenCV's cv2.fisheye) with [k1, k2, k3, k4]
      cam0/data.csv       "#timestamp [ns],filename"; images in cam0/data/, 8-bit grey
      cam1/...            the right camera, likewise
      imu0/sensor.yaml, imu0/data.csv     IMU (the body frame: its T_BS is the identity); noise
                          densities and random walks in Kalibr's keys, and optionally the turn-on
                          bias std as gyroscope_bias_sigma / accelerometer_bias_sigma (rad/s, m/s^2;
                          not Kalibr keys: what ``mvrope export --format euroc`` writes)
      state_groundtruth_estimate0/data.csv
                          timestamp [ns], p_RS_R xyz [m], q_RS w x y z (w first!), v_RS_R xyz [m/s],
                          b_w_RS_S xyz [rad/s], b_a_RS_S xyz [m/s^2]

What the reader does with the source's quirks:
- cam0 is the colour camera; grey images are replicated to RGB. cam1 images with the same
  nanosecond stamp are ``Frame.right_rgb`` (None where cam1 has no such image).
- Extrinsics: ``T_left_right = inv(T_BS cam0) @ T_BS cam1``; ``T_cam_imu = inv(T_BS cam0) @ T_BS imu0``.
- Ground truth: T_world_body from (p, q) (quaternion reordered to x, y, z, w), times
  ``inv(T_BS)`` of the ground-truth sensor when its sensor.yaml gives one, interpolated at the
  image stamps (see :func:`mvrope.io.readers._timing.interpolate_poses`), then
  ``T_world_cam = T_world_body @ T_BS(cam0)``; frames without a pose get NaN blocks and
  ``meta["T_world_cam_valid"]`` False. The full state at its own rate is ``meta["groundtruth"]``.
- Distortion: with ``undistort=True`` (default) images are undistorted on load (cv2.remap,
  bilinear) onto cam0's pinhole K, so ``Sequence.intrinsics`` describes them exactly; with
  False they stay as recorded. Either way ``meta["distortion"]`` records the coefficients and
  what was done.
- Stereo: the release's cameras are not rectified (MH_01's cam1 is turned 0.8 deg about x from
  cam0, 6 px of vertical disparity, and has its own K). With ``undistort=True`` the pair is
  rectified on load: ``cv2.stereoRectify`` gives the rotations R1, R2 that make both image planes
  parallel to the baseline, and both images are resampled onto cam0's K, so ``T_left_right`` is a
  pure translation along x (what the stereo scale factor needs). The left camera is then the
  rectified one: ``T_world_cam`` and ``T_cam_imu`` include R1 (``meta["R_rect_cam0"]``, x_rect =
  R1 x_cam0; ``meta["R_rect_cam1"]`` likewise), and masks given with ``--masks DIR`` must be in
  the loaded (rectified) images. Without undistortion the pair stays as recorded (the stereo
  factor then refuses it).
- Timestamps: seconds as float64 (about 0.2 us resolution at EuRoC's epoch); the exact
  nanoseconds are ``meta["timestamps_ns"]``.
"""

from __future__ import annotations

import logging
import re
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from mvrope.errors import ConfigError, InputFileError
from mvrope.geometry.lens_distortion import LensDistortion, Undistorter
from mvrope.geometry.transforms import invert_transform
from mvrope.io.imu_csv import read_imu_csv
from mvrope.io.readers._images import check_size, read_image, to_rgb8
from mvrope.io.readers._timing import interpolate_poses
from mvrope.io.tum import file_quaternion_problem, normalize_quaternions
from mvrope.types import Frame, Intrinsics, Sequence

log = logging.getLogger(__name__)

GT_MAX_GAP_S = 0.1
"""Largest gap between ground-truth samples to interpolate across (s); the estimate runs at 200 Hz."""
GT_MAX_DIFF_S = 0.02
"""Outside an interpolable gap, the nearest ground-truth sample within this (s) is used."""
MAX_IMAGE_SIDE = 16384
"""Largest image side (px) a sensor.yaml may give; larger ones are typos (undistortion maps of that
size would not fit in memory)."""
RIGID_TOLERANCE = 1e-4
"""How far T_BS's rotation may be from orthonormal; the release prints 12 significant digits."""


_IMU_NOISE_KEYS = {"gyroscope_noise_density": "gyro_noise_density", "gyroscope_random_walk": "gyro_random_walk",
                   "accelerometer_noise_density": "accel_noise_density",
                   "accelerometer_random_walk": "accel_random_walk",
                   "gyroscope_bias_sigma": "gyro_bias_sigma", "accelerometer_bias_sigma": "accel_bias_sigma"}
"""imu0/sensor.yaml's noise keys (Kalibr's names, and the two turn-on bias keys mvrope's export
adds) -> ImuNoise's."""
RADTAN_NAMES = ("radial-tangential", "radtan", "plumb_bob")
"""distortion_model names of OpenCV's radial-tangential model (EuRoC / Kalibr, short, ROS)."""
EQUIDISTANT_NAMES = ("equidistant",)
"""distortion_model names of the Kannala-Brandt fisheye model (Kalibr's)."""


MAX_YAML_NESTING = 64
"""Deepest flow-collection nesting ([ ], { }) read from a sensor.yaml; the release's is 1."""


def _bracket_depth(text: str) -> int:
    depth = deepest = 0
    for m in re.finditer(r"[\[\]{}]", text):
        depth = depth + 1 if m.group() in "[{" else max(depth - 1, 0)
        deepest = max(deepest, depth)
    return deepest


def read_sensor_yaml(path: str | Path) -> dict:
    """A EuRoC sensor.yaml as a dict (a leading OpenCV-style '%YAML:1.0' line is tolerated)."""
    path = Path(path)
    if not path.is_file():
        raise InputFileError(path, "file not found")
    import yaml  # PyYAML; imported here so the other readers work without it

    text = path.read_text(encoding="utf-8", errors="replace")
    if text.startswith("%YAML:"):
        text = text.split("\n", 1)[1] if "\n" in text else ""
    text = text.replace("!!opencv-matrix", "")  # OpenCV's matrix tag: a plain {rows, cols, dt, data} mapping
    if _bracket_depth(text) > MAX_YAML_NESTING:  # PyYAML takes seconds to fail on thousands of levels
        raise InputFileError(path, f"not valid YAML: nested more than {MAX_YAML_NESTING} levels deep")
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise InputFileError(path, f"not valid YAML: {' '.join(str(exc).split())}") from None
    except ValueError as exc:  # an integer of more than 4300 digits (Python's int conversion limit)
        raise InputFileError(path, f"not valid YAML: {' '.join(str(exc).split())[:120]}") from None
    except RecursionError:
        raise InputFileError(path, "not valid YAML: nested too deeply") from None
    if not isinstance(data, dict):
        raise InputFileError(path, "expected a mapping of sensor settings")
    return data


def _numbers(cfg: dict, key: str, count: int, path: Path) -> np.ndarray:
    if key not in cfg:
        raise InputFileError(path, f"missing key {key!r}")
    value = cfg[key]
    try:
        # float() also takes what YAML 1.1 leaves as strings, such as "1e-05".
        arr = np.array([float(v) for v in value], dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        raise InputFileError(path, f"{key}: expected a list of {count} numbers, got {value!r}") from None
    if arr.size != count or not np.all(np.isfinite(arr)):
        raise InputFileError(path, f"{key}: expected {count} finite numbers, got {arr.size}")
    return arr


def sensor_T_BS(cfg: dict, path: Path) -> np.ndarray:
    """The sensor-to-body transform T_BS (4x4) of a sensor.yaml, checked to be rigid."""
    block = cfg.get("T_BS")
    if not isinstance(block, dict):
        raise InputFileError(path, "missing key 'T_BS' (with rows, cols, data)")
    if block.get("rows", 4) != 4 or block.get("cols", 4) != 4:
        raise InputFileError(path, f"T_BS: expected 4x4, got {block.get('rows')!r}x{block.get('cols')!r}")
    T = _numbers(block, "data", 16, path).reshape(4, 4)
    R = T[:3, :3]
    if not (np.allclose(T[3], [0, 0, 0, 1]) and np.allclose(R.T @ R, np.eye(3), atol=RIGID_TOLERANCE)
            and np.linalg.det(R) > 0):
        raise InputFileError(path, "T_BS is not a rigid transform")
    return T


def read_camera_yaml(path: Path) -> dict:
    """cam0/cam1 sensor.yaml -> {"intrinsics": Intrinsics, "distortion" (4,) or (5,), "T_BS",
    "distortion_model" (as written), "lens": LensDistortion}."""
    cfg = read_sensor_yaml(path)
    model = cfg.get("camera_model", "pinhole")
    if model != "pinhole":
        raise InputFileError(path, f"camera_model {model!r} is not supported (pinhole only)")
    dist_model = cfg.get("distortion_model", "radial-tangential")
    if dist_model not in RADTAN_NAMES + EQUIDISTANT_NAMES:
        raise InputFileError(path, f"distortion_model {dist_model!r} is not supported "
                                   f"(radial-tangential or equidistant)")
    fisheye = dist_model in EQUIDISTANT_NAMES
    fu, fv, cu, cv = _numbers(cfg, "intrinsics", 4, path)
    width, height = (int(v) for v in _numbers(cfg, "resolution", 2, path))
    if not (1 <= width <= MAX_IMAGE_SIDE and 1 <= height <= MAX_IMAGE_SIDE):
        raise InputFileError(path, f"resolution: {width}x{height} is not an image size (1..{MAX_IMAGE_SIDE} px a side)")
    coefficients = cfg.get("distortion_coefficients", [0.0, 0.0, 0.0, 0.0])
    if not isinstance(coefficients, list) or len(coefficients) not in ((4,) if fisheye else (4, 5)):
        raise InputFileError(path, f"distortion_coefficients: expected 4 numbers "
                                   f"({'k1 k2 k3 k4' if fisheye else 'k1 k2 p1 p2'}), got {coefficients!r}")
    distortion = _numbers({"distortion_coefficients": coefficients}, "distortion_coefficients", len(coefficients), path)
    try:
        intrinsics = Intrinsics(fu, fv, cu, cv, width, height)
    except ValueError as exc:
        raise InputFileError(path, str(exc)) from None
    lens = LensDistortion("equidistant" if fisheye else "radtan", tuple(distortion.tolist()))
    return {"intrinsics": intrinsics, "distortion": distortion, "T_BS": sensor_T_BS(cfg, path),
            "distortion_model": dist_model, "lens": lens}


def _nanoseconds(field: str, path: Path, line_no: int) -> int:
    """A timestamp field (integer nanoseconds, int64 as in the release)."""
    try:
        ns = int(field)
    except ValueError:
        raise InputFileError(path, f"line {line_no}: not an integer nanosecond timestamp: {field[:40]!r}") from None
    if not 0 <= ns < 2 ** 63:
        raise InputFileError(path, f"line {line_no}: timestamp {field[:40]} ns is outside 0..2^63-1")
    return ns


def read_camera_csv(path: Path) -> tuple[np.ndarray, list[str]]:
    """cam*/data.csv -> (N,) int64 timestamps (ns), increasing, and N image file names."""
    if not path.is_file():
        raise InputFileError(path, "file not found")
    stamps, names = [], []
    for n, line in enumerate(path.read_text(encoding="utf-8", errors="replace").splitlines(), start=1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        fields = [f.strip() for f in line.split(",")]
        if len(fields) != 2 or not fields[1]:
            raise InputFileError(path, f"line {n}: expected 'timestamp [ns],filename', got {line!r}")
        stamps.append(_nanoseconds(fields[0], path, n))
        names.append(fields[1])
    if not stamps:
        raise InputFileError(path, "no images listed")
    ns = np.asarray(stamps, dtype=np.int64)
    if np.any(np.diff(ns) <= 0):
        raise InputFileError(path, "timestamps must increase")
    return ns, names


def read_groundtruth_csv(path: Path) -> dict:
    """state_groundtruth_estimate0/data.csv -> arrays at its own rate.

    Returns {"timestamps_ns" (N,) int64, "timestamps_s", "p_m" (N, 3), "q_xyzw" (N, 4) unit,
    "v_m_s" (N, 3), "bias_gyro_rad_s" (N, 3), "bias_accel_m_s2" (N, 3)} (the last three NaN when
    the file has only the 8 pose columns).
    """
    if not path.is_file():
        raise InputFileError(path, "file not found")
    ns, rows = [], []
    for n, line in enumerate(path.read_text(encoding="utf-8", errors="replace").splitlines(), start=1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        fields = [f.strip() for f in line.split(",")]
        if fields and fields[-1] == "":
            fields = fields[:-1]
        if len(fields) not in (8, 17):
            raise InputFileError(path, f"line {n}: expected 17 values (t, p, q wxyz, v, b_w, b_a) or 8, got {len(fields)}")
        ns.append(_nanoseconds(fields[0], path, n))
        try:
            values = [float(v) for v in fields[1:]]
        except ValueError:
            raise InputFileError(path, f"line {n}: not a number in {line!r}") from None
        if not np.all(np.isfinite(values)):
            raise InputFileError(path, f"line {n}: non-finite value")
        problem = file_quaternion_problem(values[3:7])
        if problem:
            raise InputFileError(path, f"line {n}: {problem}")
        rows.append(values + [np.nan] * (16 - len(values)))
    if not rows:
        raise InputFileError(path, "no ground-truth states")
    t_ns = np.asarray(ns, dtype=np.int64)
    if np.any(np.diff(t_ns) <= 0):
        raise InputFileError(path, "timestamps must increase")
    data = np.asarray(rows)
    q_wxyz = normalize_quaternions(data[:, 3:7])
    return {"timestamps_ns": t_ns, "timestamps_s": t_ns * 1e-9, "p_m": data[:, 0:3],
            "q_xyzw": q_wxyz[:, [1, 2, 3, 0]], "v_m_s": data[:, 7:10],
            "bias_gyro_rad_s": data[:, 10:13], "bias_accel_m_s2": data[:, 13:16]}


def _undistorter(K: np.ndarray, lens: LensDistortion, width: int, height: int, R: np.ndarray | None = None,
                 new_K: np.ndarray | None = None) -> Undistorter:
    """The resampling that undistorts (and, given R, rotates: rectifies) an image of K through
    ``lens`` onto new_K (default: K); its maps are built at the first image."""
    return Undistorter(lens, K, width, height, new_K, R)


def _rectify_coefficients(cam: dict) -> np.ndarray:
    """The coefficients handed to cv2.stereoRectify: its rotations R1, R2 depend on the extrinsic
    alone, so a fisheye camera passes zeros (the radial-tangential ones are passed as they are)."""
    return np.zeros(4) if cam["lens"].is_fisheye else cam["distortion"]


def stereo_rectification(cam0: dict, cam1: dict, T_left_right: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(R1, R2, rectified T_left_right) of a calibrated pair (read_camera_yaml's dicts):
    cv2.stereoRectify's rotations (x_rect = R x_cam, the relative rotation split between the two
    cameras, the baseline along +-x) and the pair's extrinsic after them, a pure translation along x
    (its round-off, ~1e-17, is set to zero)."""
    I = cam0["intrinsics"]
    T_right_left = invert_transform(T_left_right)  # OpenCV's (R, T): x_right = R x_left + T
    f64 = lambda a: np.ascontiguousarray(a, dtype=np.float64)  # noqa: E731
    R1, R2, *_ = cv2.stereoRectify(f64(I.K), f64(_rectify_coefficients(cam0)), f64(cam1["intrinsics"].K),
                                   f64(_rectify_coefficients(cam1)), (I.width, I.height), f64(T_right_left[:3, :3]),
                                   f64(T_right_left[:3, 3:4]), flags=cv2.CALIB_ZERO_DISPARITY, alpha=0)
    T_rect0, T_rect1 = np.eye(4), np.eye(4)
    T_rect0[:3, :3], T_rect1[:3, :3] = R1, R2
    rectified = T_rect0 @ T_left_right @ invert_transform(T_rect1)
    off_axis = max(np.abs(rectified[:3, :3] - np.eye(3)).max(), np.abs(rectified[1:3, 3]).max())
    if off_axis > 1e-9:  # cv2.stereoRectify's contract; a failure here is a bug, not bad input
        raise RuntimeError(f"stereo rectification left {off_axis:.2e} of rotation or off-axis baseline")
    clean = np.eye(4)
    clean[0, 3] = rectified[0, 3]
    return R1, R2, clean


class EurocSequence:
    """A EuRoC MAV sequence (the folder holding mav0/, or mav0 itself); frames load lazily.

    undistort : undistort images on load onto the same K (default) or keep them as recorded;
    stereo : read cam1 when present; gt_max_gap_s, gt_max_diff_s : ground-truth interpolation (s).
    """

    def __init__(self, path: str | Path, *, undistort: bool = True, stereo: bool = True,
                 gt_max_gap_s: float = GT_MAX_GAP_S, gt_max_diff_s: float = GT_MAX_DIFF_S):
        self.path = Path(path)
        mav = self.path / "mav0" if (self.path / "mav0").is_dir() else self.path
        if not (mav / "cam0").is_dir():
            raise InputFileError(self.path, "not a EuRoC sequence (no mav0/cam0)")
        if not isinstance(undistort, bool):
            raise ConfigError(f"undistort: expected true or false, got {undistort!r}")
        self.mav = mav
        self.undistort = undistort
        cam0 = read_camera_yaml(mav / "cam0" / "sensor.yaml")
        self.intrinsics = cam0["intrinsics"]
        self.ns, names = read_camera_csv(mav / "cam0" / "data.csv")
        self.timestamps_s = self.ns * 1e-9
        self.left_paths = [mav / "cam0" / "data" / name for name in names]
        I = self.intrinsics
        self._left_maps = _undistorter(I.K, cam0["lens"], I.width, I.height) if undistort else None
        self.meta = {"source": "euroc", "timestamps_ns": self.ns, "T_B_cam0": cam0["T_BS"],
                     "distortion": {"model": cam0["distortion_model"], "coefficients": cam0["distortion"].tolist(),
                                    "applied": "undistorted on load onto the same K" if undistort
                                    else "no: images as recorded"}}

        self.T_left_right = None
        T_rect_cam0 = np.eye(4)  # the loaded left camera from cam0: a rotation once the pair is rectified
        self.right_paths: list[Path | None] = [None] * len(self.ns)
        self._right_maps = None
        if stereo and (mav / "cam1").is_dir():
            cam1 = read_camera_yaml(mav / "cam1" / "sensor.yaml")
            ns1, names1 = read_camera_csv(mav / "cam1" / "data.csv")
            common, i0, i1 = np.intersect1d(self.ns, ns1, assume_unique=True, return_indices=True)
            if common.size == 0:
                raise InputFileError(mav / "cam1" / "data.csv", "no timestamp in common with cam0/data.csv")
            for a, b in zip(i0.tolist(), i1.tolist()):
                self.right_paths[a] = mav / "cam1" / "data" / names1[b]
            self.T_left_right = invert_transform(cam0["T_BS"]) @ cam1["T_BS"]
            J = cam1["intrinsics"]
            if (J.width, J.height) != (self.intrinsics.width, self.intrinsics.height):
                raise InputFileError(mav / "cam1" / "sensor.yaml", f"resolution {J.width}x{J.height} differs from "
                                     f"cam0's {self.intrinsics.width}x{self.intrinsics.height} (a stereo pair "
                                     "needs one image size)")
            self._right_intrinsics = J
            self.meta.update({"right_intrinsics": J.to_dict(), "T_B_cam1": cam1["T_BS"],
                              "right_distortion": {"model": cam1["distortion_model"],
                                                   "coefficients": cam1["distortion"].tolist()}})
            if undistort:
                R1, R2, self.T_left_right = stereo_rectification(cam0, cam1, self.T_left_right)
                T_rect_cam0[:3, :3] = R1
                I = self.intrinsics
                self._left_maps = _undistorter(I.K, cam0["lens"], I.width, I.height, R1, I.K)
                self._right_maps = _undistorter(J.K, cam1["lens"], J.width, J.height, R2, I.K)
                self.meta.update({"R_rect_cam0": R1, "R_rect_cam1": R2})
                self.meta["distortion"]["applied"] = "undistorted and stereo-rectified on load onto cam0's K"

        self.imu = None
        self.T_cam_imu = None
        T_B_imu = np.eye(4)
        if (mav / "imu0" / "sensor.yaml").is_file():
            imu_yaml = read_sensor_yaml(mav / "imu0" / "sensor.yaml")
            T_B_imu = sensor_T_BS(imu_yaml, mav / "imu0" / "sensor.yaml")
            noise = {}
            for theirs, ours in _IMU_NOISE_KEYS.items():
                value = imu_yaml.get(theirs)
                if isinstance(value, (int, float)) and not isinstance(value, bool):
                    try:
                        noise[ours] = float(value)
                    except OverflowError:
                        raise InputFileError(mav / "imu0" / "sensor.yaml", f"{theirs}: {str(value)[:40]}... is too large") from None
                    if not (np.isfinite(noise[ours]) and noise[ours] >= 0):
                        raise InputFileError(mav / "imu0" / "sensor.yaml",
                                             f"{theirs}: expected a noise density >= 0, got {value}")
            if noise:
                self.meta["imu_noise"] = noise  # read by mvrope.slam.imu_preintegration.ImuNoise.from_meta
        if (mav / "imu0" / "data.csv").is_file():
            self.imu = read_imu_csv(mav / "imu0" / "data.csv")
            self.T_cam_imu = T_rect_cam0 @ invert_transform(cam0["T_BS"]) @ T_B_imu

        self.T_world_cam = None
        gt_dir = mav / "state_groundtruth_estimate0"
        if (gt_dir / "data.csv").is_file():
            gt = read_groundtruth_csv(gt_dir / "data.csv")
            T_B_gt = np.eye(4)
            if (gt_dir / "sensor.yaml").is_file():
                cfg = read_sensor_yaml(gt_dir / "sensor.yaml")
                if "T_BS" in cfg:
                    T_B_gt = sensor_T_BS(cfg, gt_dir / "sensor.yaml")
            T_world_gt = np.tile(np.eye(4), (len(gt["timestamps_ns"]), 1, 1))
            T_world_gt[:, :3, :3] = Rotation.from_quat(gt["q_xyzw"]).as_matrix()
            T_world_gt[:, :3, 3] = gt["p_m"]
            # Interpolate the body's motion, then attach the camera (rigid lever arm).
            T_world_body, valid = interpolate_poses(gt["timestamps_s"], T_world_gt @ invert_transform(T_B_gt),
                                                    self.timestamps_s, gt_max_gap_s, gt_max_diff_s)
            T = T_world_body @ cam0["T_BS"] @ invert_transform(T_rect_cam0)
            if not np.any(valid):
                raise InputFileError(gt_dir / "data.csv", "no ground-truth state within "
                                     f"{gt_max_diff_s} s of (or interpolable at) any cam0 timestamp")
            self.T_world_cam = T
            self.meta["T_world_cam_valid"] = valid
            self.meta["groundtruth"] = gt

    def __len__(self) -> int:
        return len(self.ns)

    def _load(self, path: Path, intrinsics: Intrinsics, maps: Undistorter | None) -> np.ndarray:
        image = read_image(path)
        check_size(image, intrinsics.width, intrinsics.height, path, "sensor.yaml's resolution")
        rgb = to_rgb8(image, path)
        return maps.color(rgb) if maps is not None else rgb

    def frame(self, index: int, parts: frozenset[str] | None = None) -> Frame:
        """Frame ``index``; parts : the optional fields to read (mvrope.types.FRAME_PARTS), None = all."""
        if not 0 <= index < len(self):
            raise IndexError(f"frame {index} out of range 0..{len(self) - 1}")
        color = self._load(self.left_paths[index], self.intrinsics, self._left_maps)
        right = None
        if self.right_paths[index] is not None and (parts is None or "right_rgb" in parts):
            right = self._load(self.right_paths[index], self._right_intrinsics, self._right_maps)
        T = None
        if (self.T_world_cam is not None and self.meta["T_world_cam_valid"][index]
                and (parts is None or "T_world_cam" in parts)):
            T = self.T_world_cam[index].copy()
        return Frame(index=index, timestamp_s=float(self.timestamps_s[index]), color_rgb=color,
                     right_rgb=right, T_world_cam=T)

    def to_sequence(self) -> Sequence:
        return Sequence(name=str(self.path), intrinsics=self.intrinsics, timestamps_s=self.timestamps_s,
                        load_frame=self.frame, T_world_cam=self.T_world_cam, imu=self.imu,
                        T_cam_imu=self.T_cam_imu, T_left_right=self.T_left_right, meta=self.meta)


def read_euroc(path: str | Path, **options) -> Sequence:
    """Open a EuRoC MAV sequence; options as :class:`EurocSequence`."""
    return EurocSequence(path, **options).to_sequence()
