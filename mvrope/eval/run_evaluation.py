"""Scoring a pipeline run against the ground truth it carries (``evaluate_run``).

NOCS mAP of the per-keyframe results of the fused objects and, for comparison, of the same
keyframes' single-view registrations (:func:`single_view_nocs_results`); per-object errors of the
fused objects in the ground truth's world frame (``T_align``: the rigid alignment of the
keyframe poses, orientations included, :func:`rigid_pose_alignment`; the ATE itself aligns
positions as evo does); the trajectory error; the timings.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
import logging

import numpy as np
from scipy.optimize import linear_sum_assignment

from mvrope.eval.iou3d import nocs_iou
from mvrope.eval.nocs_eval import NocsEvaluation, evaluate_nocs
from mvrope.eval.nocs_pose_errors import rotation_translation_errors
from mvrope.eval.trajectory_metrics import rigid_pose_alignment, trajectory_metrics
from mvrope.io.nocs_results import NocsResult
from mvrope.types import CATEGORIES, SYMMETRIC_CATEGORIES, FrameInstance, RunResult

logger = logging.getLogger(__name__)

MATCH_GATE_FRACTION = 0.5
"""A fused object and a ground-truth object are the same when their centres are closer than this
fraction of the ground-truth box diagonal (distinct rigid objects cannot be that close)."""


@dataclass(frozen=True)
class GroundTruthObject:
    """A ground-truth instance in the world frame (from the first keyframe that shows it)."""

    inst_id: int
    class_id: int
    T_world_obj_sim3: np.ndarray
    nocs_extents: np.ndarray
    y_symmetric: bool


def ground_truth_objects(result: RunResult) -> list[GroundTruthObject]:
    """The run's ground-truth instances, world frame; a mug counts as symmetric when its handle
    shows in none of the keyframes."""
    if result.T_world_cam_gt is None:
        return []
    first: dict[int, tuple[FrameInstance, np.ndarray]] = {}
    handle_seen: dict[int, bool] = {}
    for k, instances in enumerate(result.ground_truth):
        for inst in instances:
            if inst.T_cam_obj_sim3 is None or inst.nocs_extents is None:
                continue
            first.setdefault(inst.inst_id, (inst, result.T_world_cam_gt[k] @ inst.T_cam_obj_sim3))
            handle_seen[inst.inst_id] = handle_seen.get(inst.inst_id, False) or bool(inst.handle_visible)
    out = []
    for inst_id, (inst, T) in sorted(first.items()):
        category = CATEGORIES[inst.class_id - 1]
        sym = category in SYMMETRIC_CATEGORIES or (category == "mug" and not handle_seen[inst_id])
        out.append(GroundTruthObject(inst_id, inst.class_id, T, np.asarray(inst.nocs_extents), sym))
    return out


def match_objects(result: RunResult, gt_objects: list[GroundTruthObject],
                  T_align: np.ndarray) -> list[tuple[int, int]]:
    """(estimate position, gt position) pairs: same class, Hungarian on centre distance, gated."""
    if not result.objects or not gt_objects:
        return []
    cost = np.full((len(result.objects), len(gt_objects)), np.inf)
    for a, est in enumerate(result.objects):
        centre = (T_align @ est.T_world_obj)[:3, 3]
        for b, gt in enumerate(gt_objects):
            diagonal = np.cbrt(np.linalg.det(gt.T_world_obj_sim3[:3, :3]))
            d = np.linalg.norm(centre - gt.T_world_obj_sim3[:3, 3])
            if gt.class_id == est.class_id and d < MATCH_GATE_FRACTION * diagonal:
                cost[a, b] = d
    finite = np.where(np.isfinite(cost), cost, 1e9)
    return [(a, b) for a, b in zip(*linear_sum_assignment(finite)) if np.isfinite(cost[a, b])]


def _median(values) -> float | None:
    values = [v for v in values if v is not None and np.isfinite(v)]
    return float(np.median(values)) if values else None


def single_view_errors(result: RunResult) -> list[dict]:
    """Per posed observation whose mask value is a ground-truth instance id (masks = gt): its
    rotation (deg, NOCS symmetry rules) and translation (m) error in the camera frame."""
    out = []
    gt_by_k = [{g.inst_id: g for g in gts if g.T_cam_obj_sim3 is not None} for gts in result.ground_truth]
    for obs in result.observations:
        gt = gt_by_k[obs.keyframe].get(obs.source_id) if obs.keyframe < len(gt_by_k) else None
        if not obs.has_pose or gt is None or gt.class_id != obs.class_id:
            continue
        category = CATEGORIES[gt.class_id - 1]
        sym = category in SYMMETRIC_CATEGORIES or (category == "mug" and not gt.handle_visible)
        deg, cm = rotation_translation_errors(obs.T_cam_obj_sim3[None], gt.T_cam_obj_sim3[None], np.array([sym]))
        out.append({"keyframe": obs.keyframe, "track_id": obs.track_id, "inst_id": gt.inst_id,
                    "rotation_error_deg": float(np.nan_to_num(deg[0])), "translation_error_m": float(cm[0]) / 100})
    return out


def single_view_nocs_results(result: RunResult) -> list[NocsResult]:
    """Per keyframe of a run: its single-view registrations (before fusion) as predictions, against
    the same ground truth as the fused results (:func:`mvrope.pipeline.run_nocs_results`)."""
    from mvrope.objects.fusion import keyframe_nocs_result

    out = []
    for k, gts in enumerate(result.ground_truth):
        obs = [o for o in result.observations if o.keyframe == k and o.has_pose]
        out.append(keyframe_nocs_result(gts, [o.class_id for o in obs], [o.T_cam_obj_sim3 for o in obs],
                                        [o.nocs_extents for o in obs], [o.score for o in obs]))
    return out


def nocs_map_summary(evaluation: NocsEvaluation) -> dict:
    """The metrics.json entry of a NOCS evaluation: the official summary (percent) plus the mean
    over the classes present (the official mean counts absent classes as 0)."""
    summary = evaluation.summary()
    present = [name for name, n in zip(CATEGORIES, evaluation.n_gt) if n]
    mean_present = {key: float(np.mean([summary["per_class"][c][key] for c in present]))
                    for key in summary["mean"]} if present else None
    return dict(summary, mean_present_classes=mean_present, present_classes=present,
                iou_mode=evaluation.iou_mode, n_images=evaluation.n_images)


@dataclass(frozen=True)
class RunEvaluation:
    """metrics : the metrics.json dict; nocs : the NOCS mAP evaluation of the fused objects and
    nocs_single_view : of the single-view registrations (None without ground truth); T_align :
    (4, 4) maps the run's world frame onto the ground truth's (the keyframe poses' rigid
    alignment; identity with ground-truth poses or without ground truth)."""

    metrics: dict
    nocs: NocsEvaluation | None
    nocs_single_view: NocsEvaluation | None
    T_align: np.ndarray


def evaluate_run(result: RunResult, results: list[NocsResult]) -> RunEvaluation:
    """Score a run (see the module docstring); ``results`` are its per-keyframe NOCS results."""
    metrics: dict = {"sequence": result.sequence_name, "n_keyframes": int(len(result.frame_indices)),
                     "n_objects": len(result.objects), "seed": result.config.get("seed"),
                     "timings_s": dict(result.timings_s), "config": result.config}
    if result.slam is not None:
        metrics["slam"] = result.slam
    failures = Counter(o.failure for o in result.observations if o.failure is not None)
    metrics["observations"] = {"n": len(result.observations),
                               "n_posed": sum(o.has_pose for o in result.observations),
                               "failures": dict(failures)}
    has_gt = any(len(g) for g in result.ground_truth)
    nocs = nocs_single = None
    if has_gt:
        nocs = evaluate_nocs(results)
        metrics["nocs_map"] = nocs_map_summary(nocs)
        nocs_single = evaluate_nocs(single_view_nocs_results(result))
        metrics["nocs_map_single_view"] = nocs_map_summary(nocs_single)
    T_align = np.eye(4)  # the estimate's world onto the ground truth's (identity for oracle poses)
    if result.T_world_cam_gt is not None and len(result.frame_indices) >= 2:
        align = "none" if result.config.get("oracle_poses") else "se3"
        try:
            metrics["trajectory"] = trajectory_metrics(result.T_world_cam_gt, result.T_world_cam, align).to_dict()
            if align != "none":  # the metric scale's error: the estimate's size over the truth's, minus 1
                sim3 = trajectory_metrics(result.T_world_cam_gt, result.T_world_cam, "sim3")
                metrics["trajectory"]["scale_error_rel"] = float(1.0 / sim3.scale - 1.0)
        except ValueError as exc:
            logger.warning("no trajectory metrics: %s", exc)
        if align != "none":
            T_align = rigid_pose_alignment(result.T_world_cam, result.T_world_cam_gt)
    gt_objects = ground_truth_objects(result)
    per_object = []
    matched = dict((a, b) for a, b in match_objects(result, gt_objects, T_align))
    for a, est in enumerate(result.objects):
        row = {"object_id": est.object_id, "category": est.category, "n_views": est.n_views,
               "n_inlier_views": est.n_inlier_views, "gt_inst_id": None}
        if a in matched:
            gt = gt_objects[matched[a]]
            RT = T_align @ est.T_world_obj_sim3
            deg, cm = rotation_translation_errors(RT[None], gt.T_world_obj_sim3[None], np.array([gt.y_symmetric]))
            iou = nocs_iou(RT[None], gt.T_world_obj_sim3[None], est.nocs_extents[None],
                           gt.nocs_extents[None], np.array([gt.y_symmetric]))
            gt_scale = float(np.cbrt(np.linalg.det(gt.T_world_obj_sim3[:3, :3])))
            row.update(gt_inst_id=gt.inst_id, rotation_error_deg=float(np.nan_to_num(deg[0])),
                       translation_error_m=float(cm[0]) / 100, scale_error_rel=est.scale_m / gt_scale - 1,
                       iou3d=float(iou[0]))
        per_object.append(row)
    metrics["objects"] = per_object
    if gt_objects:
        metrics["objects_summary"] = {
            "n_gt": len(gt_objects), "n_matched": len(matched),
            "median_rotation_error_deg": _median(r.get("rotation_error_deg") for r in per_object),
            "median_translation_error_m": _median(r.get("translation_error_m") for r in per_object)}
    if result.config.get("masks") == "gt" and has_gt:
        views = single_view_errors(result)
        metrics["single_view"] = {
            "n": len(views),
            "median_rotation_error_deg": _median(v["rotation_error_deg"] for v in views),
            "median_translation_error_m": _median(v["translation_error_m"] for v in views)}
    metrics["T_align_world"] = T_align
    return RunEvaluation(metrics, nocs, nocs_single, T_align)
