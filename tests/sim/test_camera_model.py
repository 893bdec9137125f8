"""The colour camera's photometric sensor model (issue 15): noise against its analytic variance,
the ideal camera as the identity, seeding, JPEG, Bayer demosaicing, the ``[sensors.camera]`` table
and its trip through the generator and sequence.json."""

import dataclasses
import hashlib
import json

import numpy as np
import pytest

from mvrope.cli import build_parser
from mvrope.cli import main as mvrope_main
from mvrope.cli.generate import CAMERA_MODELS, load_config
from mvrope.errors import ConfigError
from mvrope.io.sequence_folder import SequenceFolder
from sim.config import load_scene_config, scene_config_from_dict
from sim.generator import generate_sensor_variants
from sim.sensors import CameraModel, SensorRig, sensor_rng
from sim.sensors.camera_model import (CAMERA_MODEL_NAMES, CAMERA_PRESETS, IDEAL_CAMERA, RENDER_GAMMA,
                                      CameraModelParams, apply_camera_model, jpeg_round_trip)
from sim.sensors.config import CameraTable, SensorsConfig
from tiny_scene import tiny_scene_toml

VARIANCE_REL_TOL = 0.05
"""Measured noise variance against the prediction; issue 15 asks for 10 %, this holds to 5 %. The
prediction (delta method through the tone curve, raw and 8-bit rounding as independent step^2 / 12)
is within 1.6 % of the exact variance of every case and level below (computed once by summing the
Poisson x Gaussian x rounding distribution); the estimate's own sampling error is sqrt(2 / N):
0.8 % for a flat patch's 30 000 values, 0.95 % for the 22 000 native sites of one colour in a Bayer
patch. A slip of the gain or the read noise changes the variance by far more (x gain^2, or +36 e-^2
against 27 e- of shot noise in the read-noise case)."""
PATCH_SHAPE = (100, 100, 3)
BAYER_PATCH_SHAPE = (300, 300, 3)
QUANTISATION_DN = 1
"""8-bit output: a noise-free chain that is not the renderer's own tone curve is off by at most the
rounding of both ends, one level."""
JPEG_Q30_OVER_Q100 = 1.5
"""RMS JPEG error at quality 30 over that at 100 on the textured image (measured 2.1; at 100 the
error is 4:2:0 chroma subsampling on the saturated colour edges, at 30 quantised DCT blocks too)."""

NOISE_FREE = dict(full_well_e=1e12, read_noise_e=0.0, adc_bits=16)
"""A camera whose shot noise (1e-6 of the signal at full scale) and raw steps (1.5e-5) lie far below
half an 8-bit level everywhere: the chain's deterministic part alone."""


def flat(value: int, shape=PATCH_SHAPE) -> np.ndarray:
    return np.full(shape, value, dtype=np.uint8)


def textured_image(height=120, width=160) -> np.ndarray:
    """Gradients, a sinusoid and two saturated rectangles: edges and smooth shading, (H, W, 3) uint8."""
    y, x = np.mgrid[0:height, 0:width]
    image = np.stack([40 + 150 * x / width, 60 + 120 * y / height, 100 + 80 * np.sin(x / 9.0 + y / 13.0)], -1)
    image[30:70, 40:90] = (200, 60, 40)
    image[80:110, 100:150] = (30, 160, 220)
    return image.astype(np.uint8)


def predicted_variance_dn(value: int, params: CameraModelParams) -> float:
    """Noise variance (DN^2) of a flat patch of rendered ``value``, derived here from the physics and
    not from the module: the renderer's gamma 2 decoded, Poisson (variance = mean electrons) plus
    read noise, scaled to the raw full scale, the raw ADC's and the output's rounding (step^2 / 12,
    Sheppard), through the tone curve's slope (delta method)."""
    s = (value / 255.0) ** RENDER_GAMMA
    white_e = params.full_well_e / params.gain
    raw_step = 1.0 / (2 ** params.adc_bits - 1)
    var_signal = (s * white_e + params.read_noise_e ** 2) / white_e ** 2 + raw_step ** 2 / 12
    if params.tone_curve == "srgb":
        slope = 1.055 / 2.4 * s ** (1 / 2.4 - 1)
    else:
        slope = s ** (1 / params.gamma - 1) / params.gamma
    return (255 * slope) ** 2 * var_signal + 1 / 12


NOISE_CASES = {
    # the D435 preset without its mosaic: shot-noise dominated, sRGB, 10-bit raw
    "d435": dataclasses.replace(CAMERA_PRESETS["d435"], bayer=False),
    # read-noise dominated at the low level (36 e-^2 read against 27 e- shot), linear output
    "read_noise_linear": CameraModelParams(full_well_e=4300.0, read_noise_e=6.0, gain=8.0, adc_bits=10,
                                           tone_curve="gamma", gamma=1.0),
    # unity gain and a deep well: small noise (1.3 DN), where the 8-bit rounding is 5 % of the variance.
    # 14 bits, as a 12-bit raw's codes fall 0.145 DN apart at the low level, close to 1/7 DN: the
    # output's rounding aliases with them and adds 4.7 % more than step^2 / 12 (exact distribution).
    "unity_gain_gamma_2_2": CameraModelParams(full_well_e=10000.0, read_noise_e=2.0, gain=1.0, adc_bits=14,
                                              tone_curve="gamma", gamma=2.2),
}


@pytest.mark.parametrize("case", NOISE_CASES)
@pytest.mark.parametrize("value", [57, 99, 161, 228])  # linear signal 0.05, 0.15, 0.40, 0.80
def test_noise_variance_on_a_flat_patch_matches_shot_plus_read_noise_through_the_tone_curve(case, value):
    params = NOISE_CASES[case]
    out = apply_camera_model(flat(value), params, np.random.default_rng(1000 + value))
    measured = np.var(out.astype(np.float64))
    predicted = predicted_variance_dn(value, params)
    print(f"{case} value {value}: variance {measured:.3f} DN^2, predicted {predicted:.3f}")
    assert measured == pytest.approx(predicted, rel=VARIANCE_REL_TOL)


@pytest.mark.parametrize("demosaic", ["bilinear", "ea"])
def test_bayer_noise_at_native_photosites_is_the_per_photosite_prediction(demosaic):
    # Away from the border, OpenCV's demosaicing keeps each photosite's own value in its own channel,
    # so R at R sites and B at B sites carry one photosite's noise each.
    params = dataclasses.replace(CAMERA_PRESETS["d435"], demosaic=demosaic)
    value = 99
    out = apply_camera_model(flat(value, BAYER_PATCH_SHAPE), params, np.random.default_rng(7)).astype(np.float64)
    predicted = predicted_variance_dn(value, params)
    red_sites, blue_sites = out[2:-2:2, 2:-2:2, 0], out[3:-2:2, 3:-2:2, 2]
    for name, sites in (("R", red_sites), ("B", blue_sites)):
        print(f"{demosaic} {name} sites: variance {np.var(sites):.3f} DN^2, predicted {predicted:.3f}")
        assert np.var(sites) == pytest.approx(predicted, rel=VARIANCE_REL_TOL)
    # the interpolated channels average neighbours: less noise than a photosite's
    assert np.var(out[2:-2:2, 2:-2:2, 2]) < 0.8 * predicted


def test_ideal_camera_returns_the_rendered_bytes():
    image = textured_image()
    out = IDEAL_CAMERA.apply(image, np.random.default_rng(0))
    assert out.dtype == np.uint8 and out.tobytes() == image.tobytes() and out is not image


def test_noise_free_chain_with_the_renderers_tone_curve_is_the_identity():
    params = CameraModelParams(**NOISE_FREE, tone_curve="gamma", gamma=RENDER_GAMMA)
    every_value = np.repeat(np.arange(256, dtype=np.uint8), 3).reshape(16, 16, 3)
    assert np.array_equal(apply_camera_model(every_value, params, np.random.default_rng(0)), every_value)


def test_seeded_runs_reproduce_and_different_seeds_differ():
    image = textured_image()
    model = CameraModel("phone", CAMERA_PRESETS["phone"])
    a = model.apply(image, sensor_rng(5, "camera", 3))
    b = model.apply(image, sensor_rng(5, "camera", 3))
    assert np.array_equal(a, b)
    for other in (sensor_rng(6, "camera", 3), sensor_rng(5, "camera", 4), sensor_rng(5, "camera_right", 3)):
        assert not np.array_equal(a, model.apply(image, other))


def test_jpeg_error_grows_as_quality_falls():
    noisy = apply_camera_model(textured_image(), CAMERA_PRESETS["d435"], np.random.default_rng(0))
    rms = {q: np.sqrt(np.mean((jpeg_round_trip(noisy, q).astype(np.float64) - noisy) ** 2))
           for q in (100, 80, 50, 30, 10)}
    print("JPEG rms error (DN) by quality:", {q: round(e, 2) for q, e in rms.items()})
    assert list(rms.values()) == sorted(rms.values())
    assert rms[30] > JPEG_Q30_OVER_Q100 * rms[100]
    # in the chain: the same noise draws, then the codec; quality 100 is the closer to no codec
    jpeg = dataclasses.replace(CAMERA_PRESETS["d435"], jpeg=True)
    for q in (100, 30):
        chained = apply_camera_model(textured_image(), dataclasses.replace(jpeg, jpeg_quality=q),
                                     np.random.default_rng(0))
        assert np.array_equal(chained, jpeg_round_trip(noisy, q))


@pytest.mark.parametrize("demosaic", ["bilinear", "ea"])
@pytest.mark.parametrize("tone", [("gamma", RENDER_GAMMA), ("srgb", 2.2)])
def test_bayer_demosaic_of_a_flat_colour_returns_that_colour(demosaic, tone):
    colour = np.array([200, 120, 60], dtype=np.uint8)  # R, G and B apart: a swapped channel shows
    image = np.broadcast_to(colour, (33, 47, 3)).copy()  # odd height and width: a partial 2x2 cell
    common = dict(NOISE_FREE, tone_curve=tone[0], gamma=tone[1])
    without = apply_camera_model(image, CameraModelParams(**common), np.random.default_rng(0))
    with_bayer = apply_camera_model(image, CameraModelParams(**common, bayer=True, demosaic=demosaic),
                                    np.random.default_rng(0))
    assert np.array_equal(with_bayer, without)
    linear = (colour / 255.0) ** RENDER_GAMMA
    encoded = np.sqrt(linear) if tone[0] == "gamma" else 1.055 * linear ** (1 / 2.4) - 0.055  # sRGB, x > 0.0031
    assert np.abs(with_bayer.astype(float) - 255 * encoded).max() <= QUANTISATION_DN


# ----------------------------------------------------------------------------- configuration


@pytest.mark.parametrize("table, named", [
    ("model = 'd435'\nread_noise_e = -1.0", "sensors.camera.read_noise_e"),
    ("model = 'zed2'\ngain = 0.0", "sensors.camera.gain"),
    ("model = 'phone'\njpeg_quality = 101", "sensors.camera.jpeg_quality"),
    ("model = 'phone'\njpeg_quality = 0", "sensors.camera.jpeg_quality"),
    ("model = 'd435'\nfull_well_e = 0.0", "sensors.camera.full_well_e"),
    ("model = 'd435'\nadc_bits = 20", "sensors.camera.adc_bits"),
    ("model = 'd435'\ndemosaic = 'vng'", "sensors.camera.demosaic"),
    ("model = 'd435'\ntone_curve = 'log'", "sensors.camera.tone_curve"),
    ("model = 'd435'\nshutter = 'global'", "sensors.camera.shutter"),
    ("model = 'gopro'", "sensors.camera.model"),
    ("model = 'd435'\nread_noise_e = 'high'", "sensors.camera.read_noise_e"),
    ("model = 'ideal'\nread_noise_e = 3.0", "sensors.camera.read_noise_e"),
    ("model = 'd435'\njpeg_quality = 80", "sensors.camera.jpeg_quality"),  # no effect without jpeg
    ("model = 'd435'\ngamma = 2.0", "sensors.camera.gamma"),  # no effect with the sRGB curve
])
def test_bad_camera_tables_are_one_line_config_errors_naming_the_key(tmp_path, table, named):
    scene = tmp_path / "scene.toml"
    scene.write_text("[sensors.camera]\n" + table + "\n")
    with pytest.raises(ConfigError) as info:
        load_scene_config(scene)
    message = str(info.value)
    assert named in message and str(scene) in message and len(message.splitlines()) == 1, message


def test_bad_camera_table_from_the_command_line_exits_2_and_writes_nothing(tmp_path, capsys):
    scene = tmp_path / "scene.toml"
    scene.write_text("frames = 2\n[sensors.camera]\nmodel = 'd435'\ngain = -2.0\n")
    code = mvrope_main(["generate", "--out", str(tmp_path / "seq"), "--scene", str(scene), "--no-progress"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and "sensors.camera.gain" in err and len(err.splitlines()) == 1, err
    assert not (tmp_path / "seq").exists()


def test_camera_table_lists_exactly_the_model_parameters_and_the_cli_the_presets():
    table_fields = {f.name for f in dataclasses.fields(CameraTable)} - {"model"}
    assert table_fields == {f.name for f in dataclasses.fields(CameraModelParams)}
    assert CAMERA_MODELS == CAMERA_MODEL_NAMES


def test_overrides_replace_only_their_preset_numbers():
    sensors = SensorsConfig(camera=CameraTable(model="zed2", read_noise_e=3.0, jpeg=True, jpeg_quality=80))
    rig = SensorRig.from_config(sensors, camera_fps=30.0)
    assert rig.camera.params == dataclasses.replace(CAMERA_PRESETS["zed2"], read_noise_e=3.0, jpeg=True,
                                                    jpeg_quality=80)
    assert SensorRig.from_config(SensorsConfig(), camera_fps=30.0).camera.is_ideal


def test_camera_option_sets_the_model_and_ideal_drops_the_overrides(tmp_path):
    scene = tmp_path / "scene.toml"
    scene.write_text("[sensors.camera]\nmodel = 'd435'\nread_noise_e = 3.0\n")

    def parsed(*flags):
        return load_config(build_parser().parse_args(["generate", "--out", "x", "--scene", str(scene), *flags]))

    assert parsed().sensors.camera == CameraTable(model="d435", read_noise_e=3.0)
    assert parsed("--camera", "phone").sensors.camera == CameraTable(model="phone", read_noise_e=3.0)
    assert parsed("--camera", "ideal").sensors.camera == CameraTable()


# ----------------------------------------------------------------------------- through the generator

SCENE_TOML = tiny_scene_toml(31, 2, (2, 3), "[sensors]\nstereo = true\n")
PHOTOMETRIC_ONLY = {"exposure_s": 0.0, "readout_s": 0.0, "time_offset_s": 0.0, "timestamp_jitter_s": 0.0,
                    "vignetting": 0.0, "auto_exposure": False, "distortion_model": "none", "distortion_coeffs": ()}
"""The D435's motion blur, rolling shutter, clock, vignetting, auto-exposure and lens off (their own test
files have them): each recorded image is then the photometric model applied to the rendered one,
and the ground truth is the ideal camera's."""
CAMERA_TOML = "[sensors.camera]\nmodel = 'd435'\nread_noise_e = 3.0\njpeg = true\njpeg_quality = 80\n" + "".join(
    f"{k} = {json.dumps(v)}\n" for k, v in PHOTOMETRIC_ONLY.items())


def digest(path):
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(path.iterdir()) if p.is_file()}


def test_generated_sequences_carry_the_camera_model_and_the_ideal_one_changes_nothing(tmp_path):
    (tmp_path / "plain.toml").write_text(SCENE_TOML)
    (tmp_path / "d435.toml").write_text(SCENE_TOML + CAMERA_TOML)
    base = load_scene_config(tmp_path / "plain.toml")
    from_toml = load_scene_config(tmp_path / "d435.toml")
    # variants of one scene share its source; the TOML table gives the same sensors as the dataclasses
    d435 = base.replace(sensors=from_toml.sensors)
    ideal = base.replace(sensors=dataclasses.replace(base.sensors, camera=CameraTable(model="ideal")))
    assert d435.sensors.camera == CameraTable(model="d435", read_noise_e=3.0, jpeg=True, jpeg_quality=80, **PHOTOMETRIC_ONLY)
    out = [tmp_path / n for n in ("none", "ideal", "d435")]
    generate_sensor_variants([base, ideal, d435], out)

    none_files, ideal_files, d435_files = (digest(p) for p in out)
    assert none_files == ideal_files  # every file, sequence.json included
    plain, noisy = SequenceFolder(out[0]), SequenceFolder(out[2])
    assert "camera" not in plain.meta["sensors"] and "camera" not in plain.meta["scene"]["sensors"]
    for name in ("0000_depth.png", "0000_depth_gt.png", "0000_mask.png", "0000_coord.png", "groundtruth.txt"):
        assert d435_files[name] == none_files[name]  # the camera draws from its own streams

    described = noisy.meta["sensors"]["camera"]
    resolved = dataclasses.replace(CAMERA_PRESETS["d435"], read_noise_e=3.0, jpeg=True, jpeg_quality=80, **PHOTOMETRIC_ONLY)
    assert described["model"] == "d435" and described["source"]
    assert described["params"] == json.loads(json.dumps(dataclasses.asdict(resolved)))
    assert noisy.meta["scene"]["sensors"]["camera"] == {"model": "d435", "read_noise_e": 3.0, "jpeg": True,
                                                        "jpeg_quality": 80, **PHOTOMETRIC_ONLY,
                                                        "distortion_coeffs": []}  # JSON's list
    again = scene_config_from_dict(json.loads((out[2] / "sequence.json").read_text())["scene"],
                                   source=base.source, base_dir=base.base_dir)
    assert again == d435

    model = CameraModel("d435", resolved)
    for i in range(len(plain)):
        clean, recorded = plain.frame(i), noisy.frame(i)
        assert not np.array_equal(recorded.color_rgb, clean.color_rgb)
        # each image is the model applied to the rendered one, the right with its own draw
        assert np.array_equal(recorded.color_rgb, model.apply(clean.color_rgb, sensor_rng(base.seed, "camera", i)))
        assert np.array_equal(recorded.right_rgb,
                              model.apply(clean.right_rgb, sensor_rng(base.seed, "camera_right", i)))


@pytest.mark.parametrize("name", CAMERA_MODEL_NAMES)
def test_every_camera_preset_generates_from_the_command_line(tmp_path, name):
    scene = tmp_path / "scene.toml"
    scene.write_text(SCENE_TOML)
    out = tmp_path / "seq"
    assert mvrope_main(["generate", "--out", str(out), "--scene", str(scene), "--frames", "1", "--camera", name,
                        "--no-progress"]) == 0
    sequence = SequenceFolder(out)
    frame = sequence.frame(0)
    assert frame.color_rgb.shape == (120, 160, 3) and frame.right_rgb.shape == (120, 160, 3)
    if name == "ideal":
        assert "camera" not in sequence.meta["sensors"]
    else:
        assert sequence.meta["sensors"]["camera"]["params"] == json.loads(json.dumps(dataclasses.asdict(CAMERA_PRESETS[name])))
