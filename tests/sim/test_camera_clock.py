"""The camera's clock (issue 15): frame times reported with an offset from the IMU's clock and
jitter; the truth kept; ground truth stamped with the reported times and posed at the true ones."""

import dataclasses

import numpy as np
import pytest

from mvrope.errors import ConfigError
from mvrope.io.sequence_folder import SequenceFolder
from mvrope.io.tum import read_tum
from sim.generator import generate_sensor_variants
from sim.sensors import sensor_rng
from sim.sensors.camera_clock import has_clock_error, reported_timestamps
from sim.sensors.camera_model import CameraModelParams
from sim.sensors.config import CameraTable

N_JITTER = 20000
JITTER_STD_REL = 0.03
"""The sample std of 20,000 Gaussian draws is off by 1/sqrt(2N) = 0.5 % (1 sigma) of the true one;
3 % is six of those."""


def test_offset_alone_shifts_every_time_exactly():
    true = np.arange(10) / 30.0
    got = reported_timestamps(true, CameraModelParams(time_offset_s=0.004), np.random.default_rng(0))
    assert np.array_equal(got, true + 0.004)
    assert np.array_equal(reported_timestamps(true, None, np.random.default_rng(0)), true)  # the ideal camera
    assert not has_clock_error(CameraModelParams()) and has_clock_error(CameraModelParams(timestamp_jitter_s=1e-4))


def test_jitter_has_the_configured_std_and_a_seed_gives_the_same_times():
    true = np.arange(N_JITTER) / 30.0
    params = CameraModelParams(timestamp_jitter_s=0.001)
    got = reported_timestamps(true, params, np.random.default_rng(5))
    assert abs(np.std(got - true) / 0.001 - 1) < JITTER_STD_REL
    assert abs(np.mean(got - true)) < 4 * 0.001 / np.sqrt(N_JITTER)
    assert np.array_equal(got, reported_timestamps(true, params, np.random.default_rng(5)))


def test_generated_sequence_reports_shifted_times_and_keeps_true_poses(tmp_path, tiny_scene):
    def with_camera(**kw):
        return tiny_scene.replace(sensors=dataclasses.replace(tiny_scene.sensors, camera=CameraTable(
            model="d435", exposure_s=0.0, readout_s=0.0, **kw)))

    out = [tmp_path / "synced", tmp_path / "late"]
    generate_sensor_variants([with_camera(time_offset_s=0.0, timestamp_jitter_s=0.0),
                              with_camera(time_offset_s=0.005, timestamp_jitter_s=0.0002)], out)
    synced, late = SequenceFolder(out[0]), SequenceFolder(out[1])
    true = np.asarray(late.meta["timestamps_true"])
    assert np.array_equal(true, synced.timestamps_s) and "timestamps_true" not in synced.meta
    expected = true + 0.005 + 0.0002 * sensor_rng(tiny_scene.seed, "camera_clock").standard_normal(true.shape)
    assert np.array_equal(late.timestamps_s, expected)
    gt_synced, gt_late = read_tum(out[0] / "groundtruth.txt"), read_tum(out[1] / "groundtruth.txt")
    assert np.allclose(gt_late.timestamps_s, late.timestamps_s, atol=1e-6)  # TUM text keeps ~1e-6 s
    assert np.array_equal(gt_late.positions_m, gt_synced.positions_m)  # each frame's true pose
    assert np.array_equal(gt_late.q_xyzw, gt_synced.q_xyzw)
    for i in range(len(synced)):
        assert np.array_equal(synced.frame(i).color_rgb, late.frame(i).color_rgb)


@pytest.mark.parametrize("table, message", [
    (dict(timestamp_jitter_s=-1e-3), "timestamp_jitter_s must be >= 0 seconds"),
    (dict(timestamp_jitter_s=0.004), "above a tenth of the frame period"),
])
def test_bad_clock_is_a_one_line_config_error(tmp_path, tiny_scene, table, message):
    with pytest.raises(ConfigError, match=message) as info:
        config = tiny_scene.replace(sensors=dataclasses.replace(tiny_scene.sensors,
                                                                camera=CameraTable(model="d435", **table)))
        generate_sensor_variants([config], [tmp_path / "out"])
    assert "\n" not in str(info.value)
    assert not (tmp_path / "out").exists()
