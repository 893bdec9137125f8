"""TUM RGB-D benchmark sequences (Sturm et al., IROS 2012; vision.in.tum.de/data/datasets/rgbd-dataset).

A sequence folder (``rgbd_dataset_freiburg1_xyz``) holds::

    rgb.txt, depth.txt   "timestamp filename" per line (s; path relative to the folder), '#' comments
    rgb/*.png            640x480 8-bit RGB
    depth/*.png          640x480 uint16, 5000 units per metre, 0 = no reading; registered to the
                         colour camera by the OpenNI driver (pixels correspond 1:1)
    groundtruth.txt      "timestamp tx ty tz qx qy qz qw": T_world_cam of the colour camera's
                         optical centre (OpenCV axes) in the motion-capture frame, ~100 Hz
    accelerometer.txt    "timestamp ax ay az" (m/s^2), the Kinect's accelerometer
    calibration.yaml     optional (not in TUM's release; ``mvrope export --format tum`` writes it):
                         the colour camera in ORB-SLAM3's settings format (OpenCV YAML),
                         Camera.type "PinHole" (OpenCV k1 k2 p1 p2 [k3]) or "KannalaBrandt8"
                         (fisheye k1 k2 k3 k4), Camera1.fx fy cx cy, Camera.width, Camera.height

What the reader does with the source's quirks:
- Frames are the colour/depth pairs matched one-to-one as TUM's associate.py does (nearest first,
  |dt| < 0.02 s); colour images without a depth partner are left out. Frame time = colour stamp.
- Ground truth is interpolated at the colour stamps (linear / slerp between samples at most
  ``gt_max_gap_s`` apart; else the nearest sample within ``gt_max_diff_s``). Frames with no pose
  get a NaN block in ``Sequence.T_world_cam``, ``Frame.T_world_cam`` None, and
  ``meta["T_world_cam_valid"]`` False.
- The accelerometer has no gyroscope beside it and no known extrinsic to the camera, so it is not
  an :class:`ImuSamples` (which needs both): ``Sequence.imu`` stays None and the readings go to
  ``meta["accelerometer"]`` as recorded ({"timestamps_s", "accel_m_s2"}, Kinect axes).
- Intrinsics: the ``intrinsics`` option, else the folder's calibration.yaml, else TUM's published
  calibration of the freiburg1/2/3 colour camera picked by the folder name, else the ROS default
  TUM recommends (525, 319.5, 239.5). Images stay as recorded (not undistorted); the calibration's
  distortion (OpenCV k1 k2 p1 p2 k3, or calibration.yaml's model) is in ``meta["distortion"]``.
"""

from __future__ import annotations

import logging
import re
from pathlib import Path

import numpy as np

from mvrope.errors import ConfigError, InputFileError
from mvrope.geometry.lens_distortion import LensDistortion
from mvrope.io.readers._images import check_size, read_depth_u16, read_image, read_rgb8
from mvrope.io.readers._timing import TUM_ASSOCIATE_MAX_DIFF_S, associate_one_to_one, interpolate_poses
from mvrope.io.tum import read_tum
from mvrope.types import Frame, Intrinsics, Sequence

log = logging.getLogger(__name__)

DEPTH_FACTOR = 5000.0
"""TUM depth PNG units per metre (file formats page: "a pixel value of 5000 ... 1 meter")."""
TUM_CALIBRATION: dict[str, tuple[tuple[float, float, float, float], tuple[float, ...]]] = {
    "freiburg1": ((517.3, 516.5, 318.6, 255.3), (0.2624, -0.9531, -0.0054, 0.0026, 1.1633)),
    "freiburg2": ((520.9, 521.0, 325.1, 249.7), (0.2312, -0.7849, -0.0033, -0.0001, 0.9172)),
    "freiburg3": ((535.4, 539.2, 320.1, 247.6), (0.0, 0.0, 0.0, 0.0, 0.0)),
}
"""fx, fy, cx, cy (px) and distortion k1 k2 p1 p2 k3 of the colour cameras (TUM's intrinsic
calibration page, for 640x480 images)."""
ROS_DEFAULT = (525.0, 525.0, 319.5, 239.5)
"""The ROS default intrinsics TUM recommends when the sensor is unknown."""
GT_MAX_GAP_S = 0.1
"""Largest gap between ground-truth samples to interpolate across (s); motion capture runs at 100 Hz."""
GT_MAX_DIFF_S = TUM_ASSOCIATE_MAX_DIFF_S
"""Outside an interpolable gap, the nearest ground-truth sample within this (s) is used."""
CALIBRATION_FILE = "calibration.yaml"
"""The optional calibration beside rgb.txt, in ORB-SLAM3's settings format."""
ORB_SLAM3_CAMERA_TYPES = {"PinHole": ("radtan", ("k1", "k2", "p1", "p2", "k3")),
                          "KannalaBrandt8": ("equidistant", ("k1", "k2", "k3", "k4"))}
"""ORB-SLAM3's Camera.type -> (the lens model, its coefficient keys in OpenCV's order)."""
_SENSOR_NAME = re.compile(r"(?:freiburg|fr)([123])(?![0-9])", re.IGNORECASE)


def _tum_text_rows(path: Path):
    """(line number, fields, line) of each data line of a TUM text file: '#' starts a comment;
    commas and tabs count as spaces (as the benchmark's associate.py reads them)."""
    if not path.is_file():
        raise InputFileError(path, "file not found")
    for n, line in enumerate(path.read_text(encoding="utf-8", errors="replace").splitlines(), start=1):
        if line.startswith("#"):
            continue
        fields = line.replace(",", " ").replace("\t", " ").split()
        if fields:
            yield n, fields, line.strip()


def read_tum_file_list(path: str | Path) -> tuple[np.ndarray, list[str]]:
    """rgb.txt / depth.txt -> (N,) timestamps (s) and N file names, in file order."""
    path = Path(path)
    stamps, names = [], []
    for n, fields, line in _tum_text_rows(path):
        if len(fields) != 2:
            raise InputFileError(path, f"line {n}: expected 'timestamp filename', got {line!r}")
        try:
            t = float(fields[0])
        except ValueError:
            raise InputFileError(path, f"line {n}: not a timestamp: {fields[0]!r}") from None
        if not np.isfinite(t):
            raise InputFileError(path, f"line {n}: non-finite timestamp")
        stamps.append(t)
        names.append(fields[1])
    if not stamps:
        raise InputFileError(path, "no entries")
    return np.asarray(stamps, dtype=np.float64), names


def read_tum_accelerometer(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """accelerometer.txt -> (N,) timestamps (s), (N, 3) readings (m/s^2), sorted by time."""
    path = Path(path)
    rows = []
    for n, fields, line in _tum_text_rows(path):
        if len(fields) != 4:
            raise InputFileError(path, f"line {n}: expected 'timestamp ax ay az', got {len(fields)} values")
        try:
            row = [float(v) for v in fields]
        except ValueError:
            raise InputFileError(path, f"line {n}: not a number in {line!r}") from None
        if not np.all(np.isfinite(row)):
            raise InputFileError(path, f"line {n}: non-finite value")
        rows.append(row)
    if not rows:
        raise InputFileError(path, "no readings")
    data = np.asarray(rows)
    data = data[np.argsort(data[:, 0], kind="stable")]
    return data[:, 0], data[:, 1:4]


def tum_calibration_for(folder_name: str) -> tuple[str, tuple[float, float, float, float], tuple[float, ...]]:
    """(source, (fx, fy, cx, cy), distortion) for a sequence folder name (freiburgN / frN)."""
    m = _SENSOR_NAME.search(folder_name)
    if m:
        key = f"freiburg{m.group(1)}"
        pinhole, distortion = TUM_CALIBRATION[key]
        return key, pinhole, distortion
    return "ros_default", ROS_DEFAULT, (0.0, 0.0, 0.0, 0.0, 0.0)


def read_tum_calibration(path: str | Path) -> tuple[Intrinsics, LensDistortion]:
    """An ORB-SLAM3 settings file (its v1.0 keys Camera1.fx ..., or ORB-SLAM2's Camera.fx ...) ->
    (intrinsics, lens); a missing coefficient is 0 (PinHole's k3 is optional there too)."""
    from mvrope.io.readers.euroc import read_sensor_yaml  # the YAML reading with its guards

    path = Path(path)
    cfg = read_sensor_yaml(path)
    kind = cfg.get("Camera.type", "PinHole")
    if kind not in ORB_SLAM3_CAMERA_TYPES:
        raise InputFileError(path, f"Camera.type {kind!r} is not supported ({', '.join(ORB_SLAM3_CAMERA_TYPES)})")
    model, coefficient_keys = ORB_SLAM3_CAMERA_TYPES[kind]
    prefix = "Camera1." if "Camera1.fx" in cfg else "Camera."

    def number(key: str, default: float | None = None) -> float:
        value = cfg.get(key, default)
        try:
            # float() also takes what YAML 1.1 leaves as strings, such as "1e-05"
            out = float(value) if value is not None and not isinstance(value, bool) else None
        except (TypeError, ValueError, OverflowError):
            out = None
        if out is None or not np.isfinite(out):
            raise InputFileError(path, f"{key}: expected a number, got {value!r}"[:160])
        return out

    try:
        intrinsics = Intrinsics(number(prefix + "fx"), number(prefix + "fy"), number(prefix + "cx"),
                                number(prefix + "cy"), int(number("Camera.width")), int(number("Camera.height")))
        lens = LensDistortion(model, tuple(number(prefix + k, 0.0) for k in coefficient_keys))
    except ValueError as exc:
        raise InputFileError(path, str(exc)) from None
    return intrinsics, lens


class TumRgbdSequence:
    """A TUM RGB-D sequence folder opened for reading; frames load lazily with :meth:`frame`.

    intrinsics : override (else calibration.yaml, else by folder name: the module docstring); depth_factor : PNG
    units per metre; max_diff_s : colour/depth association radius (s); gt_max_gap_s,
    gt_max_diff_s : ground-truth interpolation limits (s).
    """

    def __init__(self, path: str | Path, *, intrinsics: Intrinsics | None = None,
                 depth_factor: float = DEPTH_FACTOR, max_diff_s: float = TUM_ASSOCIATE_MAX_DIFF_S,
                 gt_max_gap_s: float = GT_MAX_GAP_S, gt_max_diff_s: float = GT_MAX_DIFF_S):
        self.path = Path(path)
        if not self.path.is_dir():
            raise InputFileError(self.path, "not a folder")
        if not depth_factor > 0:
            raise ConfigError(f"depth_factor: must be positive, got {depth_factor}")
        self.depth_factor = float(depth_factor)
        rgb_list, depth_list = self.path / "rgb.txt", self.path / "depth.txt"
        rgb_t, rgb_names = read_tum_file_list(rgb_list)
        depth_t, depth_names = read_tum_file_list(depth_list)
        i_rgb, i_depth = associate_one_to_one(rgb_t, depth_t, max_diff_s)
        if i_rgb.size == 0:
            raise InputFileError(depth_list, f"no depth timestamp within {max_diff_s} s of a colour timestamp in {rgb_list}")
        if np.any(np.diff(rgb_t[i_rgb]) <= 0):
            raise InputFileError(rgb_list, "colour timestamps repeat")
        self.timestamps_s = rgb_t[i_rgb]
        self.depth_timestamps_s = depth_t[i_depth]
        self.rgb_paths = [self.path / rgb_names[i] for i in i_rgb]
        self.depth_paths = [self.path / depth_names[i] for i in i_depth]
        log.info("%s: %d colour/depth pairs of %d colour and %d depth images", self.path, i_rgb.size,
                 rgb_t.size, depth_t.size)

        height, width = read_image(self.rgb_paths[0]).shape[:2]
        source, pinhole, distortion = tum_calibration_for(self.path.resolve().name)
        distortion_model = "radial-tangential (OpenCV k1 k2 p1 p2 k3)"
        calibration = self.path / CALIBRATION_FILE
        if intrinsics is None and calibration.is_file():
            intrinsics, lens = read_tum_calibration(calibration)
            if (intrinsics.width, intrinsics.height) != (width, height):
                raise InputFileError(calibration, f"Camera.width x Camera.height {intrinsics.width}x"
                                                  f"{intrinsics.height} differs from the images' {width}x{height}")
            source, distortion, distortion_model = CALIBRATION_FILE, lens.coeffs, lens.model
        elif intrinsics is not None:
            if (intrinsics.width, intrinsics.height) != (width, height):
                raise InputFileError(self.rgb_paths[0], f"size {width}x{height} does not match the given "
                                                        f"intrinsics' {intrinsics.width}x{intrinsics.height}")
            source, distortion = "given", None
        else:
            if source == "ros_default":
                log.warning("%s: no freiburg1/2/3 in the folder name; using the ROS default intrinsics", self.path)
            if (width, height) != (640, 480):
                log.warning("%s: images are %dx%d, TUM's calibration is for 640x480", self.path, width, height)
            intrinsics = Intrinsics(*pinhole, width, height)
        self.intrinsics = intrinsics
        self.meta = {"source": "tum", "intrinsics_source": source, "depth_factor": self.depth_factor,
                     "depth_timestamps_s": self.depth_timestamps_s,
                     "distortion": None if distortion is None else
                     {"model": distortion_model, "coefficients": list(distortion),
                      "applied": "no: images as recorded"}}

        self.T_world_cam = None
        gt_path = self.path / "groundtruth.txt"
        if gt_path.is_file():
            traj = read_tum(gt_path)
            order = np.argsort(traj.timestamps_s, kind="stable")
            t_gt = traj.timestamps_s[order]
            if np.any(np.diff(t_gt) <= 0):
                raise InputFileError(gt_path, "repeated timestamps")
            T, valid = interpolate_poses(t_gt, traj.T_world_body[order], self.timestamps_s,
                                         gt_max_gap_s, gt_max_diff_s)
            if not np.any(valid):
                raise InputFileError(gt_path, f"no pose within {gt_max_diff_s} s of (or interpolable at) any "
                                              f"frame timestamp ({self.timestamps_s[0]:.6f}..{self.timestamps_s[-1]:.6f})")
            self.T_world_cam = T
            self.meta["T_world_cam_valid"] = valid
        accel_path = self.path / "accelerometer.txt"
        if accel_path.is_file():
            t_acc, accel = read_tum_accelerometer(accel_path)
            self.meta["accelerometer"] = {"timestamps_s": t_acc, "accel_m_s2": accel,
                                          "frame": "Kinect accelerometer axes as recorded (no extrinsic given)"}

    def __len__(self) -> int:
        return len(self.timestamps_s)

    def frame(self, index: int, parts: frozenset[str] | None = None) -> Frame:
        """Frame ``index``; parts : the optional fields to read (mvrope.types.FRAME_PARTS), None = all."""
        if not 0 <= index < len(self):
            raise IndexError(f"frame {index} out of range 0..{len(self) - 1}")
        I = self.intrinsics
        color = read_rgb8(self.rgb_paths[index])
        check_size(color, I.width, I.height, self.rgb_paths[index], "the intrinsics'")
        depth_m = None
        if parts is None or "depth_m" in parts:
            depth = read_depth_u16(self.depth_paths[index])
            check_size(depth, I.width, I.height, self.depth_paths[index], "the colour image's")
            depth_m = depth.astype(np.float32) / np.float32(self.depth_factor)
        T = None
        if (self.T_world_cam is not None and self.meta["T_world_cam_valid"][index]
                and (parts is None or "T_world_cam" in parts)):
            T = self.T_world_cam[index].copy()
        return Frame(index=index, timestamp_s=float(self.timestamps_s[index]), color_rgb=color,
                     depth_m=depth_m, T_world_cam=T)

    def to_sequence(self) -> Sequence:
        return Sequence(name=str(self.path), intrinsics=self.intrinsics, timestamps_s=self.timestamps_s,
                        load_frame=self.frame, T_world_cam=self.T_world_cam, meta=self.meta)


def read_tum_rgbd(path: str | Path, **options) -> Sequence:
    """Open a TUM RGB-D sequence folder; options as :class:`TumRgbdSequence`."""
    return TumRgbdSequence(path, **options).to_sequence()
