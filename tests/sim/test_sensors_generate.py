"""Sensors end to end: ``mvrope generate`` with each depth preset, stereo pairs, determinism with
noise, and ``mvrope ablate`` sweeps that share scene, trajectory and random numbers."""

import dataclasses
import hashlib
import json
import re

import cv2
import numpy as np
import pytest

from mvrope.cli import main as mvrope_main
from mvrope.errors import ConfigError
from mvrope.geometry.camera import backproject_depth_map
from mvrope.io.sequence_folder import SequenceFolder
from sim.config import load_scene_config, scene_config_from_dict
from sim.generator import generate_sequence
from sim.sensors import DEPTH_MODELS, ImuParams
from sim.sensors.config import DepthParamsTable, ImuParamsTable
from tiny_scene import tiny_scene_toml

PHOTOMETRIC_TOL_DN = 2.0
"""Right image warped onto the left with the left's exact depth and T_left_right: median absolute
difference (8-bit) at the level of view-dependent shading and interpolation (measured 0.4 DN)."""
RANGE_FLIP_M = 0.05
"""Readings whose noise (or flying-pixel mix) carries them across a range limit are the only
validity difference between two noise scales: all within 5 cm of the 0.5 m or 3.86 m limit
(measured: 0.6 % of the pixels, at most 3.3 cm away)."""

SCENE_TOML = tiny_scene_toml(21, 3)


@pytest.fixture(scope="module")
def scene_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("sensor_scene") / "scene.toml"
    path.write_text(SCENE_TOML)
    return path


def digest(path):
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(path.iterdir()) if p.is_file()}


def generate(scene_file, out, *flags):
    code = mvrope_main(["generate", "--out", str(out), "--scene", str(scene_file), "--no-progress", *flags])
    assert code == 0
    return SequenceFolder(out)


@pytest.mark.parametrize("model", ["structure", "kinect"])
def test_active_depth_sensors_read_only_real_surfaces_in_range_and_record_their_parameters(
        tmp_path, scene_file, model):
    sequence = generate(scene_file, tmp_path / "seq", "--depth-sensor", model)
    described = sequence.meta["sensors"]["depth"]
    params = DEPTH_MODELS[model][1]()
    assert described["model"] == model and described["source"]
    assert described["params"]["noise_scale"] == 1.0 and described["params"]["max_range_m"] == params.max_range_m
    for i in range(len(sequence)):
        frame = sequence.frame(i)
        depth, gt = frame.depth_m, frame.depth_gt_m
        assert np.all(depth[gt == 0] == 0)
        valid = depth > 0
        assert 0.3 < valid.mean() < (gt > 0).mean()  # some pixels lost, most kept
        assert depth[valid].min() >= params.min_range_m - 0.0005 and depth[valid].max() <= params.max_range_m + 0.0005
        assert np.median(np.abs(depth - gt)[valid]) < 0.005  # noise of millimetres at tabletop range


def test_stereo_flag_writes_right_images_of_a_camera_at_the_baseline(tmp_path, scene_file):
    sequence = generate(scene_file, tmp_path / "seq", "--stereo")
    T_left_right = np.asarray(sequence.meta["T_left_right"])
    assert np.allclose(T_left_right, [[1, 0, 0, 0.12], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
    assert sequence.meta["sensors"]["stereo"]["baseline_m"] == 0.12
    assert sequence.meta["sensors"]["depth"]["model"] == "ideal"
    K = sequence.intrinsics.K
    frame = sequence.frame(1)
    assert frame.right_rgb is not None and not np.array_equal(frame.right_rgb, frame.color_rgb)
    # Every left pixel, moved into the right camera with T_left_right^-1, must look the same there.
    points_left = backproject_depth_map(K, frame.depth_gt_m).reshape(-1, 3)
    points_right = points_left - T_left_right[:3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = (points_right @ K.T)[:, :2] / points_right[:, 2:3]
    uv = np.nan_to_num(uv, nan=-1.0).astype(np.float32).reshape(*frame.depth_gt_m.shape, 2)
    left = cv2.cvtColor(frame.color_rgb, cv2.COLOR_RGB2GRAY).astype(np.float32)
    right = cv2.cvtColor(frame.right_rgb, cv2.COLOR_RGB2GRAY).astype(np.float32)
    warped = cv2.remap(right, uv[..., 0], uv[..., 1], cv2.INTER_LINEAR, borderValue=-1000)
    seen = (frame.depth_gt_m > 0) & (warped > -1)
    err = np.abs(warped - left)[seen]
    print(f"right image warped to the left: median |diff| {np.median(err):.2f} DN over {seen.sum()} px")
    assert seen.mean() > 0.5 and np.median(err) < PHOTOMETRIC_TOL_DN
    shifted = cv2.remap(right, uv[..., 0] - 1.0, uv[..., 1], cv2.INTER_LINEAR, borderValue=-1000)
    shifted_err = np.median(np.abs(shifted - left)[seen])
    print(f"  one pixel off: {shifted_err:.2f} DN")
    assert shifted_err > 2 * np.median(err)  # a pixel off is clearly worse


def test_zed_depth_comes_with_its_stereo_pair(tmp_path, scene_file):
    sequence = generate(scene_file, tmp_path / "seq", "--depth-sensor", "zed")
    assert "T_left_right" in sequence.meta and sequence.frame(0).right_rgb is not None
    frame = sequence.frame(2)
    valid = frame.depth_m > 0
    assert valid.mean() > 0.4
    assert np.median(np.abs(frame.depth_m - frame.depth_gt_m)[valid & (frame.depth_gt_m > 0)]) < 0.03


def test_same_seed_same_bytes_with_every_sensor_and_noise(tmp_path, scene_file):
    flags = ["--depth-sensor", "kinect", "--imu", "euroc", "--stereo", "--frames", "2"]
    a = digest(generate(scene_file, tmp_path / "a", *flags).path)
    b = digest(generate(scene_file, tmp_path / "b", *flags).path)
    c = digest(generate(scene_file, tmp_path / "c", *flags, "--seed", "22").path)
    assert a == b
    assert {"imu.csv", "imu_gt.csv", "0000_right.png"} <= set(a)
    assert a["0000_depth.png"] != c["0000_depth.png"] and a["imu.csv"] != c["imu.csv"]


def test_ideal_sensors_leave_depth_equal_to_ground_truth(tmp_path, scene_file):
    sequence = generate(scene_file, tmp_path / "seq", "--frames", "1")
    files = digest(sequence.path)
    assert files["0000_depth.png"] == files["0000_depth_gt.png"]
    assert sequence.meta["sensors"]["depth"] == {"model": "ideal", "params": {}, "source": DEPTH_MODELS["ideal"][0].source}
    assert "T_cam_imu" not in sequence.meta and "T_left_right" not in sequence.meta


KINECT_NOISE_ONLY = "[sensors]\ndepth = 'kinect'\n[sensors.depth_params]\nflying_pixel_prob = 0.0\nmultipath_gain = 0.0\n"
"""Kinect without flying pixels and multipath: its depth error is its noise alone."""


def test_ablation_sweeps_one_parameter_over_the_same_scene_trajectory_and_random_numbers(tmp_path):
    scene = tmp_path / "scene.toml"
    scene.write_text(SCENE_TOML + KINECT_NOISE_ONLY)
    out = tmp_path / "sweep"
    assert mvrope_main(["ablate", "--out", str(out), "--scene", str(scene), "--frames", "2",
                        "--param", "depth.noise_scale", "--values", "0.5,2", "--no-progress"]) == 0
    manifest = json.loads((out / "ablation.json").read_text())
    assert manifest["param"] == "depth.noise_scale" and manifest["values"] == [0.5, 2]
    low, high = (SequenceFolder(out / name) for name in manifest["sequences"])
    assert low.meta["sensors"]["depth"]["params"]["noise_scale"] == 0.5
    assert high.meta["sensors"]["depth"]["params"]["noise_scale"] == 2.0
    d_low, d_high = digest(low.path), digest(high.path)
    for name in ("0000_color.png", "0000_mask.png", "0000_depth_gt.png", "groundtruth.txt", "objects.json"):
        assert d_low[name] == d_high[name]  # same scene and trajectory
    f_low, f_high = low.frame(0), high.frame(0)
    both = (f_low.depth_m > 0) & (f_high.depth_m > 0)
    # the dropout mask ignores the noise scale, save readings that noise pushes across a range limit
    flipped = (f_low.depth_m > 0) != (f_high.depth_m > 0)
    limits = DEPTH_MODELS["kinect"][1]()
    gt_flipped = f_low.depth_gt_m[flipped]
    assert np.all((np.abs(gt_flipped - limits.min_range_m) < RANGE_FLIP_M)
                  | (np.abs(gt_flipped - limits.max_range_m) < RANGE_FLIP_M))
    e_low = (f_low.depth_m - f_low.depth_gt_m)[both]
    e_high = (f_high.depth_m - f_high.depth_gt_m)[both]
    ratio = np.std(e_high) / np.std(e_low)
    print(f"depth error std, noise scale 2 / 0.5: {ratio:.2f}")
    assert ratio > 3.5  # 4x the noise through the same random numbers, plus mm rounding in both
    # an ablation member is the sequence `generate` makes with that value in the scene file
    single_scene = tmp_path / "single.toml"
    single_scene.write_text(SCENE_TOML + KINECT_NOISE_ONLY + "noise_scale = 2.0\n")
    single = generate(single_scene, tmp_path / "single", "--frames", "2")
    assert digest(single.path) == d_high


def test_ablation_of_the_imu_noise_keeps_the_exact_readings(tmp_path, scene_file):
    out = tmp_path / "sweep"
    assert mvrope_main(["ablate", "--out", str(out), "--scene", str(scene_file), "--frames", "2", "--imu", "euroc",
                        "--param", "imu.accel_noise_density", "--values", "0.001,0.01", "--no-progress"]) == 0
    names = json.loads((out / "ablation.json").read_text())["sequences"]
    a, b = (digest(out / n) for n in names)
    assert a["imu_gt.csv"] == b["imu_gt.csv"] and a["imu.csv"] != b["imu.csv"]


def test_ablation_of_the_camera_read_noise_changes_only_the_colour_images(tmp_path, scene_file):
    out = tmp_path / "sweep"
    assert mvrope_main(["ablate", "--out", str(out), "--scene", str(scene_file), "--frames", "2", "--camera", "d435",
                        "--param", "camera.read_noise_e", "--values", "0,20", "--no-progress"]) == 0
    names = json.loads((out / "ablation.json").read_text())["sequences"]
    quiet, noisy = (SequenceFolder(out / n) for n in names)
    assert [s.meta["sensors"]["camera"]["params"]["read_noise_e"] for s in (quiet, noisy)] == [0, 20]
    a, b = digest(quiet.path), digest(noisy.path)
    assert a["0000_color.png"] != b["0000_color.png"]
    for name in ("0000_depth.png", "0000_mask.png", "groundtruth.txt", "objects.json"):
        assert a[name] == b[name]
    # 20 e- of read noise on a ~4,300/4 e- white level: the dark end of the image gets visibly noisier
    dark = quiet.frame(0).color_rgb.astype(float) < 60
    diff = quiet.frame(0).color_rgb.astype(float) - noisy.frame(0).color_rgb.astype(float)
    assert np.std(diff[dark]) > 2.0


@pytest.mark.parametrize("args, named", [
    (["--param", "depth.noise_scale", "--values", "1,-2", "--depth-sensor", "structure"], "noise_scale"),
    (["--param", "camera.read_noise_e", "--values", "1,-2", "--camera", "d435"], "read_noise_e"),
    (["--param", "depth.noise_scale", "--values", "1"], "'ideal' depth model"),
    (["--param", "depth.colour", "--values", "1"], "depth.colour"),
    (["--param", "imu.rate_hz", "--values", "100,20", "--imu", "euroc"], "below the camera's 30 fps"),
    (["--param", "depth.dropout_prob", "--values", "0.5,1.5", "--depth-sensor", "kinect"], "dropout_prob"),
    (["--param", "depth.noise_scale", "--values", "1,1", "--depth-sensor", "kinect"], "repeated"),
])
def test_bad_ablations_are_one_line_errors_exit_2_and_write_nothing(tmp_path, capsys, scene_file, args, named):
    out = tmp_path / "sweep"
    code = mvrope_main(["ablate", "--out", str(out), "--scene", str(scene_file), "--frames", "2", "--no-progress",
                        *args])
    err = capsys.readouterr().err.strip()
    assert code == 2 and named in err and len(err.splitlines()) == 1, err
    assert not out.exists() and not any(p.name.startswith(".sweep") for p in tmp_path.iterdir())


@pytest.mark.parametrize("toml, named", [
    ("[sensors]\ndepth = 'lidar'", "lidar"),
    ("[sensors]\ndepth = 'kinect'\n[sensors.depth_params]\nsigma_ref_m = -0.001", "sigma_ref_m"),
    ("[sensors]\ndepth = 'structure'\n[sensors.depth_params]\nflying_pixel_prob = 0.1", "flying_pixel_prob"),
    ("[sensors]\nstereo_baseline_m = -0.1", "stereo_baseline_m"),
    ("[sensors]\nlaser = true", "sensors.laser"),
])
def test_bad_sensor_sections_are_one_line_errors_exit_2(tmp_path, capsys, toml, named):
    scene = tmp_path / "scene.toml"
    scene.write_text("frames = 2\n" + toml)
    code = mvrope_main(["generate", "--out", str(tmp_path / "seq"), "--scene", str(scene), "--no-progress"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and named in err and str(scene) in err and len(err.splitlines()) == 1, err
    assert not (tmp_path / "seq").exists()


def test_sensor_config_round_trips_through_sequence_json(tmp_path, scene_file):
    scene = tmp_path / "scene.toml"
    scene.write_text(SCENE_TOML + "[sensors]\ndepth = 'structure'\nimu = 'tumvi'\n"
                     "[sensors.depth_params]\nnoise_scale = 1.5\nedge_invalid_px = 3\n")
    config = load_scene_config(scene)
    sequence = SequenceFolder(generate_sequence(config.replace(frames=1), tmp_path / "seq").out_dir)
    again = scene_config_from_dict(sequence.meta["scene"], source=config.source, base_dir=config.base_dir)
    assert again == config.replace(frames=1)
    assert sequence.meta["scene"]["sensors"]["depth_params"] == {"noise_scale": 1.5, "edge_invalid_px": 3}


def test_override_tables_list_exactly_the_parameters_of_the_models():
    model_fields = {f.name for _, params in DEPTH_MODELS.values() for f in dataclasses.fields(params)}
    assert {f.name for f in dataclasses.fields(DepthParamsTable)} == model_fields
    assert {f.name for f in dataclasses.fields(ImuParamsTable)} == {f.name for f in dataclasses.fields(ImuParams)}


def test_values_split_at_top_level_commas_into_numbers_words_and_lists():
    from sim.ablation import parse_values, variant_name
    assert parse_values("0.5, 2,true") == [0.5, 2, True]
    assert parse_values("[0.1,-0.2,0,0], [0,0,0,0]") == [[0.1, -0.2, 0, 0], [0, 0, 0, 0]]
    assert parse_values("none,radtan,'a,b'") == ["none", "radtan", "a,b"]
    assert variant_name("camera.distortion_coeffs", [0.1, -0.2, 0, 0]) == "camera.distortion_coeffs_0.1_-0.2_0_0"
    for bad, named in (("[0.1,0.2", "unbalanced"), ("1,,", "an empty value"), ("", "at least one"), ("0.1.2", "'0.1.2'"),
                       ("[1,2],[1,2]", "repeated")):
        with pytest.raises(ConfigError, match=re.escape(named)):
            parse_values(bad)


def test_ablation_of_the_lens_distortion_is_what_generate_writes_for_each_lens(tmp_path, scene_file):
    """A sweep over distortion_coeffs renders each lens once; every member is byte for byte the
    sequence `generate` writes with those coefficients in the scene file."""
    out = tmp_path / "sweep"
    lenses = ([0.0, 0.0, 0.0, 0.0], [-0.25, 0.08, 0.001, -0.0005])
    assert mvrope_main(["ablate", "--out", str(out), "--scene", str(scene_file), "--frames", "2", "--camera", "phone",
                        "--param", "camera.distortion_coeffs", "--values", ",".join(map(str, lenses)),
                        "--no-progress"]) == 0
    manifest = json.loads((out / "ablation.json").read_text())
    assert manifest["values"] == [list(v) for v in lenses]
    members = [SequenceFolder(out / n) for n in manifest["sequences"]]
    assert [m.meta["intrinsics"].get("distortion_coeffs") for m in members] == [list(v) for v in lenses]
    straight, barrel = (digest(m.path) for m in members)
    assert straight["groundtruth.txt"] == barrel["groundtruth.txt"]
    assert straight["objects.json"] == barrel["objects.json"]
    assert straight["0000_mask.png"] != barrel["0000_mask.png"]  # the lens moves every object in the image
    single_scene = tmp_path / "barrel.toml"
    single_scene.write_text(SCENE_TOML + "[sensors.camera]\nmodel = 'phone'\n"
                            f"distortion_coeffs = {lenses[1]}\n")
    single = generate(single_scene, tmp_path / "single", "--frames", "2")
    assert digest(single.path) == barrel
