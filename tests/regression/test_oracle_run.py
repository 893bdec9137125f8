"""The object stage on generated sequences, ground truth in place of SLAM and the NOCS predictor.

Registration accuracy with ideal depth, fusion under the structure sensor's depth noise, robustness to
outlier edges, bleeding masks and wrong NOCS pixels, degenerate masks, and `mvrope run`.
"""

import dataclasses
import json
import logging

import cv2
import numpy as np
import pytest
from scipy.ndimage import distance_transform_edt
from scipy.spatial.transform import Rotation

from mvrope.cli import main as mvrope_main
from mvrope.eval.nocs_pose_errors import rotation_translation_errors
from mvrope.io.nocs_results import load_results
from mvrope.io.sequence_folder import BACKGROUND_ID, SequenceFolder
from mvrope.io.tum import read_tum
from mvrope.errors import ConfigError
from mvrope.objects.association import AssociationConfig
from mvrope.objects.fusion import FusionConfig, ObjectFusion, observe_keyframe
from mvrope.objects.pose_graph import PoseGraphConfig, solve_pose_graph
from mvrope.objects.registration import REASON_DEGENERATE, REASON_NO_DEPTH, REASON_TOO_FEW_POINTS
from mvrope.pipeline import RunConfig, oracle_keyframes
from mvrope.types import CATEGORIES, CATEGORY_IDS, SYMMETRIC_CATEGORIES
from sim.config import scene_config_from_dict
from sim.generator import generate_sequence

REGISTRATION_ROT_DEG = 0.5
"""Issue 5: ideal depth and ground-truth NOCS give per-frame poses within 0.5 deg and 2 mm
(what remains is the millimetre depth PNG and the 8-bit NOCS image)."""
REGISTRATION_M = 2e-3
ROBUST_ROT_DEG = 2.0
"""Issue 5: 30 % gross outlier edges leave the fused pose within 2 deg and 1 cm."""
ROBUST_M = 0.01
CORRUPTED_ROT_DEG = 5.0
"""Issue 5: masks bleeding 10 px into the background and 20 % wrong NOCS pixels still give
5 deg / 2 cm (the NOCS 5deg2cm criterion)."""
CORRUPTED_M = 0.02
MASK_BLEED_PX = 10
WRONG_NOCS_FRACTION = 0.2
TRANSLATION_BIAS_FLOOR_M = 1e-4
"""Single-view and fused translations alike sit at a few 1e-5 m with the structure model (measured
4e-5 to 1.9e-4 m), a floor partly shared by all views (quantised disparity, millimetre depth PNGs,
the 8-bit NOCS map) that fusion cannot average away; so per object the fused translation must beat
the median view's or lie below this floor, and it must beat it on average over the objects."""
POSE_AP_PERCENT = 100.0
"""With every stage an oracle, each fused object is within 5 deg / 2 cm in every keyframe."""

SCENE = {
    "frames": 10,
    "objects": {"count": [4, 5]},
    # fx != fy, off-centre principal point, W != H: catches axis and half-pixel slips
    "camera": {"width": 320, "height": 240, "fx": 262.0, "fy": 258.0, "cx": 163.5, "cy": 117.25,
               "trajectory": "orbit", "radius_m": 0.6, "height_m": 0.4, "sweep_deg": 90.0},
}
SEEDS = (5, 11)
"""Seed 5: bottle, bowl, can, camera (three symmetric); seed 11: two laptops, a mug, a camera."""


@pytest.fixture(scope="module", params=SEEDS)
def sequence_path(request, tmp_path_factory):
    out = tmp_path_factory.mktemp(f"seq{request.param}") / "seq"
    generate_sequence(scene_config_from_dict(dict(SCENE, seed=request.param)), out)
    return out


@pytest.fixture(scope="module")
def structure_keyframes(request, tmp_path_factory, sequence_path):
    """The same scene seen by the `structure` depth sensor model (sim/sensors): oracle poses and
    NOCS, sensor depth (axial noise growing with z^2, disparity quantisation, no reading at
    grazing angles, depth edges and projector shadows)."""
    seed = int(__import__("json").loads((sequence_path / "sequence.json").read_text())["seed"])
    out = tmp_path_factory.mktemp(f"structure{seed}") / "seq"
    generate_sequence(scene_config_from_dict(dict(SCENE, seed=seed, sensors={"depth": "structure"})), out)
    seq = SequenceFolder(out).to_sequence()
    config = RunConfig(oracle_poses=True, oracle_depth=False, oracle_nocs=True, keyframe_every=1)
    return seq, list(oracle_keyframes(seq, config))


@pytest.fixture(scope="module")
def keyframes(sequence_path):
    """(sequence, [(keyframe, frame)]) with every frame a keyframe and every stage an oracle."""
    seq = SequenceFolder(sequence_path).to_sequence()
    config = RunConfig(oracle_poses=True, oracle_depth=True, oracle_nocs=True, keyframe_every=1)
    return seq, list(oracle_keyframes(seq, config))


def is_symmetric(class_id):
    return CATEGORIES[class_id - 1] in SYMMETRIC_CATEGORIES


def view_error(obs, frame, y_symmetric):
    """(deg, m) of a single-view pose against the frame's ground truth (mask value = inst_id)."""
    gt = {g.inst_id: g for g in frame.instances}[obs.source_id]
    deg, cm = rotation_translation_errors(obs.T_cam_obj_sim3[None], gt.T_cam_obj_sim3[None], np.array([y_symmetric]))
    return float(np.nan_to_num(deg[0])), float(cm[0]) / 100


def world_truth(keyframes):
    out = {}
    for _, frame in keyframes:
        for g in frame.instances:
            out.setdefault(g.inst_id, frame.T_world_cam @ g.T_cam_obj_sim3)
    return out


def fused_errors(result, truth):
    """Per fused object: (category, deg (y axis for symmetric ones), m, views kept / views)."""
    source = {o.track_id: o.source_id for o in result.observations}
    out = {}
    for obj in result.objects:
        deg, cm = rotation_translation_errors(obj.T_world_obj_sim3[None], truth[source[obj.object_id]][None],
                                              np.array([is_symmetric(obj.class_id)]))
        out[obj.object_id] = (obj.category, float(np.nan_to_num(deg[0])), float(cm[0]) / 100,
                              obj.n_inlier_views, obj.n_views)
    return out


def bleed_and_corrupt(keyframe, rng):
    """Masks grown MASK_BLEED_PX into the background (those pixels carry the NOCS value of the
    nearest object pixel, as a predictor extrapolates), then WRONG_NOCS_FRACTION of the object
    pixels given uniformly random NOCS values."""
    background = keyframe.mask == BACKGROUND_ID
    distance, (iy, ix) = distance_transform_edt(background, return_indices=True)
    bleed = background & (distance <= MASK_BLEED_PX)
    mask = keyframe.mask.copy()
    nocs = keyframe.nocs.copy()
    mask[bleed] = keyframe.mask[iy[bleed], ix[bleed]]
    nocs[bleed] = keyframe.nocs[iy[bleed], ix[bleed]]
    rows, cols = np.nonzero(mask != BACKGROUND_ID)
    wrong = rng.random(rows.size) < WRONG_NOCS_FRACTION
    nocs[rows[wrong], cols[wrong]] = rng.uniform(0, 1, size=(int(wrong.sum()), 3))
    return dataclasses.replace(keyframe, mask=mask, nocs=nocs)


def test_registration_with_ideal_depth_and_gt_nocs_is_within_half_degree_and_2mm(keyframes):
    seq, kfs = keyframes
    rng = np.random.default_rng(0)
    worst_deg = worst_m = 0.0
    n = 0
    for kf, frame in kfs:
        for obs in observe_keyframe(kf, seq.intrinsics, FusionConfig(), rng):
            if not obs.has_pose:
                assert obs.n_pixels < 50, f"only tiny views may fail, got {obs.failure} with {obs.n_pixels} px"
                continue
            deg, m = view_error(obs, frame, y_symmetric=False)  # full rotation: the NOCS fixes it
            worst_deg, worst_m = max(worst_deg, deg), max(worst_m, m)
            n += 1
    print(f"{n} views: worst {worst_deg:.3f} deg, {worst_m * 1e3:.3f} mm")
    assert n >= 4 * len(kfs) - 2
    assert worst_deg < REGISTRATION_ROT_DEG and worst_m < REGISTRATION_M


def test_fused_poses_beat_the_median_single_view_with_structure_sensor_depth(structure_keyframes):
    seq, kfs = structure_keyframes
    assert seq.meta["sensors"]["depth"]["model"] == "structure"
    fusion = ObjectFusion(seq.intrinsics, FusionConfig(), np.random.default_rng(0))
    frames = {}
    for kf, frame in kfs:
        assert not np.array_equal(kf.depth_m, frame.depth_gt_m)  # the noisy sensor depth is used
        fusion.add_keyframe(kf)
        frames[kf.index] = frame
    result = fusion.finish()
    fused = fused_errors(result, world_truth(kfs))
    assert len(fused) >= 4
    fused_m, median_m = [], []
    for obj_id, (category, deg, m, kept, views) in fused.items():
        single = [view_error(o, frames[o.keyframe], is_symmetric(o.class_id))
                  for o in result.observations if o.track_id == obj_id and o.has_pose]
        med_deg, med_m = np.median(single, axis=0)
        print(f"{category}: fused {deg:.4f} deg {m * 1e3:.4f} mm ({kept}/{views} views) | "
              f"median single view {med_deg:.4f} deg {med_m * 1e3:.4f} mm")
        assert deg < med_deg
        assert m < med_m or m < TRANSLATION_BIAS_FLOOR_M
        fused_m.append(m)
        median_m.append(med_m)
    assert np.mean(fused_m) < np.mean(median_m)


def test_gnc_keeps_fused_poses_within_2deg_1cm_with_30_percent_outlier_edges_and_least_squares_does_not(keyframes):
    seq, kfs = keyframes
    fusion = ObjectFusion(seq.intrinsics, FusionConfig(incremental=False), np.random.default_rng(0))
    for kf, _ in kfs:
        fusion.add_keyframe(kf)
    problem = fusion.problem()
    rng = np.random.default_rng(7)
    edges = list(problem.object_edges)
    for obj in sorted({e.obj for e in edges}):
        idx = [i for i, e in enumerate(edges) if e.obj == obj]
        for i in rng.choice(idx, size=int(round(0.3 * len(idx))), replace=False):
            T = edges[i].T_cam_obj.copy()
            T[:3, :3] = Rotation.random(random_state=rng.integers(2**31)).as_matrix()
            d = rng.normal(size=3)
            T[:3, 3] += 0.1 * d / np.linalg.norm(d)
            edges[i] = dataclasses.replace(edges[i], T_cam_obj=T)
    problem = dataclasses.replace(problem, object_edges=tuple(edges))
    truth = world_truth(kfs)
    source = {o.track_id: o.source_id for o in fusion.observations}
    category = {o.track_id: o.class_id for o in fusion.observations}
    errs = {}
    for loss in ("gnc", "huber", "l2"):
        sol = solve_pose_graph(problem, PoseGraphConfig(loss=loss))
        errs[loss] = []
        for obj, T in sol.T_world_obj.items():
            sim3 = T.copy()
            sim3[:3, :3] *= np.exp(sol.log_scale[obj])
            deg, cm = rotation_translation_errors(sim3[None], truth[source[obj]][None],
                                                  np.array([is_symmetric(category[obj])]))
            errs[loss].append((float(np.nan_to_num(deg[0])), float(cm[0]) / 100))
        print(loss, [(round(d, 3), round(m * 1e3, 2)) for d, m in errs[loss]], "(deg, mm)")
    assert all(d < ROBUST_ROT_DEG and m < ROBUST_M for d, m in errs["gnc"])
    assert any(d > ROBUST_ROT_DEG or m > ROBUST_M for d, m in errs["l2"])


def relabel(keyframe, inst_id, class_id):
    """The keyframe with instance ``inst_id`` labelled ``class_id`` (a segmenter's wrong label)."""
    classes = tuple(class_id if i == inst_id else c for i, c in zip(keyframe.instance_ids, keyframe.class_ids))
    return dataclasses.replace(keyframe, class_ids=classes)


def fuse_with_flipped_labels(keyframes, config):
    """Fuse the oracle keyframes with the most-seen instance mislabelled in 3 keyframes where its
    mask overlaps the previous keyframe's by IoU >= 0.5 (so the IoU stage alone must carry it: a
    view it re-enters by 3D position needs its track's class by design); returns (result, that
    instance's mask id, its true class id)."""
    seq, kfs = keyframes
    counts = {}
    for kf, _ in kfs:
        for i in kf.instance_ids:
            counts[i] = counts.get(i, 0) + 1
    inst_id = max(counts, key=counts.get)
    true_class = next(c for kf, _ in kfs for i, c in zip(kf.instance_ids, kf.class_ids) if i == inst_id)
    wrong = CATEGORY_IDS["camera"] if CATEGORIES[true_class - 1] == "laptop" else CATEGORY_IDS["laptop"]
    overlapping = [cur.index for (prev, _), (cur, _) in zip(kfs, kfs[1:])
                   if ((prev.mask == inst_id) & (cur.mask == inst_id)).sum()
                   >= 0.5 * ((prev.mask == inst_id) | (cur.mask == inst_id)).sum()]
    flipped = set(overlapping[::max(1, len(overlapping) // 3)][:3])
    assert len(flipped) == 3, overlapping
    fusion = ObjectFusion(seq.intrinsics, config, np.random.default_rng(0))
    for kf, _ in kfs:
        fusion.add_keyframe(relabel(kf, inst_id, wrong) if kf.index in flipped else kf)
    return fusion.finish(), inst_id, true_class


def test_a_label_flipped_in_3_of_10_views_keeps_one_object_of_the_voted_class_without_those_edges(keyframes):
    """Predicted labels flip between views: mask IoU keeps the object on one track whatever its
    label, the class is the vote (7 views against 3), and only the views of that class are
    pose-graph edges (the others were fitted to another category's canonical frame). Gating the
    IoU stage on the label (the old behaviour) splits the object."""
    result, inst_id, true_class = fuse_with_flipped_labels(keyframes, FusionConfig())
    tracks = {o.track_id for o in result.observations if o.source_id == inst_id}
    assert len(tracks) == 1
    (obj,) = [o for o in result.objects if o.object_id in tracks]
    posed = [o for o in result.observations if o.source_id == inst_id and o.has_pose]
    assert obj.class_id == true_class
    assert obj.n_views == sum(o.class_id == true_class for o in posed) == len(posed) - 3
    split, _, _ = fuse_with_flipped_labels(keyframes, FusionConfig(association=AssociationConfig(iou_ignores_class=False)))
    assert len({o.track_id for o in split.observations if o.source_id == inst_id}) >= 2


def test_min_views_drops_exactly_the_objects_with_fewer_posed_views_of_their_class(keyframes):
    result, inst_id, _ = fuse_with_flipped_labels(keyframes, FusionConfig())
    n_views = {o.object_id: o.n_views for o in result.objects}
    (track,) = {o.track_id for o in result.observations if o.source_id == inst_id}
    for min_views in (n_views[track], n_views[track] + 1):
        kept, _, _ = fuse_with_flipped_labels(keyframes, FusionConfig(min_views=min_views))
        assert {o.object_id for o in kept.objects} == {k for k, n in n_views.items() if n >= min_views}
    with pytest.raises(ConfigError, match="min_views"):
        FusionConfig(min_views=0)


def test_bleeding_masks_and_20_percent_wrong_nocs_still_give_poses_within_5deg_2cm(keyframes):
    seq, kfs = keyframes
    corrupt_rng = np.random.default_rng(3)
    fusion = ObjectFusion(seq.intrinsics, FusionConfig(), np.random.default_rng(0))
    worst_deg = worst_m = 0.0
    for kf, frame in kfs:
        for obs in fusion.add_keyframe(bleed_and_corrupt(kf, corrupt_rng)):
            if obs.has_pose:
                deg, m = view_error(obs, frame, is_symmetric(obs.class_id))
                worst_deg, worst_m = max(worst_deg, deg), max(worst_m, m)
    fused = fused_errors(fusion.finish(), world_truth(kfs))
    print(f"single views: worst {worst_deg:.3f} deg {worst_m * 1e3:.2f} mm; fused:",
          {k: (c, round(d, 3), round(m * 1e3, 2)) for k, (c, d, m, _, _) in fused.items()})
    assert worst_deg < CORRUPTED_ROT_DEG and worst_m < CORRUPTED_M
    assert all(d < CORRUPTED_ROT_DEG and m < CORRUPTED_M for _, d, m, _, _ in fused.values())


def test_degenerate_masks_give_no_pose_and_a_logged_reason_never_nan(keyframes, caplog):
    seq, kfs = keyframes
    kf, _ = kfs[0]
    ids = [i for i in kf.instance_ids if (kf.mask == i).sum() >= 200][:3]
    assert len(ids) == 3
    mask, depth, nocs = kf.mask.copy(), kf.depth_m.copy(), kf.nocs.copy()
    # fewer than 4 valid points: 3 pixels left
    rows, cols = np.nonzero(mask == ids[0])
    mask[rows[3:], cols[3:]] = BACKGROUND_ID
    # no depth anywhere in the mask
    depth[mask == ids[1]] = 0.0
    # collinear: one image row of the object at one depth is a straight 3D line
    rows, cols = np.nonzero(mask == ids[2])
    row = np.bincount(rows).argmax()
    mask[(mask == ids[2])] = BACKGROUND_ID
    mask[row, cols[rows == row]] = ids[2]
    depth[row, cols[rows == row]] = np.median(depth[row, cols[rows == row]])
    bad = dataclasses.replace(kf, mask=mask, depth_m=depth, nocs=nocs)
    with caplog.at_level(logging.INFO, logger="mvrope.objects"):
        fusion = ObjectFusion(seq.intrinsics, FusionConfig(), np.random.default_rng(0))
        observations = {o.source_id: o for o in fusion.add_keyframe(bad)}
        result = fusion.finish()
    expected = {ids[0]: REASON_TOO_FEW_POINTS, ids[1]: REASON_NO_DEPTH, ids[2]: REASON_DEGENERATE}
    for inst_id, reason in expected.items():
        assert not observations[inst_id].has_pose and observations[inst_id].failure == reason
        assert any(reason in r.getMessage() and f"instance {inst_id}" in r.getMessage() for r in caplog.records)
    tracks_with_pose = {o.track_id for o in observations.values() if o.has_pose}
    assert {o.object_id for o in result.objects} == tracks_with_pose
    for obj in result.objects:
        assert np.isfinite(obj.T_world_obj).all() and np.isfinite(obj.scale_m) and np.isfinite(obj.nocs_extents).all()


def run_cli(sequence_path, out, *extra):
    return mvrope_main(["run", str(sequence_path), "--out", str(out), "--oracle", "poses", "--oracle", "depth",
                        "--oracle", "nocs", "--keyframe-every", "2", "--no-progress", *extra])


def test_mvrope_run_with_oracles_writes_the_contract_outputs_and_eval_pose_agrees(sequence_path, tmp_path, capsys):
    out = tmp_path / "out"
    assert run_cli(sequence_path, out) == 0
    assert {p.name for p in out.iterdir()} == {"trajectory.txt", "objects.json", "results", "metrics.json",
                                               "report.png"}
    seq = SequenceFolder(sequence_path)
    traj = read_tum(out / "trajectory.txt")
    assert np.allclose(traj.T_world_body, seq.T_world_cam[::2], atol=1e-6)
    assert sorted(p.name for p in (out / "results").iterdir()) == [f"{i:04d}.pkl" for i in range(0, len(seq), 2)]
    results = [load_results(p) for p in sorted((out / "results").iterdir())]
    assert all(r.pred_class_ids.size > 0 and r.gt_class_ids.size > 0 for r in results)
    objects = json.loads((out / "objects.json").read_text())
    for obj in objects:
        T = np.array(obj["T_world_obj"])
        assert np.allclose(T[:3, :3].T @ T[:3, :3], np.eye(3), atol=1e-9), "rotation only"
        assert len(obj["scale"]) == 3 and obj["n_views"] >= 1 and obj["category"] in CATEGORIES
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["objects_summary"]["n_matched"] == metrics["objects_summary"]["n_gt"]
    for row in metrics["objects"]:
        assert row["rotation_error_deg"] < REGISTRATION_ROT_DEG and row["translation_error_m"] < REGISTRATION_M
    present = [c for c in CATEGORIES if any(o["category"] == c for o in objects)]
    for c in present:
        assert metrics["nocs_map"]["per_class"][c]["5deg2cm"] == POSE_AP_PERCENT
    capsys.readouterr()
    assert mvrope_main(["eval-pose", str(out / "results"), "--json", str(tmp_path / "eval.json")]) == 0
    assert json.loads((tmp_path / "eval.json").read_text())["mean"] == metrics["nocs_map"]["mean"]
    assert cv2.imread(str(out / "report.png")) is not None


def test_mvrope_run_with_a_mask_folder_matches_gt_masks(sequence_path, tmp_path):
    seq = SequenceFolder(sequence_path)
    masks = tmp_path / "masks"
    masks.mkdir()
    for i in range(len(seq)):
        for suffix in ("mask.png", "meta.txt"):
            (masks / f"{i:04d}_{suffix}").write_bytes((sequence_path / f"{i:04d}_{suffix}").read_bytes())
    assert run_cli(sequence_path, tmp_path / "gt") == 0
    assert run_cli(sequence_path, tmp_path / "dir", "--masks", str(masks)) == 0
    a = json.loads((tmp_path / "gt" / "objects.json").read_text())
    b = json.loads((tmp_path / "dir" / "objects.json").read_text())
    assert [o["category"] for o in a] == [o["category"] for o in b]
    for oa, ob in zip(a, b):
        assert np.allclose(np.array(oa["T_world_obj"])[:3, 3], np.array(ob["T_world_obj"])[:3, 3], atol=REGISTRATION_M)


@pytest.mark.parametrize("oracles, stage", [
    (("--checkpoint", "{tmp}/missing.pt"), "missing.pt: checkpoint not found"),
    (("--oracle", "poses", "--checkpoint", "{tmp}/truncated.pt"), "truncated.pt: not a readable checkpoint"),
    (("--scale", "imu", "--oracle", "nocs"), "no IMU readings"),  # this sequence has no imu.csv
])
def test_mvrope_run_with_bad_input_exits_2_with_one_line_and_writes_nothing(sequence_path, tmp_path, capsys,
                                                                             oracles, stage):
    inputs = tmp_path / "inputs"
    inputs.mkdir()
    (inputs / "truncated.pt").write_bytes(b"PK\x03\x04" + bytes(100))  # a zip header, then nothing
    oracles = tuple(o.format(tmp=inputs) for o in oracles)
    out = tmp_path / "out"
    capsys.readouterr()
    assert mvrope_main(["run", str(sequence_path), "--out", str(out), *oracles]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and stage in err
    assert not out.exists() and list(tmp_path.iterdir()) == [inputs]


def test_mvrope_run_refuses_a_non_empty_output_folder(sequence_path, tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("x")
    assert run_cli(sequence_path, out) == 2
    assert "not empty" in capsys.readouterr().err
    assert [p.name for p in out.iterdir()] == ["keep.txt"]


@pytest.fixture(scope="module")
def random_checkpoint(tmp_path_factory):
    """A small predictor with seeded random weights: enough to check the plumbing, not accuracy."""
    import torch

    from mvrope.objects.nocs_checkpoint import Checkpoint, save_checkpoint
    from mvrope.objects.nocs_net import NocsNet, NocsNetConfig

    torch.manual_seed(0)
    config = NocsNetConfig(input_height=48, input_width=64, base_channels=4, head_channels=8)
    path = tmp_path_factory.mktemp("ckpt") / "random.pt"
    save_checkpoint(path, Checkpoint(net=config, weights=NocsNet(config).state_dict(), info={}))
    return path


def test_keyframes_without_the_nocs_oracle_carry_the_predictors_maps(sequence_path, random_checkpoint):
    from mvrope.io.readers import read_sequence
    from mvrope.objects.nocs_predictor import NocsPredictor

    seq = read_sequence(sequence_path)
    config = RunConfig(oracle_poses=True, keyframe_every=3, checkpoint=str(random_checkpoint))
    predictor = NocsPredictor.load(random_checkpoint)
    for keyframe, frame in oracle_keyframes(seq, config):
        expected = predictor.predict(frame.color_rgb, frame.mask, keyframe.instance_ids, keyframe.class_ids)
        np.testing.assert_array_equal(keyframe.nocs, expected)
        on = np.isin(keyframe.mask, keyframe.instance_ids)
        assert np.isfinite(keyframe.nocs[on]).all() and np.isnan(keyframe.nocs[~on]).all()
        assert frame.nocs is None  # the object stage reads no ground-truth NOCS without the oracle
        truth = seq.frame(frame.index).nocs
        assert not np.allclose(keyframe.nocs[on], truth[on], atol=0.05)  # not the ground truth


def test_mvrope_run_with_a_checkpoint_writes_every_output_and_times_the_predictor(sequence_path, random_checkpoint,
                                                                                tmp_path):
    out = tmp_path / "out"
    code = mvrope_main(["run", str(sequence_path), "--out", str(out), "--oracle", "poses", "--keyframe-every", "3",
                        "--checkpoint", str(random_checkpoint), "--no-progress"])
    assert code == 0
    assert {p.name for p in out.iterdir()} == {"trajectory.txt", "objects.json", "results", "metrics.json",
                                               "report.png"}
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["timings_s"]["nocs"] > 0 and metrics["config"]["checkpoint"] == str(random_checkpoint)


@pytest.fixture(scope="module")
def everything_is_a_can_checkpoint(tmp_path_factory):
    """A small predictor whose segmentation head says "can" at every pixel and "no contour" (its
    output layer zeroed, with biases +10 and -10): the instances are then exactly the regions the
    depth edges cut out, which the plumbing test recomputes."""
    import torch

    from mvrope.objects.nocs_checkpoint import Checkpoint, save_checkpoint
    from mvrope.objects.nocs_net import NocsNet, NocsNetConfig

    torch.manual_seed(0)
    config = NocsNetConfig(input_height=48, input_width=64, base_channels=4, head_channels=8, segmentation_channels=4)
    net = NocsNet(config)
    with torch.no_grad():
        net.segmentation.out.weight.zero_()
        net.segmentation.out.bias.zero_()
        net.segmentation.out.bias[CATEGORIES.index("can") + 1] = 10.0
        net.segmentation.out.bias[-1] = -10.0
    path = tmp_path_factory.mktemp("ckpt-seg") / "cans.pt"
    save_checkpoint(path, Checkpoint(net=config, weights=net.state_dict(), info={}))
    return path


def test_predicted_masks_are_the_segmenters_and_the_nocs_oracle_fills_them(sequence_path, everything_is_a_can_checkpoint):
    from mvrope.io.readers import read_sequence
    from mvrope.objects.instance_segmenter import instances_from_maps

    seq = read_sequence(sequence_path)
    config = RunConfig(oracle_poses=True, oracle_depth=True, oracle_nocs=True, masks="predicted", keyframe_every=3,
                       checkpoint=str(everything_is_a_can_checkpoint))
    can = CATEGORIES.index("can") + 1
    probs = np.zeros((1 + len(CATEGORIES), *seq.frame(0).depth_gt_m.shape))
    probs[can] = 1.0
    n_instances = []
    for keyframe, frame in oracle_keyframes(seq, config):
        expected = instances_from_maps(probs, np.zeros(probs.shape[1:]), frame.depth_gt_m)
        np.testing.assert_array_equal(keyframe.mask, expected.mask)
        assert keyframe.class_ids == (can,) * len(expected.instance_ids) == expected.class_ids
        assert keyframe.instance_ids == expected.instance_ids
        np.testing.assert_allclose(keyframe.scores, np.exp(10) / (np.exp(10) + 6), rtol=1e-6)  # softmax: +10 among 6 zeros
        on = keyframe.mask != BACKGROUND_ID
        np.testing.assert_array_equal(keyframe.nocs[on], frame.nocs[on])  # the oracle's NOCS where it has them
        assert np.isnan(keyframe.nocs[~on]).all()
        n_instances.append(len(keyframe.instance_ids))
    assert max(n_instances) >= 2  # the depth edges do cut the scene apart


def test_predicted_masks_need_a_checkpoint_with_a_segmentation_head(sequence_path, random_checkpoint, tmp_path, capsys):
    out = tmp_path / "out"
    capsys.readouterr()
    code = mvrope_main(["run", str(sequence_path), "--out", str(out), "--oracle", "poses", "--masks", "predicted",
                        "--checkpoint", str(random_checkpoint), "--no-progress"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1
    assert str(random_checkpoint) in err and "no segmentation head" in err and "--masks DIR" in err
    assert not out.exists()


def test_auto_masks_take_the_sequences_and_predict_them_where_there_are_none(sequence_path):
    from mvrope.io.readers import read_sequence
    from mvrope.pipeline import resolve_mask_source

    seq = read_sequence(sequence_path)
    assert resolve_mask_source(RunConfig(), seq) == "gt"
    assert resolve_mask_source(RunConfig(masks="predicted"), seq) == "predicted"

    class NoMasks:
        name = "recording"

        def __len__(self):
            return len(seq)

        def frame(self, index):
            return dataclasses.replace(seq.frame(index), mask=None)

    assert resolve_mask_source(RunConfig(), NoMasks()) == "predicted"

