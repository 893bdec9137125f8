"""A pipeline run (``mvrope run``'s OUT folder) as a rerun recording, beside its ground truth.

Entities besides the sequence's (:mod:`mvrope.viewer.recording`):

    world/estimate/trajectory         the keyframe path, in the ground truth's world frame (static)
    world/estimate/camera             the estimated keyframe pose at each keyframe
    world/estimate/objects/<id>       each fused object's metric box (static)
    errors/rotation_deg/<category>_<inst_id>, errors/translation_cm/...
                                      per keyframe, the error of the object's estimate in that
                                      keyframe (its pose through the estimated camera) against the
                                      ground truth's, rotation about y ignored for symmetric ones
The estimate is drawn through ``metrics.json``'s ``T_align_world`` (estimate world -> ground-truth
world, the alignment its ATE was measured with); without ground truth, as it is.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Callable

import numpy as np

from mvrope.errors import InputFileError
from mvrope.eval.nocs_pose_errors import rotation_translation_errors
from mvrope.io.nocs_results import load_results_dir, read_pickle_dict
from mvrope.io.tum import read_tum
from mvrope.types import CATEGORIES, SYMMETRIC_CATEGORIES
from mvrope.viewer.recording import import_rerun, log_box, log_camera, set_frame_time
from mvrope.viewer.sequence_view import (ESTIMATE_COLOR, instance_annotations, log_frames, log_ground_truth,
                                         read_objects_json)

MATCH_RADIUS_M = 0.1
"""A keyframe's prediction is an object's estimate when it is of its class and within 10 cm of it."""


def is_run_folder(path: str | Path) -> bool:
    path = Path(path)
    return (path / "trajectory.txt").is_file() and (path / "objects.json").is_file() and (path / "results").is_dir()


def read_run(out_dir: str | Path) -> tuple[np.ndarray, np.ndarray, list[dict], dict]:
    """(keyframe timestamps (N,), T_world_cam (N, 4, 4), objects.json, metrics.json or {})."""
    out_dir = Path(out_dir)
    trajectory = read_tum(out_dir / "trajectory.txt")
    objects_path = out_dir / "objects.json"
    try:
        objects = json.loads(objects_path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputFileError(objects_path, f"not readable JSON ({exc})") from None
    metrics_path = out_dir / "metrics.json"
    metrics = {}
    if metrics_path.is_file():
        try:
            metrics = json.loads(metrics_path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise InputFileError(metrics_path, f"not readable JSON ({exc})") from None
    return trajectory.timestamps_s, trajectory.T_world_body, objects, metrics


def keyframe_errors(results, gt_inst_ids) -> dict[int, list[tuple[str, int, float, float]]]:
    """Per keyframe (by position): (category, instance id, rotation deg, translation cm) of each
    ground-truth object with a prediction of its class within MATCH_RADIUS_M. ``gt_inst_ids``: per
    keyframe, the instance id of each ground-truth row (None: the row's index stands in)."""
    out = {}
    for k, r in enumerate(results):
        ids = gt_inst_ids[k] if gt_inst_ids[k] is not None else np.arange(len(r.gt_class_ids))
        rows = []
        for g in range(len(r.gt_class_ids)):
            same = np.nonzero(r.pred_class_ids == r.gt_class_ids[g])[0]
            if not len(same):
                continue
            dist = np.linalg.norm(r.pred_RTs[same, :3, 3] - r.gt_RTs[g, :3, 3], axis=1)
            best = same[int(np.argmin(dist))]
            if dist.min() > MATCH_RADIUS_M:
                continue
            category = CATEGORIES[int(r.gt_class_ids[g]) - 1]
            symmetric = category in SYMMETRIC_CATEGORIES or (category == "mug" and not r.gt_handle_visibility[g])
            deg, cm = rotation_translation_errors(r.pred_RTs[best][None], r.gt_RTs[g][None], np.array([symmetric]))
            rows.append((category, int(ids[g]), float(deg[0]), float(cm[0])))
        out[k] = rows
    return out


def log_run(rec, out_dir: str | Path, sequence=None, every: int = 1, point_stride: int = 4,
            progress: Callable[[int, int], None] | None = None) -> dict:
    """Log the run at ``out_dir`` (and its ``sequence``, a Sequence, when given: every
    ``every``-th keyframe's images and depth points, and the ground truth); returns counts of what
    was logged."""
    rr = import_rerun()
    out_dir = Path(out_dir)
    timestamps, T_world_cam, objects, metrics = read_run(out_dir)
    T_align = np.asarray(metrics.get("T_align_world", np.eye(4)), dtype=np.float64)
    T_est = T_align @ T_world_cam
    rec.log("world/estimate/trajectory", rr.LineStrips3D([T_est[:, :3, 3]], colors=[ESTIMATE_COLOR]), static=True)
    for o in objects:
        log_box(rec, f"world/estimate/objects/{o['id']}", T_align @ np.asarray(o["T_world_obj"]), o["scale"],
                f"{o['category']} (estimate {o['id']})", ESTIMATE_COLOR, static=True)
    paths, results = load_results_dir(out_dir / "results")
    frame_indices = [int(p.stem) for p in paths]
    if len(frame_indices) != len(T_est):
        raise InputFileError(out_dir / "results", f"{len(frame_indices)} result files for {len(T_est)} keyframes "
                                                  f"in trajectory.txt")
    I = sequence.intrinsics if sequence is not None else None
    errors = keyframe_errors(results, [read_pickle_dict(p).get("gt_inst_ids") for p in paths])
    for k, (frame_index, t_s, T) in enumerate(zip(frame_indices, timestamps, T_est)):
        set_frame_time(rec, frame_index, t_s)
        if I is not None:
            log_camera(rec, "world/estimate/camera", T, I.K, I.width, I.height)
        else:
            rec.log("world/estimate/camera", rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))
        for category, inst_id, deg, cm in errors[k]:
            rec.log(f"errors/rotation_deg/{category}_{inst_id}", rr.Scalars(deg))
            rec.log(f"errors/translation_cm/{category}_{inst_id}", rr.Scalars(cm))
    n_frames = 0
    if sequence is not None:
        seq_objects = read_objects_json(sequence.name) if Path(sequence.name).is_dir() else []
        log_ground_truth(rec, sequence, seq_objects)
        instance_annotations(rec, "world/camera/image/mask", seq_objects)
        n_frames = log_frames(rec, sequence, frame_indices[::every], point_stride, progress)
    return {"keyframes": len(T_est), "objects": len(objects), "frames": n_frames}
