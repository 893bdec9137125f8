"""Motion blur over the exposure (issue 15): sub-frame times, the image motion that sizes them, the
trail a moving point leaves (length = image speed x exposure time), and the generator end to end."""

import dataclasses
import json
import hashlib

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mvrope.errors import ConfigError
from mvrope.io.sequence_folder import SequenceFolder
from sim.generator import generate_sensor_variants
from sim.sensors.camera_model import CAMERA_PRESETS, RENDER_GAMMA
from sim.sensors.config import CameraTable
from sim.sensors.motion_blur import (MAX_SUBFRAMES, accumulate_linear, max_image_motion_px, subframe_count,
                                     subframe_times)
from sim.sensors.rolling_shutter import rolling_shutter_color

K = np.array([[500.0, 0.0, 319.5], [0.0, 500.0, 239.5], [0.0, 0.0, 1.0]])
W, H = 640, 480


def test_subframe_times_are_the_middles_of_equal_parts_of_the_exposure_around_the_frame_time():
    times = subframe_times(2.0, 0.01, 4)
    assert np.allclose(times, 2.0 + np.array([-0.00375, -0.00125, 0.00125, 0.00375]), atol=1e-15)
    assert subframe_times(1.0, 0.02, 1).tolist() == [1.0]


def test_image_motion_of_a_pure_rotation_is_the_closed_form_shift_of_each_pixel():
    """Turning about the camera's y axis by theta moves pixel column u to
    cx + fx tan(atan((u - cx) / fx) - theta), whatever the depth."""
    theta = np.radians(2.0)
    T_b = np.eye(4)
    T_b[:3, :3] = Rotation.from_rotvec([0, theta, 0]).as_matrix()
    depth = np.full((H, W), 0.8)
    u = np.arange(0, W, 16, dtype=float)
    expected = np.abs(K[0, 2] + K[0, 0] * np.tan(np.arctan((u - K[0, 2]) / K[0, 0]) - theta) - u)
    v = np.arange(0, H, 16, dtype=float)
    # rows off the centre also move vertically: compare against the full projection of the grid
    x = (u[None, :] - K[0, 2]) / K[0, 0]
    y = (v[:, None] - K[1, 2]) / K[1, 1]
    R = T_b[:3, :3].T  # world (= camera a) into camera b
    p = np.stack(np.broadcast_arrays(x, y, np.ones_like(x)), axis=-1) @ R.T
    du = K[0, 0] * p[..., 0] / p[..., 2] + K[0, 2] - u[None, :]
    dv = K[1, 1] * p[..., 1] / p[..., 2] + K[1, 2] - v[:, None]
    got = max_image_motion_px(np.eye(4), depth, K, np.eye(4), T_b)
    assert got == pytest.approx(float(np.hypot(du, dv).max()), abs=1e-9)
    assert got >= expected.max() - 1e-9  # at least the horizontal shift of the worst column


def test_image_motion_of_a_sideways_translation_is_fx_times_baseline_over_depth():
    T_b = np.eye(4)
    T_b[0, 3] = 0.01
    depth = np.full((H, W), 0.5)
    assert max_image_motion_px(np.eye(4), depth, K, np.eye(4), T_b) == pytest.approx(500.0 * 0.01 / 0.5, abs=1e-9)
    assert max_image_motion_px(np.eye(4), np.zeros((H, W)), K, np.eye(4), T_b) == 0.0


def test_subframe_count_keeps_each_step_within_the_bound():
    assert subframe_count(0.0, 1.0) == 1
    assert subframe_count(7.2, 1.0) == 8
    assert subframe_count(7.2, 0.5) == 15
    assert subframe_count(1e6, 1.0) == MAX_SUBFRAMES
    assert subframe_count(float("inf"), 1.0) == MAX_SUBFRAMES


SPEED_M_S = 0.5
DEPTH_M = 1.0
X0 = 200


def line_renderer(T_world_cam):
    """A one-pixel white vertical line on black, as a camera translating along x at a plane
    DEPTH_M away sees it: column X0 - fx x / Z (nearest pixel)."""
    image = np.zeros((8, W, 3), np.uint8)
    image[:, int(round(X0 - K[0, 0] * T_world_cam[0, 3] / DEPTH_M))] = 255
    return image


def sideways_poses(times):
    T = np.tile(np.eye(4), (len(times), 1, 1))
    T[:, 0, 3] = SPEED_M_S * np.asarray(times)
    return T


@pytest.mark.parametrize("exposure_s", [0.004, 0.01, 0.03])
def test_a_moving_line_leaves_a_trail_of_image_speed_times_exposure_with_its_energy_and_centre(exposure_s):
    """Image speed v = fx V / Z = 250 px/s; the trail spans v T (1, 2.5 and 7.5 px) within one
    sub-frame step (1 px), keeps the line's linear energy (to the 8-bit rounding of each column)
    and is centred on the line's position at the middle of the exposure (the frame's pose)."""
    depth = np.full((8, W), DEPTH_M)
    image, n = rolling_shutter_color(line_renderer, sideways_poses, 0.0, exposure_s, 0.0, K, depth, step_px=1.0)
    linear = (image[0, :, 0] / 255.0) ** RENDER_GAMMA
    lit = np.flatnonzero(linear > 0)
    speed_px_s = K[0, 0] * SPEED_M_S / DEPTH_M
    assert n == int(np.ceil(speed_px_s * exposure_s - 1e-9))
    assert abs((lit[-1] - lit[0] + 1) - speed_px_s * exposure_s) <= 1.0
    assert abs(linear.sum() - 1.0) < len(lit) * 1.0 / 255
    centroid = float((linear * np.arange(W)).sum() / linear.sum())
    assert abs(centroid - X0) <= 0.5


def test_accumulation_is_a_mean_in_linear_light():
    black, white = np.zeros((2, 2, 3), np.uint8), np.full((2, 2, 3), 255, np.uint8)
    mixed = accumulate_linear([black, white])
    assert (mixed == round(255 * 0.5 ** (1 / RENDER_GAMMA))).all()  # 180, not the 128 of a mean of codes
    assert (accumulate_linear([white]) == white).all()




def digest(path):
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(path.iterdir()) if p.is_file()}


def test_generated_sequences_blur_only_the_colour_images_and_record_the_exposure(tmp_path, tiny_scene):
    base = tiny_scene

    def with_camera(**kw):
        return base.replace(sensors=dataclasses.replace(base.sensors, camera=CameraTable(model="d435", **kw)))

    out = [tmp_path / n for n in ("sharp", "blurred", "again")]
    sharp_camera, blurred_camera = with_camera(exposure_s=0.0, readout_s=0.0), with_camera(exposure_s=0.02, readout_s=0.0)
    generate_sensor_variants([sharp_camera, blurred_camera, blurred_camera], out)
    sharp, blurred, again = (digest(p) for p in out)
    assert blurred == again  # seeded: the same bytes
    for name in ("0000_depth_gt.png", "0000_mask.png", "0000_coord.png", "groundtruth.txt"):
        assert blurred[name] == sharp[name]
    assert blurred["0000_color.png"] != sharp["0000_color.png"]
    assert blurred["0001_right.png"] != sharp["0001_right.png"]
    meta = SequenceFolder(out[1]).meta["sensors"]["camera"]
    assert meta["params"] == json.loads(json.dumps(dataclasses.asdict(dataclasses.replace(
        CAMERA_PRESETS["d435"], exposure_s=0.02, readout_s=0.0))))
    shutter = SequenceFolder(out[1]).meta["sensors"]["shutter"]
    assert shutter["kind"] == "global" and shutter["exposure_s"] == 0.02 and shutter["line_delay_s"] == 0.0
    assert "shutter" not in SequenceFolder(out[0]).meta["sensors"]


@pytest.mark.parametrize("table, message", [
    (dict(exposure_s=-0.01), "exposure_s must be >= 0 seconds"),
    (dict(blur_step_px=0.0), "blur_step_px must be > 0 pixels"),
    (dict(exposure_s=0.05), "longer than the frame period"),
])
def test_bad_exposure_is_a_one_line_config_error(tmp_path, tiny_scene, table, message):
    base = tiny_scene
    with pytest.raises(ConfigError, match=message) as info:  # when the table is read, or when the rig is built
        config = base.replace(sensors=dataclasses.replace(base.sensors, camera=CameraTable(model="d435", **table)))
        generate_sensor_variants([config], [tmp_path / "out"])
    assert "\n" not in str(info.value)
    assert not (tmp_path / "out").exists()
