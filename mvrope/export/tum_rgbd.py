"""A sequence as a TUM RGB-D folder (Sturm et al., IROS 2012; read back by
:mod:`mvrope.io.readers.tum_rgbd`)::

    OUT/
      rgb/<t>.png, rgb.txt       colour as recorded (8-bit RGB), "timestamp filename" per line
      depth/<t>.png, depth.txt   the sensor model's depth (NNNN_depth.png), uint16, 5000 units per
                                 metre (TUM's DepthMapFactor), 0 = no reading; registered to colour
      groundtruth.txt            "timestamp tx ty tz qx qy qz qw": T_world_cam of the colour camera
                                 (OpenCV axes) at each frame, in the scene's world frame (z up)
      accelerometer.txt          with an IMU: "timestamp ax ay az", imu.csv's specific force in the
                                 IMU frame (m/s^2); TUM's own is the Kinect's, without a gyroscope
      calibration.yaml           the colour camera in ORB-SLAM3's settings format (File.version 1.0):
                                 Camera.type PinHole with Camera1.k1 k2 p1 p2 k3 (OpenCV radtan), or
                                 KannalaBrandt8 with Camera1.k1 .. k4 (fisheye), RGBD.DepthMapFactor
      camera.txt                 DROID-SLAM / DPVO's calib line "fx fy cx cy [k1 k2 p1 p2 [k3]]"
                                 (written for a pinhole or radtan camera; those tools know no fisheye)
      export.json                provenance (sequence, generator, seed) and the mapping

Timestamps are the sequence's, in seconds at full float64 precision (the files' names have 6
decimals, as TUM's). What TUM RGB-D cannot hold is left out and listed in export.json: the right
camera, the gyroscope, ground-truth depth, masks and NOCS maps.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from mvrope.errors import InputFileError
from mvrope.export.files import write_png, yaml_float
from mvrope.export.source import ExportSource
from mvrope.io.readers.tum_rgbd import CALIBRATION_FILE, DEPTH_FACTOR
from mvrope.io.tum import TumTrajectory, write_tum

log = logging.getLogger(__name__)

FORMAT = "tum"
DROID_CALIB_FILE = "camera.txt"
TUM_DEPTH_MAX_M = 65535 / DEPTH_FACTOR
"""Deepest reading a TUM depth PNG holds (13.107 m); deeper ones are written as 0 (no reading)."""
ORB_SLAM3_DEFAULTS = """\
# Close/far split of ORB-SLAM3's RGB-D points (in virtual baselines) and that baseline (m)
Stereo.ThDepth: 40.0
Stereo.b: 0.07732

# ORB extractor and viewer: the values of ORB-SLAM3's Examples/RGB-D/TUM1.yaml
ORBextractor.nFeatures: 1000
ORBextractor.scaleFactor: 1.2
ORBextractor.nLevels: 8
ORBextractor.iniThFAST: 20
ORBextractor.minThFAST: 7

Viewer.KeyFrameSize: 0.05
Viewer.KeyFrameLineWidth: 1.0
Viewer.GraphLineWidth: 0.9
Viewer.PointSize: 2.0
Viewer.CameraSize: 0.08
Viewer.CameraLineWidth: 3.0
Viewer.ViewpointX: 0.0
Viewer.ViewpointY: -0.7
Viewer.ViewpointZ: -1.8
Viewer.ViewpointF: 500.0
"""


def check(source: ExportSource) -> None:
    """TUM RGB-D needs a depth image per frame."""
    if source.frame(0, {"depth_m"}).depth_m is None:
        raise InputFileError(source.path, "has no depth images (NNNN_depth.png), which TUM RGB-D needs")


def depth_to_tum_png(depth_m: np.ndarray) -> tuple[np.ndarray, int]:
    """(H, W) depth (m, 0 = none) -> (uint16 at 5000 units per metre, number of readings too deep
    for it, written as 0)."""
    units = np.round(np.nan_to_num(np.asarray(depth_m, dtype=np.float64), nan=0.0) * DEPTH_FACTOR)
    bad = (units < 0) | (units > 65535)
    units[bad] = 0
    return units.astype(np.uint16), int(np.count_nonzero(bad & (np.asarray(depth_m) > 0)))


def frame_names(timestamps_s: np.ndarray) -> list[str]:
    """TUM's image names, the timestamp with 6 decimals; frame numbers where two would collide."""
    names = [f"{t:.6f}.png" for t in timestamps_s]
    return names if len(set(names)) == len(names) else [f"{i:06d}.png" for i in range(len(names))]


def orb_slam3_settings(source: ExportSource) -> str:
    """calibration.yaml: the colour camera and depth scale in ORB-SLAM3's settings format."""
    I, lens = source.intrinsics, source.lens
    fisheye = lens is not None and lens.is_fisheye
    if fisheye:
        names, coeffs = ("k1", "k2", "k3", "k4"), lens.coeffs
    else:
        names = ("k1", "k2", "p1", "p2", "k3")
        coeffs = tuple(lens.coeffs) + (0.0,) * (5 - len(lens.coeffs)) if lens is not None else (0.0,) * 5
    lines = ["%YAML:1.0", "",
             f"# mvrope export of {source.path.name}: the colour camera as it recorded (images distorted, "
             f"{'fisheye (equidistant)' if fisheye else 'OpenCV radial-tangential'} model), ORB-SLAM3 settings",
             'File.version: "1.0"', "",
             f'Camera.type: "{"KannalaBrandt8" if fisheye else "PinHole"}"', ""]
    lines += [f"Camera1.{k}: {yaml_float(v)}" for k, v in zip(("fx", "fy", "cx", "cy"), (I.fx, I.fy, I.cx, I.cy))]
    lines += [""] + [f"Camera1.{k}: {yaml_float(v)}" for k, v in zip(names, coeffs)]
    lines += ["", f"Camera.width: {I.width}", f"Camera.height: {I.height}", f"Camera.fps: {max(1, round(source.fps))}",
              "# colour order of the images: 1 = RGB (as TUM's PNGs are read)", "Camera.RGB: 1", "",
              "# depth PNG units per metre", f"RGBD.DepthMapFactor: {yaml_float(DEPTH_FACTOR)}", ""]
    return "\n".join(lines) + ORB_SLAM3_DEFAULTS


def droid_calibration(source: ExportSource) -> str | None:
    """camera.txt for DROID-SLAM / DPVO (OpenCV radtan only), or None for a fisheye lens."""
    I, lens = source.intrinsics, source.lens
    if lens is not None and lens.is_fisheye:
        return None
    values = [I.fx, I.fy, I.cx, I.cy] + (list(lens.coeffs) if lens is not None else [])
    what = "fx fy cx cy" + (" k1 k2 p1 p2" + (" k3" if len(lens.coeffs) == 5 else "") if lens is not None else "")
    return (f"# {what} (px; OpenCV radial-tangential), {I.width}x{I.height} images as recorded\n"
            + " ".join(repr(float(v)) for v in values) + "\n")


def _file_list(header: str, source: ExportSource, folder: str, names: list[str]) -> str:
    lines = [f"# {header}", f"# file: '{source.path.name}'", "# timestamp filename"]
    lines += [f"{float(t)!r} {folder}/{name}" for t, name in zip(source.timestamps_s, names)]
    return "\n".join(lines) + "\n"


def write(source: ExportSource, out: Path, name: str, progress=None) -> dict:
    """Write the TUM RGB-D folder into ``out`` (an empty folder, to be renamed ``name``); returns
    export.json's "streams"."""
    names = frame_names(source.timestamps_s)
    too_deep = 0
    for i, name in enumerate(names):
        frame = source.frame(i, {"depth_m"})
        if frame.depth_m is None:
            raise InputFileError(source.path, f"frame {i} has no depth image, which TUM RGB-D needs")
        write_png(out / "rgb" / name, frame.color_rgb)
        depth, lost = depth_to_tum_png(frame.depth_m)
        too_deep += lost
        write_png(out / "depth" / name, depth)
        if progress is not None:
            progress(i + 1, len(names))
    if too_deep:
        log.warning("%d depth readings beyond %.3f m (what TUM's uint16 at 5000 per metre holds) written as 0",
                    too_deep, TUM_DEPTH_MAX_M)
    (out / "rgb.txt").write_text(_file_list("color images", source, "rgb", names))
    (out / "depth.txt").write_text(_file_list("depth maps", source, "depth", names))
    streams = {"rgb": "rgb.txt, rgb/: NNNN_color.png as recorded",
               "depth": f"depth.txt, depth/: NNNN_depth.png (the sensor model's), {DEPTH_FACTOR:g} units per metre"
                        + (f"; {too_deep} readings beyond {TUM_DEPTH_MAX_M:.3f} m written as 0" if too_deep else "")}
    if source.T_world_cam is not None:
        write_tum(out / "groundtruth.txt", TumTrajectory.from_poses(source.timestamps_s, source.T_world_cam))
        streams["groundtruth"] = "groundtruth.txt: T_world_cam of the colour camera at each frame"
    if source.imu is not None:
        lines = ["# accelerometer data", f"# file: '{source.path.name}' (imu.csv's specific force, IMU frame, m/s^2)",
                 "# timestamp ax ay az"]
        lines += [" ".join(repr(float(v)) for v in (t, *a))
                  for t, a in zip(source.imu.timestamps_s, source.imu.accel_m_s2)]
        (out / "accelerometer.txt").write_text("\n".join(lines) + "\n")
        streams["accelerometer"] = "accelerometer.txt: imu.csv's accelerometer (IMU frame); the gyroscope is left out"
    (out / CALIBRATION_FILE).write_text(orb_slam3_settings(source))
    streams["calibration"] = f"{CALIBRATION_FILE} (ORB-SLAM3 settings)"
    droid = droid_calibration(source)
    if droid is not None:
        (out / DROID_CALIB_FILE).write_text(droid)
        streams["calibration"] += f", {DROID_CALIB_FILE} (DROID-SLAM calib line)"
    left_out = [what for what, present in (("right camera", source.has_stereo), ("gyroscope", source.imu is not None))
                if present] + ["ground-truth depth, masks, NOCS maps, object poses"]
    streams["left_out"] = left_out
    return streams
