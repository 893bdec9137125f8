"""A sequence as a EuRoC MAV folder in the ASL layout (Burri et al., IJRR 2016; read back by
:mod:`mvrope.io.readers.euroc`)::

    OUT/mav0/
      cam0/data/<ns>.png, cam0/data.csv    the colour camera as recorded, "#timestamp [ns],filename"
      cam0/sensor.yaml                     T_BS = T_imu_cam (camera to body), rate_hz, resolution,
                                           camera_model pinhole, intrinsics [fu, fv, cu, cv],
                                           distortion_model radial-tangential [k1, k2, p1, p2(, k3)]
                                           or equidistant [k1, k2, k3, k4]
      cam1/...                             the right camera (stereo): T_BS = T_imu_cam T_left_right,
                                           the left camera's intrinsics and lens
      imu0/data.csv                        imu.csv as it is (ns; gyro rad/s, specific force m/s^2)
      imu0/sensor.yaml                     T_BS = identity (the IMU is EuRoC's body frame), rate_hz,
                                           the noise densities and random walks (Kalibr's keys,
                                           noise_scale applied), and the turn-on bias std
                                           (gyroscope_bias_sigma, accelerometer_bias_sigma: mvrope's
                                           keys, not Kalibr's)
      state_groundtruth_estimate0/data.csv the body (IMU) state at each frame stamp: p_RS_R [m],
                                           q_RS [w, x, y, z], and where the generator's simulation
                                           reproduces (mvrope.export.sim_truth) v_RS_R [m/s],
                                           b_w_RS_S [rad/s], b_a_RS_S [m/s^2] (else the 8 pose columns)
      state_groundtruth_estimate0/sensor.yaml   T_BS = identity
    OUT/export.json                        provenance (sequence, generator, seed) and the mapping

Images are the sequence's 8-bit RGB PNGs (EuRoC's own are grey; ORB-SLAM3, Kimera and DROID-SLAM
take either); timestamps are the sequence's in integer nanoseconds (rounded). The world frame is
the scene's (z up, gravity -z). EuRoC holds no depth, masks or NOCS maps; those are left out.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from mvrope.errors import InputFileError
from mvrope.export.files import quaternions_xyzw, write_png, yaml_float, yaml_list
from mvrope.export.source import ExportSource
from mvrope.geometry.transforms import invert_transform
from mvrope.io.imu_csv import format_imu_csv

FORMAT = "euroc"
GROUNDTRUTH_HEADER = ("#timestamp, p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], q_RS_x [], q_RS_y [], "
                      "q_RS_z [], v_RS_R_x [m s^-1], v_RS_R_y [m s^-1], v_RS_R_z [m s^-1], b_w_RS_S_x [rad s^-1], "
                      "b_w_RS_S_y [rad s^-1], b_w_RS_S_z [rad s^-1], b_a_RS_S_x [m s^-2], b_a_RS_S_y [m s^-2], "
                      "b_a_RS_S_z [m s^-2]")
"""The release's header of state_groundtruth_estimate0/data.csv."""
_KALIBR_IMU_KEYS = (("gyroscope_noise_density", "gyro_noise_density", "rad / s / sqrt(Hz)"),
                    ("gyroscope_random_walk", "gyro_random_walk", "rad / s^2 / sqrt(Hz)"),
                    ("accelerometer_noise_density", "accel_noise_density", "m / s^2 / sqrt(Hz)"),
                    ("accelerometer_random_walk", "accel_random_walk", "m / s^3 / sqrt(Hz)"))
_BIAS_KEYS = (("gyroscope_bias_sigma", "gyro_bias_sigma", "rad / s"),
              ("accelerometer_bias_sigma", "accel_bias_sigma", "m / s^2"))


def check(source: ExportSource) -> None:
    """EuRoC's body frame is the IMU: the sequence needs one, and non-negative times."""
    if not source.has_imu:
        raise InputFileError(source.path, "has no IMU (imu.csv and T_cam_imu), and EuRoC's body frame is the "
                                          "IMU: generate with --imu, or export --format tum or rosbag2")
    source.require_nonnegative_times("EuRoC")


def _T_BS(T: np.ndarray) -> list[str]:
    rows = [", ".join(yaml_float(v) for v in row) for row in np.asarray(T, dtype=np.float64)]
    return ["T_BS:", "  cols: 4", "  rows: 4", "  data: [" + (",\n         ".join(rows)) + "]"]


def camera_yaml(source: ExportSource, T_imu_cam: np.ndarray, comment: str) -> str:
    """A cam*/sensor.yaml in the release's form."""
    I, lens = source.intrinsics, source.lens
    if lens is not None and lens.is_fisheye:
        model, coeffs = "equidistant", lens.coeffs
    else:
        model, coeffs = "radial-tangential", lens.coeffs if lens is not None else (0.0, 0.0, 0.0, 0.0)
    lines = ["# General sensor definitions.", "sensor_type: camera", f"comment: {json.dumps(comment)}", "",
             "# Sensor extrinsics wrt. the body-frame (the IMU).", *_T_BS(T_imu_cam), "",
             "# Camera specific definitions.", f"rate_hz: {yaml_float(source.fps)}",
             f"resolution: [{I.width}, {I.height}]", "camera_model: pinhole",
             f"intrinsics: {yaml_list([I.fx, I.fy, I.cx, I.cy])} # fu, fv, cu, cv",
             f"distortion_model: {model}",
             f"distortion_coefficients: {yaml_list(coeffs)}"
             + ("  # k1, k2, k3, k4" if model == "equidistant" else
                "  # k1, k2, p1, p2" + (", k3" if len(coeffs) == 5 else ""))]
    return "\n".join(lines) + "\n"


def imu_yaml(source: ExportSource) -> str:
    params = source.imu_params or {}
    lines = ["# General sensor definitions.", "sensor_type: imu",
             "comment: " + json.dumps(f"mvrope export of {source.path.name}, IMU preset "
                                      f"{(source.meta.get('sensors') or {}).get('imu', {}).get('preset', 'unknown')}"),
             "",
             "# Sensor extrinsics wrt. the body-frame (the IMU is the body).", *_T_BS(np.eye(4)), "",
             f"rate_hz: {yaml_float(source.imu_rate_hz)}", "",
             "# inertial sensor noise model parameters (static), noise_scale applied"]
    lines += [f"{theirs}: {yaml_float(params[ours])}  # [ {unit} ]" for theirs, ours, unit in _KALIBR_IMU_KEYS
              if ours in params]
    bias = [(theirs, ours, unit) for theirs, ours, unit in _BIAS_KEYS if ours in params]
    if bias:
        lines += ["", "# turn-on bias std the simulation drew the initial bias from "
                      "(not Kalibr keys; mvrope's reader reads them)"]
        lines += [f"{theirs}: {yaml_float(params[ours])}  # [ {unit} ]" for theirs, ours, unit in bias]
    return "\n".join(lines) + "\n"


def groundtruth_csv(source: ExportSource) -> tuple[str, bool]:
    """(state_groundtruth_estimate0/data.csv, whether velocity and biases are in it)."""
    state = source.body_state()
    T = state.T_world_imu
    q_xyzw = quaternions_xyzw(T)
    columns = [T[:, :3, 3], q_xyzw[:, [3, 0, 1, 2]]]
    if state.complete:
        columns += [state.velocity_world_m_s, state.gyro_bias_rad_s, state.accel_bias_m_s2]
        header = GROUNDTRUTH_HEADER
    else:
        header = ",".join(GROUNDTRUTH_HEADER.split(",")[:8])
    values = np.concatenate(columns, axis=1)
    rows = [header] + [",".join([str(int(ns))] + [repr(float(v)) for v in row])
                       for ns, row in zip(source.timestamps_ns, values)]
    return "\n".join(rows) + "\n", state.complete


def _camera(source: ExportSource, folder: Path, T_imu_cam: np.ndarray, comment: str) -> None:
    folder.mkdir(parents=True)
    (folder / "sensor.yaml").write_text(camera_yaml(source, T_imu_cam, comment))
    rows = ["#timestamp [ns],filename"] + [f"{int(ns)},{int(ns)}.png" for ns in source.timestamps_ns]
    (folder / "data.csv").write_text("\n".join(rows) + "\n")


def write(source: ExportSource, out: Path, name: str, progress=None) -> dict:
    """Write OUT/mav0 into ``out`` (an empty folder, to be renamed ``name``); returns export.json's "streams"."""
    mav = out / "mav0"
    T_imu_cam = invert_transform(source.T_cam_imu)
    _camera(source, mav / "cam0", T_imu_cam, f"mvrope export of {source.path.name}: the colour camera, as recorded")
    streams = {"cam0": "NNNN_color.png as recorded (RGB)"}
    stereo = source.has_stereo
    if stereo:
        _camera(source, mav / "cam1", T_imu_cam @ source.T_left_right,
                f"mvrope export of {source.path.name}: the right camera, as recorded")
        streams["cam1"] = "NNNN_right.png as recorded (RGB); T_BS = T_imu_cam T_left_right"
    for i, ns in enumerate(source.timestamps_ns):
        frame = source.frame(i, {"right_rgb"} if stereo else set())
        write_png(mav / "cam0" / "data" / f"{int(ns)}.png", frame.color_rgb)
        if stereo:
            if frame.right_rgb is None:
                raise InputFileError(source.path, f"frame {i} has no right image (NNNN_right.png)")
            write_png(mav / "cam1" / "data" / f"{int(ns)}.png", frame.right_rgb)
        if progress is not None:
            progress(i + 1, len(source))
    (mav / "imu0").mkdir()
    (mav / "imu0" / "sensor.yaml").write_text(imu_yaml(source))
    (mav / "imu0" / "data.csv").write_text(format_imu_csv(source.imu))
    streams["imu0"] = "imu.csv (readings with noise and bias)"
    if source.T_world_cam is not None:
        gt = mav / "state_groundtruth_estimate0"
        gt.mkdir()
        text, complete = groundtruth_csv(source)
        (gt / "data.csv").write_text(text)
        (gt / "sensor.yaml").write_text("\n".join([
            "# General sensor definitions.", "sensor_type: visual-inertial",
            "comment: " + json.dumps(f"mvrope export of {source.path.name}: the simulation's exact body (IMU) "
                                     f"state at the frame stamps"),
            "", *_T_BS(np.eye(4))]) + "\n")
        streams["state_groundtruth_estimate0"] = ("T_world_imu = T_world_cam T_cam_imu at each frame stamp"
                                                  + (", velocity and biases from the simulation" if complete
                                                     else " (pose only: velocity and biases unknown)"))
    streams["left_out"] = ["depth, masks, NOCS maps, object poses (EuRoC holds none)", "imu_gt.csv"]
    return streams
