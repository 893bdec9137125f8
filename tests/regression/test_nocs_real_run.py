"""`mvrope run` on a NOCS REAL275 scene folder: a generated sequence at REAL275's intrinsics written
in the release's layout (``Real/test/scene_1/NNNN_color.png, _depth.png`` in millimetres,
``_mask.png, _coord.png, _meta.txt`` with "inst_id class_id model_name" lines), its ground truth as
the release's ``gts/real_test/results_real_test_scene_1_NNNN.pkl`` (``gt_RTs`` only) and the box
sizes as ``obj_models/real_test/<model>.txt`` (extents in metres). REAL275 has no camera poses, so
the run is scored per keyframe in the camera frame, as the NOCS evaluation does: the whole
pipeline (SLAM with depth, the shipped NOCS predictor, registration, pose graph) on the scene's own
masks, then every true instance in every keyframe must have a prediction of its class nearby."""

import json
import pickle
import shutil
import tomllib

import numpy as np
import pytest

from mvrope.cli import main as mvrope_main
from mvrope.io.nocs_results import load_results
from mvrope.io.readers import read_sequence
from mvrope.io.readers.nocs_dataset import REAL_INTRINSICS
from mvrope.types import BACKGROUND_ID, CATEGORIES
from sim.config import PRESET_DIR, scene_config_from_dict
from sim.generator import generate_sequence

FRAMES = 30
CENTRE_ERROR_M = 0.10
"""Every true instance of every keyframe has a prediction of its class within 10 cm of its centre,
in that keyframe's camera frame: a missed, swapped or misplaced object fails. The bound is the
recording tests' (tests/regression/test_recording_runs.py). Measured (seed 5, 16 keyframes, the
shipped predictor): worst bottle 4.6 mm, bowl 1.9 mm, can 6.2 mm, camera 87 mm, the predictor's
weakest class; a predictor that misreads the camera by more than its box half-size fails."""
EXTENTS_TOL = 1e-9
"""The reader normalises the release's metric extents to unit diagonal, as the generator's
nocs_scale is: the same numbers, up to float rounding."""


def write_real275_scene(sequence_dir, root):
    """The generated sequence in the release's layout under ``root``; returns (scene, gts, models)."""
    scene, gts, models = root / "Real" / "test" / "scene_1", root / "gts" / "real_test", root / "obj_models" / "real_test"
    for folder in (scene, gts, models):
        folder.mkdir(parents=True)
    seq = read_sequence(sequence_dir)
    for k in range(len(seq)):
        stem = f"{k:04d}"
        for part in ("color.png", "depth.png", "mask.png", "coord.png", "meta.txt"):
            shutil.copy(sequence_dir / f"{stem}_{part}", scene / f"{stem}_{part}")
        frame = seq.frame(k)
        present = set(np.unique(frame.mask).tolist()) - {BACKGROUND_ID}
        instances = sorted((i for i in frame.instances if i.class_id > 0 and i.inst_id in present),
                           key=lambda i: i.inst_id)
        gt = {"image_path": f"data/real/test/scene_1/{stem}",
              "gt_RTs": np.stack([i.T_cam_obj_sim3 for i in instances]) if instances else np.zeros((0, 4, 4))}
        (gts / f"results_real_test_scene_1_{stem}.pkl").write_bytes(pickle.dumps(gt, protocol=2))
    objects = json.loads((sequence_dir / "objects.json").read_text())
    for obj in objects:
        np.savetxt(models / f"{obj['model_name']}.txt", np.array(obj["scale"])[None])
    return scene, gts, models, objects


@pytest.fixture(scope="module")
def real_scene(tmp_path_factory):
    root = tmp_path_factory.mktemp("real275")
    d = tomllib.loads((PRESET_DIR / "small.toml").read_text())
    fx, fy, cx, cy = REAL_INTRINSICS
    d.update(frames=FRAMES, seed=5)
    d["camera"].update(sweep_deg=1.0 * FRAMES, fx=fx, fy=fy, cx=cx, cy=cy, width=640, height=480)
    d["sensors"] = {"depth": "structure"}
    generate_sequence(scene_config_from_dict(d), root / "generated")
    return root, *write_real275_scene(root / "generated", root / "data")


def test_the_real275_folder_reads_back_as_the_generator_meant(real_scene):
    root, scene, gts, models, objects = real_scene
    seq = read_sequence(scene, gt_dir=gts, models_dir=models)
    generated = read_sequence(root / "generated")
    assert seq.meta["variant"] == "real" and len(seq) == FRAMES
    assert (seq.intrinsics.fx, seq.intrinsics.fy, seq.intrinsics.cx, seq.intrinsics.cy) == REAL_INTRINSICS
    nocs_scale = {o["model_name"]: np.array(o["nocs_scale"]) for o in objects}
    for k in (0, FRAMES - 1):
        frame, truth = seq.frame(k), generated.frame(k)
        assert np.array_equal(frame.color_rgb, truth.color_rgb) and np.array_equal(frame.depth_m, truth.depth_m)
        by_id = {i.inst_id: i for i in truth.instances}
        assert frame.instances, "the scene's objects are in view"
        for inst in frame.instances:
            assert inst.class_id == by_id[inst.inst_id].class_id
            assert np.array_equal(inst.T_cam_obj_sim3, by_id[inst.inst_id].T_cam_obj_sim3)
            assert np.allclose(inst.nocs_extents, nocs_scale[inst.model_name], rtol=0, atol=EXTENTS_TOL)


def test_a_real275_scene_runs_the_whole_pipeline_and_finds_every_object(real_scene, tmp_path, capsys):
    root, scene, gts, models, _ = real_scene
    out = tmp_path / "out"
    capsys.readouterr()
    assert mvrope_main(["run", str(scene), "--out", str(out), "--nocs-gt", str(gts), "--nocs-models", str(models),
                        "--no-progress"]) == 0
    assert "keyframes" in capsys.readouterr().out
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["config"]["oracle_poses"] is False and metrics["config"]["oracle_nocs"] is False
    assert metrics["config"]["masks_used"] == "gt"  # the scene's own masks, as REAL275 gives them
    assert "trajectory" not in metrics  # REAL275 has no camera poses to score against
    assert metrics["slam"]["frames_not_integrated"] == []
    results = [load_results(p) for p in sorted((out / "results").glob("*.pkl"))]
    assert len(results) == metrics["n_keyframes"] >= 2
    worst = {}
    for r in results:
        assert r.gt_class_ids.size > 0
        for class_id, gt_RT in zip(r.gt_class_ids, r.gt_RTs):
            same = [np.linalg.norm(RT[:3, 3] - gt_RT[:3, 3]) for c, RT in zip(r.pred_class_ids, r.pred_RTs)
                    if c == class_id]
            name = CATEGORIES[int(class_id) - 1]
            worst[name] = max(worst.get(name, 0.0), min(same, default=np.inf))
    print("worst centre error per class over the keyframes (m):", worst)
    assert all(d < CENTRE_ERROR_M for d in worst.values()), worst
    present = sorted(worst)
    assert sorted(metrics["nocs_map"]["present_classes"]) == present
    capsys.readouterr()
    assert mvrope_main(["eval-pose", str(out / "results"), "--json", str(tmp_path / "eval.json")]) == 0
    assert json.loads((tmp_path / "eval.json").read_text())["mean"] == metrics["nocs_map"]["mean"]


def test_nocs_options_on_another_kind_of_recording_are_one_line(real_scene, tmp_path, capsys):
    root = real_scene[0]
    capsys.readouterr()
    assert mvrope_main(["run", str(root / "generated"), "--out", str(tmp_path / "out"), "--nocs-gt",
                        str(real_scene[2]), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--nocs-gt and --nocs-models apply to NOCS" in err[0]
    assert not (tmp_path / "out").exists()
