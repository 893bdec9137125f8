"""Calibration error (issue 15): the intrinsics a sequence reports are off by the configured amount,
the truth is kept beside them, and nothing rendered changes."""

import dataclasses
import json

import numpy as np
import pytest

from mvrope.errors import ConfigError
from mvrope.io.sequence_folder import SequenceFolder
from mvrope.types import Intrinsics
from sim.generator import generate_sensor_variants
from sim.sensors.camera_model import CAMERA_PRESETS, CameraModelParams
from sim.sensors.calibration_error import has_calibration_error, reported_intrinsics
from sim.sensors.config import CameraTable

TRUE = Intrinsics(140.0, 138.0, 81.5, 58.25, 160, 120)


def test_reported_intrinsics_closed_form():
    params = CameraModelParams(focal_error_rel=0.01, cx_error_px=2.0, cy_error_px=-1.5)
    got = reported_intrinsics(TRUE, params)
    assert (got.fx, got.fy, got.cx, got.cy) == pytest.approx((141.4, 139.38, 83.5, 56.75), abs=1e-12)
    assert (got.width, got.height) == (160, 120)
    assert reported_intrinsics(TRUE, None) is TRUE and reported_intrinsics(TRUE, CameraModelParams()) is TRUE
    assert not has_calibration_error(CameraModelParams()) and has_calibration_error(CAMERA_PRESETS["d435"])


def test_generated_sequence_reports_the_wrong_intrinsics_and_keeps_the_truth(tmp_path, tiny_scene):
    def with_camera(**kw):
        return tiny_scene.replace(sensors=dataclasses.replace(
            tiny_scene.sensors, camera=CameraTable(model="d435", exposure_s=0.0, readout_s=0.0, **kw)))

    out = [tmp_path / "calibrated", tmp_path / "off"]
    exact = dict(focal_error_rel=0.0, cx_error_px=0.0, cy_error_px=0.0)
    generate_sensor_variants([with_camera(**exact), with_camera(focal_error_rel=0.02, cx_error_px=3.0,
                                                                 cy_error_px=-2.0)], out)
    # as recorded: the preset's lens undistorted through the wrong K would differ, which is the point
    calibrated, off = SequenceFolder(out[0], undistort=False), SequenceFolder(out[1], undistort=False)
    assert calibrated.intrinsics == TRUE and "intrinsics_true" not in calibrated.meta
    assert off.intrinsics == Intrinsics(140.0 * 1.02, 138.0 * 1.02, 84.5, 56.25, 160, 120)
    assert Intrinsics.from_dict(off.meta["intrinsics_true"]) == TRUE
    for i in range(len(calibrated)):  # rendered with the true camera: every image and label the same
        a, b = calibrated.frame(i), off.frame(i)
        for name in ("color_rgb", "right_rgb", "depth_m", "mask", "nocs"):
            assert np.array_equal(getattr(a, name), getattr(b, name), equal_nan=getattr(a, name).dtype.kind == "f")
    assert (out[0] / "groundtruth.txt").read_bytes() == (out[1] / "groundtruth.txt").read_bytes()
    scene = json.loads((out[1] / "sequence.json").read_text())["scene"]["sensors"]["camera"]
    assert scene["focal_error_rel"] == 0.02 and scene["cx_error_px"] == 3.0


def test_a_focal_error_that_flips_the_image_is_a_one_line_config_error():
    with pytest.raises(ConfigError, match="focal_error_rel must be > -0.5") as info:
        CameraModelParams(focal_error_rel=-0.6)
    assert "\n" not in str(info.value)
