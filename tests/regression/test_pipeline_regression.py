"""The pipeline's regression suite on one short generated sequence with a fixed seed: what each
block must deliver, with thresholds set from measured results (values in each constant's note).

Two runs of the same sequence (small preset, 320x240, 40 frames along a 16 deg orbit,
structured-light depth, seed 3):
- the SLAM run: the dense SLAM with the depth scale factor, ground-truth masks and NOCS maps
  registered on the SLAM's depth (the geometry of the whole chain, free of predictor error);
- the exact run: ground-truth poses, noiseless depth and NOCS maps (the object stage alone, whose
  answer must then be the truth to round-off).

benchmarks/fault_table.py runs this module once per fault of tests/fault_injection.py and shows
that each fault fails at least one test here.
"""

import tomllib

import numpy as np
import pytest

from mvrope.eval.run_evaluation import evaluate_run
from mvrope.eval.trajectory_metrics import trajectory_metrics
from mvrope.io.readers import read_sequence
from mvrope.pipeline import RunConfig, run, run_nocs_results
from mvrope.types import SYMMETRIC_CATEGORIES
from sim.config import PRESET_DIR, scene_config_from_dict
from sim.generator import generate_sequence

FRAMES = 40
SEED = 3

SLAM_ATE_M = 1e-3
"""ATE RMSE after SE(3) alignment; measured 0.088 mm over 5 keyframes (issue 6's target is 1 cm;
this short arc is easy, so the suite holds it to 1 mm)."""
SLAM_SCALE_REL = 3e-3
"""Sim(3) scale of the estimate onto the truth; measured +0.12 %, so a 1 % scale error fails."""
EXACT_ROT_DEG = 0.05
EXACT_M = 1e-4
EXACT_SCALE_REL = 1e-3
"""Exact inputs: measured worst 0.012 deg, 0.013 mm, 0.015 % (the 8-bit coord PNGs' dithered
rounding); a one-pixel principal-point shift moves objects 0.65 m away by ~2 mm."""
SLAM_OBJECT_ROT_DEG = 0.3
SLAM_OBJECT_M = 5e-4
SLAM_OBJECT_SCALE_REL = 3e-3
"""Ground-truth NOCS on the SLAM's depth, objects in the truth's frame by the keyframe poses'
rigid alignment: measured worst 0.042 deg, 0.033 mm, 0.025 %."""


@pytest.fixture(scope="module")
def sequence(tmp_path_factory):
    out = tmp_path_factory.mktemp("regression") / "seq"
    d = tomllib.loads((PRESET_DIR / "small.toml").read_text())
    d.update(frames=FRAMES, seed=SEED)
    d["camera"].update(width=320, height=240, sweep_deg=0.4 * FRAMES)
    d["sensors"] = {"depth": "structure"}
    generate_sequence(scene_config_from_dict(d), out)
    return read_sequence(out)


@pytest.fixture(scope="module")
def slam_run(sequence):
    result = run(sequence, RunConfig(scale="depth", oracle_nocs=True, seed=SEED))
    return result, evaluate_run(result, run_nocs_results(result))


@pytest.fixture(scope="module")
def exact_run(sequence):
    config = RunConfig(oracle_poses=True, oracle_depth=True, oracle_nocs=True, keyframe_every=4, seed=SEED)
    result = run(sequence, config)
    return result, evaluate_run(result, run_nocs_results(result))


def object_errors(evaluation):
    rows = evaluation.metrics["objects"]
    return (np.array([r.get("rotation_error_deg", np.inf) for r in rows]),
            np.array([r.get("translation_error_m", np.inf) for r in rows]),
            np.array([abs(r.get("scale_error_rel", np.inf)) for r in rows]))


def test_the_slam_trajectory_is_metric(slam_run):
    result, _ = slam_run
    se3 = trajectory_metrics(result.T_world_cam_gt, result.T_world_cam, "se3")
    sim3 = trajectory_metrics(result.T_world_cam_gt, result.T_world_cam, "sim3")
    print(f"SLAM: {len(result.frame_indices)} keyframes, ATE {1000 * se3.ate_rmse_m:.3f} mm, "
          f"scale error {100 * (sim3.scale - 1):+.3f} %")
    assert se3.ate_rmse_m < SLAM_ATE_M
    assert abs(sim3.scale - 1) < SLAM_SCALE_REL


def test_every_object_is_found_once_with_exact_inputs(exact_run):
    result, evaluation = exact_run
    summary = evaluation.metrics["objects_summary"]
    assert summary["n_matched"] == summary["n_gt"] == len(result.objects)
    assert evaluation.metrics["observations"]["failures"] == {}


def test_exact_inputs_give_the_true_poses_and_sizes(exact_run):
    _, evaluation = exact_run
    rot, trans, scale = object_errors(evaluation)
    print(f"exact inputs: worst {rot.max():.4f} deg, {1000 * trans.max():.4f} mm, {100 * scale.max():.4f} %")
    assert rot.max() < EXACT_ROT_DEG and trans.max() < EXACT_M and scale.max() < EXACT_SCALE_REL
    assert evaluation.metrics["nocs_map"]["mean_present_classes"]["5deg2cm"] == 100.0


def test_every_view_of_an_object_is_fused_and_kept_with_exact_inputs(exact_run):
    result, _ = exact_run
    for obj in result.objects:
        posed = [o for o in result.observations if o.track_id == obj.object_id and o.has_pose]
        assert obj.n_views == obj.n_inlier_views == len(posed) > 0, obj.category


def test_fused_symmetry_flags_follow_the_category_and_the_handle(exact_run):
    result, evaluation = exact_run
    handle_seen = {}
    for instances in result.ground_truth:
        for inst in instances:
            handle_seen[inst.inst_id] = handle_seen.get(inst.inst_id, False) or bool(inst.handle_visible)
    by_object = {r["object_id"]: r["gt_inst_id"] for r in evaluation.metrics["objects"]}
    for obj in result.objects:
        expected = obj.category in SYMMETRIC_CATEGORIES or (obj.category == "mug" and not handle_seen[by_object[obj.object_id]])
        assert obj.y_symmetric == expected, obj.category


def test_objects_registered_on_the_slam_depth_are_metric(slam_run):
    _, evaluation = slam_run
    rot, trans, scale = object_errors(evaluation)
    print(f"on SLAM depth: worst {rot.max():.3f} deg, {1000 * trans.max():.3f} mm, {100 * scale.max():.3f} %")
    assert rot.max() < SLAM_OBJECT_ROT_DEG and trans.max() < SLAM_OBJECT_M and scale.max() < SLAM_OBJECT_SCALE_REL
