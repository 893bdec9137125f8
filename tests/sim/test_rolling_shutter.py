"""Rolling shutter (issue 15): a vertical line moving sideways is sheared by line delay x image
speed per row, the first row keeps the frame's pose, a zero readout is the global shutter's blur
exactly, and the generator records the line delay."""

import dataclasses

import numpy as np
import pytest

from mvrope.errors import ConfigError
from mvrope.io.sequence_folder import SequenceFolder
from sim.generator import generate_sensor_variants
from sim.sensors.camera_model import RENDER_GAMMA
from sim.sensors.config import CameraTable
from sim.sensors.rolling_shutter import line_delay_s, rolling_shutter_color, row_sample_ranges

K = np.array([[500.0, 0.0, 319.5], [0.0, 500.0, 99.5], [0.0, 0.0, 1.0]])
H, W = 200, 640
SPEED_M_S = 0.5
DEPTH_M = 1.0
X0 = 300
SPEED_PX_S = K[0, 0] * SPEED_M_S / DEPTH_M  # 250 px/s


def line_renderer(T_world_cam):
    """A one-pixel white vertical line on black, as a camera moving along x at SPEED_M_S in front of
    a plane DEPTH_M away sees it: column X0 - fx x / Z (nearest pixel)."""
    image = np.zeros((H, W, 3), np.uint8)
    image[:, int(round(X0 - K[0, 0] * T_world_cam[0, 3] / DEPTH_M))] = 255
    return image


def sideways_poses(times):
    T = np.tile(np.eye(4), (len(times), 1, 1))
    T[:, 0, 3] = SPEED_M_S * np.asarray(times)
    return T


def test_line_delay_spreads_the_readout_over_the_rows():
    assert line_delay_s(0.02, 201) == pytest.approx(1e-4)
    assert line_delay_s(0.02, 1) == 0.02


def test_row_sample_ranges_closed_form():
    """4 samples at 0.5, 1.5, 2.5, 3.5 (step 1 from 0): with exposure 2 the row at time 1.5 takes
    samples 0..2 (times within [0.5, 2.5]); with no exposure each row takes its nearest sample."""
    lo, hi = row_sample_ranges(3, 1.5, 2.0, 2.0, 0.0, 1.0, 4)  # rows at 1.5, 2.5, 3.5
    assert lo.tolist() == [0, 1, 2] and hi.tolist() == [2, 3, 3]
    lo, hi = row_sample_ranges(3, 0.6, 0.0, 2.0, 0.0, 1.0, 4)  # rows at 0.6, 1.6, 2.6
    assert lo.tolist() == hi.tolist() == [0, 1, 2]


@pytest.mark.parametrize("readout_s", [0.008, 0.02, 0.03])
def test_a_vertical_line_moving_sideways_is_sheared_by_line_delay_times_image_speed(readout_s):
    """Row r is exposed at t + r delay, so its line sits at X0 - v r delay: a shear of v x readout
    (2, 5 and 7.5 px) over the image, within one render step (1 px) on every row; row 0 is at X0,
    the frame's pose (the first row's)."""
    depth = np.full((H, W), DEPTH_M)
    image, n = rolling_shutter_color(line_renderer, sideways_poses, 0.0, 0.0, readout_s, K, depth, step_px=1.0)
    columns = np.array([np.flatnonzero(row[:, 0])[0] for row in image])
    expected = X0 - SPEED_PX_S * np.arange(H) * line_delay_s(readout_s, H)
    assert n == int(np.ceil(SPEED_PX_S * readout_s - 1e-9))
    assert np.abs(columns - expected).max() <= 1.0
    assert columns[0] == X0
    # the fitted shear over the image: within one render step (1 px) plus the test renderer's
    # nearest-pixel rounding (0.5 px) of v x readout
    shear = -np.polyfit(np.arange(H), columns, 1)[0] * (H - 1)
    assert abs(shear - SPEED_PX_S * readout_s) <= 1.5


def test_with_an_exposure_every_row_is_blurred_around_its_own_time():
    """Exposure 10 ms (a 2.5 px trail) and readout 20 ms: each row's linear energy is the line's,
    centred on the line's position at that row's time."""
    depth = np.full((H, W), DEPTH_M)
    image, _ = rolling_shutter_color(line_renderer, sideways_poses, 0.0, 0.01, 0.02, K, depth, step_px=1.0)
    linear = (image[..., 0] / 255.0) ** RENDER_GAMMA
    centre = (linear * np.arange(W)).sum(axis=1) / linear.sum(axis=1)
    expected = X0 - SPEED_PX_S * np.arange(H) * line_delay_s(0.02, H)
    assert np.abs(centre - expected).max() <= 0.75
    assert np.abs(linear.sum(axis=1) - 1.0).max() < 4 / 255


def test_generated_sequence_records_the_line_delay_and_keeps_the_ground_truth(tmp_path, tiny_scene):
    base = tiny_scene

    def with_camera(**kw):
        return base.replace(sensors=dataclasses.replace(base.sensors, camera=CameraTable(model="d435", **kw)))

    out = [tmp_path / "global", tmp_path / "rolling"]
    generate_sensor_variants([with_camera(readout_s=0.0), with_camera(readout_s=0.02)], out)
    glob, rolling = SequenceFolder(out[0]), SequenceFolder(out[1])
    shutter = rolling.meta["sensors"]["shutter"]
    assert shutter["kind"] == "rolling" and shutter["readout_s"] == 0.02
    assert shutter["line_delay_s"] == pytest.approx(0.02 / 119)
    assert glob.meta["sensors"]["shutter"]["kind"] == "global"
    assert (out[0] / "groundtruth.txt").read_bytes() == (out[1] / "groundtruth.txt").read_bytes()
    assert not np.array_equal(glob.frame(1).color_rgb, rolling.frame(1).color_rgb)
    assert np.array_equal(glob.frame(1).mask, rolling.frame(1).mask)


@pytest.mark.parametrize("table, message", [
    (dict(readout_s=-0.001), "readout_s must be >= 0 seconds"),
    (dict(readout_s=0.05), "readout_s: 0.05 s is longer than the frame period"),
])
def test_bad_readout_is_a_one_line_config_error(tmp_path, tiny_scene, table, message):
    base = tiny_scene
    with pytest.raises(ConfigError, match=message) as info:
        config = base.replace(sensors=dataclasses.replace(base.sensors, camera=CameraTable(model="d435", **table)))
        generate_sensor_variants([config], [tmp_path / "out"])
    assert "\n" not in str(info.value)
    assert not (tmp_path / "out").exists()
