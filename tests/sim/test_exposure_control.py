"""Vignetting and auto-exposure (issue 15): the cos^4 law against its closed form, the
auto-exposure's step response against its time constant, and the generator end to end."""

import dataclasses
import math

import numpy as np
import pytest

from mvrope.errors import ConfigError
from mvrope.io.sequence_folder import SequenceFolder
from sim.generator import generate_sensor_variants
from sim.sensors.camera_model import CameraModelParams
from sim.sensors.config import CameraTable
from sim.sensors.exposure_control import AutoExposure, metered_mean, vignetting_gain

K = np.array([[100.0, 0.0, 49.5], [0.0, 100.0, 39.5], [0.0, 0.0, 1.0]])
FPS = 30.0
TIME_CONSTANT_S = 0.3


def test_vignetting_is_the_cos4_law_at_full_strength_and_none_at_zero():
    gain = vignetting_gain(K, 80, 100, 1.0)
    # principal point at (0, 0): the pixel 100 px right of it (x = 1) sees the axis at 45 deg,
    # cos^4 = 1/4; the one 100 px right and down (x = y = 1): cos^2 = 1/3, cos^4 = 1/9
    corner = vignetting_gain(np.array([[100.0, 0, 0], [0, 100.0, 0], [0, 0, 1]]), 101, 101, 1.0)
    assert corner[0, 100] == pytest.approx(0.25, rel=1e-12) and corner[100, 100] == pytest.approx(1 / 9, rel=1e-12)
    assert corner[0, 0] == 1.0 and gain.max() <= 1.0
    half = vignetting_gain(K, 80, 100, 0.5)
    assert np.allclose(half, 1 - 0.5 * (1 - gain), atol=1e-15)
    assert (vignetting_gain(K, 80, 100, 0.0) == 1.0).all()


def test_auto_exposure_follows_a_brightness_step_with_its_time_constant():
    """The scene turns 4x brighter at frame 30: the gain falls from target/0.1 toward target/0.4,
    and reaches 1 - 1/e of the way after tau seconds (first-order lag, frame by frame)."""
    ae = AutoExposure(target=0.18, time_constant_s=TIME_CONSTANT_S)
    scene = np.where(np.arange(120) < 30, 0.1, 0.4)
    gain = ae.initial_gain(scene[0])
    gains = []
    for mean in scene:
        gains.append(gain)
        gain = ae.next_gain(gain, gain * mean, 1.0 / FPS)
    gains = np.array(gains)
    assert gains[:31] == pytest.approx(1.8)  # settled before the step, which it meters at frame 30
    done = (gains[30:] - 1.8) / (0.45 - 1.8)  # fraction of the way to the new gain, frame by frame
    frames = np.arange(len(done))
    assert done == pytest.approx(1 - np.exp(-frames / (TIME_CONSTANT_S * FPS)), abs=1e-12)
    assert done[int(round(TIME_CONSTANT_S * FPS))] == pytest.approx(1 - math.exp(-1), abs=1e-12)  # tau: 1 - 1/e


def test_metering_clips_at_full_scale():
    assert metered_mean(np.array([0.5, 2.0])) == 0.75


def test_generated_sequence_records_its_gains_and_vignetting_darkens_the_corners(tmp_path, tiny_scene):
    def with_camera(**kw):
        return tiny_scene.replace(sensors=dataclasses.replace(tiny_scene.sensors, camera=CameraTable(
            model="d435", exposure_s=0.0, readout_s=0.0, read_noise_e=0.0, bayer=False, **kw)))

    out = [tmp_path / "flat", tmp_path / "vignetted", tmp_path / "auto"]
    generate_sensor_variants([with_camera(vignetting=0.0, auto_exposure=False),
                              with_camera(vignetting=1.0, auto_exposure=False),
                              with_camera(vignetting=0.0, auto_exposure=True)], out)
    flat, vignetted, auto = (SequenceFolder(p) for p in out)
    a, b = flat.frame(0).color_rgb.astype(float), vignetted.frame(0).color_rgb.astype(float)
    assert b[:10, :10].mean() < 0.85 * a[:10, :10].mean()  # corners: cos^4 ~ 0.6 there
    assert abs(b[55:65, 75:85].mean() - a[55:65, 75:85].mean()) < 3  # the centre keeps its light
    assert "exposure_gains" not in flat.meta and len(auto.meta["exposure_gains"]) == 2
    assert auto.meta["exposure_gains"][0] > 0


def test_bad_exposure_control_is_a_one_line_config_error():
    for kw, message in ((dict(vignetting=1.5), "vignetting must be in"), (dict(ae_target=1.0), "ae_target"),
                        (dict(ae_time_constant_s=0.0), "ae_time_constant_s")):
        with pytest.raises(ConfigError, match=message) as info:
            CameraModelParams(**kw)
        assert "\n" not in str(info.value)
