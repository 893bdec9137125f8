"""``mvrope view`` and ``mvrope run --view-save`` (issue 18): rerun recordings of a sequence and of a
run, read back with rerun's own loader, hold the documented entities with the ground truth's values."""

import json

import numpy as np
import pytest

from mvrope.cli import main as mvrope_main
from mvrope.io.sequence_folder import SequenceFolder
from rrd_reading import assert_every_view_shows_logged_data, read_rrd
from tiny_scene import tiny_scene_toml

SCENE_TOML = tiny_scene_toml(21, 6, extra='[sensors]\ndepth = "structure"\nimu = "euroc"\n')
SEQUENCE_ENTITIES = {"/world", "/world/camera", "/world/camera/image", "/world/camera/image/rgb",
                     "/world/camera/image/depth", "/world/camera/image/mask", "/world/camera/image/nocs",
                     "/world/points", "/world/gt/trajectory", *(f"/imu/{s}/{a}" for s in ("gyro", "accel") for a in "xyz")}
"""The entities the README lists for a sequence (besides one /world/gt/objects/<id> per instance)."""
FLOAT32_TOL = 1e-6
"""rerun stores transforms and boxes as float32: values within its rounding of metre-sized numbers."""


@pytest.fixture(scope="module")
def sequence(tmp_path_factory):
    root = tmp_path_factory.mktemp("view")
    (root / "scene.toml").write_text(SCENE_TOML)
    assert mvrope_main(["generate", "--out", str(root / "seq"), "--scene", str(root / "scene.toml"),
                        "--no-progress"]) == 0
    return root / "seq"


def test_a_saved_sequence_recording_holds_its_frames_ground_truth_and_imu(sequence, tmp_path, capsys):
    rrd = tmp_path / "seq.rrd"
    assert mvrope_main(["view", str(sequence), "--save", str(rrd), "--no-progress"]) == 0
    assert "6 frames" in capsys.readouterr().out
    assert not list(tmp_path.glob(".*partial"))
    entities = read_rrd(rrd)
    seq = SequenceFolder(sequence)
    assert SEQUENCE_ENTITIES <= set(entities)
    assert {f"/world/gt/objects/{o['inst_id']}" for o in seq.objects} <= set(entities)
    # the camera pose of every frame, on the frame timeline
    camera = entities["/world/camera"]
    assert camera["frame"] == list(range(len(seq)))
    translations = np.array([t[0] for t in camera["Transform3D:translation"]])
    rotations = np.array([np.reshape(m[0], (3, 3)).T for m in camera["Transform3D:mat3x3"]])  # column-major
    assert np.allclose(translations, seq.T_world_cam[:, :3, 3], atol=FLOAT32_TOL)
    assert np.allclose(rotations, seq.T_world_cam[:, :3, :3], atol=FLOAT32_TOL)
    # each object's box: its metric extents about its pose
    for o in seq.objects:
        box = entities[f"/world/gt/objects/{o['inst_id']}"]
        assert np.allclose(np.array(box["Boxes3D:half_sizes"][0][0]) * 2, o["scale"], atol=FLOAT32_TOL)
        assert np.allclose(box["Boxes3D:centers"][0][0], np.array(o["T_world_obj"])[:3, 3], atol=FLOAT32_TOL)
    # depth points lie where the frame's depth puts them: frame 0's cloud is the back-projection
    points = np.array(entities["/world/points"]["Points3D:positions"][0])
    frame = seq.frame(0)
    assert len(points) == np.count_nonzero(frame.depth_m[::4, ::4] > 0)
    assert np.all(np.abs(points[:, 2]) < 2.0)  # the table scene, seen from under 1 m
    # the IMU readings, every 4th, on the time timeline
    gyro_x = entities["/imu/gyro/x"]
    readings = np.loadtxt(sequence / "imu.csv", delimiter=",", comments="#")
    assert len(gyro_x["time"]) == len(range(0, len(readings), 4))
    assert np.allclose([v[0] for v in gyro_x["Scalars:scalars"]], readings[::4, 1], atol=1e-9)
    assert_every_view_shows_logged_data(rrd, entities, {"3D", "2D", "TimeSeries"})


def test_a_saved_run_recording_holds_the_estimate_beside_the_ground_truth(sequence, tmp_path, capsys):
    out = tmp_path / "out"
    live = tmp_path / "live.rrd"
    assert mvrope_main(["run", str(sequence), "--out", str(out), "--oracle", "poses", "--oracle", "nocs",
                        "--keyframe-every", "2", "--view-save", str(live), "--no-progress"]) == 0
    capsys.readouterr()
    rrd = tmp_path / "run.rrd"
    assert mvrope_main(["view", str(out), "--save", str(rrd), "--no-progress"]) == 0
    assert "3 frames of" in capsys.readouterr().out  # keyframes 0, 2, 4 of the sequence metrics.json names
    objects = json.loads((out / "objects.json").read_text())
    seq = SequenceFolder(sequence)
    for path in (rrd, live):
        entities = read_rrd(path)
        assert {"/world/estimate/trajectory", "/world/estimate/camera", "/world/gt/trajectory"} <= set(entities)
        assert {f"/world/estimate/objects/{o['id']}" for o in objects} <= set(entities)
        # with ground-truth poses the estimated keyframes are the ground truth's frames 0, 2, 4
        est = np.array(entities["/world/estimate/trajectory"]["LineStrips3D:strips"][0][0])
        assert np.allclose(est, seq.T_world_cam[[0, 2, 4], :3, 3], atol=FLOAT32_TOL)
        # per-object errors over time: the ground-truth NOCS oracle poses each object exactly
        errors = [e for e in entities if e.startswith("/errors/translation_cm/")]
        assert len(errors) == len(seq.objects)
        for e in errors:
            assert max(v[0] for v in entities[e]["Scalars:scalars"]) < 0.5  # < 5 mm
        assert_every_view_shows_logged_data(path, entities, {"3D", "2D", "TimeSeries"})
    live_entities = read_rrd(live)
    assert {"/slam/camera", "/slam/camera/image/rgb", "/slam/map/0", "/slam/map/2"} <= set(live_entities)


def test_view_errors_are_one_line_and_leave_no_file(sequence, tmp_path, capsys):
    for args, named in ((["view", str(tmp_path / "nothing"), "--save", str(tmp_path / "x.rrd")], "not found"),
                        (["view", str(sequence), "--save", str(tmp_path / "x.txt")], "expected a .rrd"),
                        (["view", str(sequence), "--save", str(tmp_path / "no" / "x.rrd")], "does not exist"),
                        (["view", str(sequence), "--save", str(tmp_path / "x.rrd"), "--every", "0"], "--every")):
        code = mvrope_main([*args, "--no-progress"])
        err = capsys.readouterr().err.strip()
        assert code == 2 and named in err and len(err.splitlines()) == 1, err
    assert not any(tmp_path.iterdir())
