"""Single-view scores of a NOCS predictor on held-out views: the issue's first measure.

Each view's instances get their NOCS map from the predictor (ground-truth masks and labels),
are registered to the view's depth by RANSAC-Umeyama (:func:`mvrope.objects.fusion.observe_keyframe`,
exactly as the pipeline registers one keyframe), and are scored with the project's NOCS mAP.
Views come from folders in the NOCS layout with ``_depth.png`` and ``_gt.pkl``; the camera comes
from the view's ``_gt.pkl`` (key ``K``, as ``mvrope dataset make`` writes it) or from the
``sequence.json`` of a sequence folder.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from mvrope.errors import InputFileError
from mvrope.eval.nocs_eval import evaluate_nocs
from mvrope.io.nocs_results import NocsResult, read_pickle_dict
from mvrope.io.readers.nocs_dataset import read_nocs_mask, read_nocs_meta
from mvrope.io.sequence_folder import read_depth_png_m
from mvrope.objects.fusion import FusionConfig, observe_keyframe
from mvrope.objects.instance_segmenter import InstanceSegmentation
from mvrope.objects.nocs_predictor import NocsPredictor
from mvrope.types import Intrinsics, Keyframe
from training.nocs_dataset import ViewFiles, read_color, read_coord_nocs, find_views


def view_intrinsics(view: ViewFiles, gt: dict, width: int, height: int) -> Intrinsics:
    if "K" in gt:
        K = np.asarray(gt["K"], dtype=np.float64)
        if K.shape != (3, 3):
            raise InputFileError(view.path("gt.pkl"), f"K must be 3x3, got {K.shape}")
        return Intrinsics(K[0, 0], K[1, 1], K[0, 2], K[1, 2], width, height)
    sequence_json = view.stem.parent / "sequence.json"
    if sequence_json.is_file():
        return Intrinsics.from_dict(json.loads(sequence_json.read_text())["intrinsics"])
    raise InputFileError(view.path("gt.pkl"), "no camera: neither a 'K' key nor a sequence.json beside it")


@dataclass(frozen=True)
class ViewScoreInput:
    """What one view contributes: its result (ground truth and predictions) and the predictor's time (s)."""

    result: NocsResult
    predict_s: float
    segmentation: "InstanceSegmentation | None" = None


def score_view(view: ViewFiles, predictor: NocsPredictor | None, rng: np.random.Generator,
               fusion: FusionConfig = FusionConfig(), segment: bool = False) -> ViewScoreInput:
    """One view's NOCS result; ``predictor`` None uses the view's ground-truth NOCS map (the
    registration's own ceiling). ``segment``: the predictor's segmentation head gives the masks
    and classes (cut by the view's depth edges) instead of the ground truth, and its scores rank
    the predictions."""
    color = read_color(view.path("color.png"))
    h, w = color.shape[:2]
    mask = read_nocs_mask(view.path("mask.png"))
    depth = read_depth_png_m(view.path("depth.png"))
    gt = read_pickle_dict(view.path("gt.pkl"))
    intrinsics = view_intrinsics(view, gt, w, h)
    rows = [r for r in read_nocs_meta(view.path("meta.txt")) if r.class_id > 0 and (mask == r.inst_id).any()]
    ids, classes = tuple(r.inst_id for r in rows), tuple(r.class_id for r in rows)
    gt_ids = [int(i) for i in np.asarray(gt["inst_ids"]).reshape(-1)]
    handle = {i: bool(v) for i, v in zip(gt_ids, np.asarray(gt["gt_handle_visibility"]).reshape(-1))}
    handles = tuple(handle.get(i, True) for i in ids)
    scores = (1.0,) * len(ids)
    segmentation = None
    t0 = time.perf_counter()
    if segment:
        segmentation, nocs = predictor.segment_and_predict(color, depth)
        mask, ids, classes = segmentation.mask, segmentation.instance_ids, segmentation.class_ids
        scores, handles = segmentation.scores, (True,) * len(ids)
    elif predictor is None:
        nocs = read_coord_nocs(view.path("coord.png"), (h, w))
        nocs[mask == 255] = np.nan
    else:
        nocs = predictor.predict(color, mask, ids, classes)
    predict_s = time.perf_counter() - t0
    keyframe = Keyframe(index=0, frame_index=0, timestamp_s=0.0, T_world_cam=np.eye(4), depth_m=depth, mask=mask,
                        nocs=nocs, instance_ids=ids, class_ids=classes, scores=scores, handle_visible=handles)
    posed = [o for o in observe_keyframe(keyframe, intrinsics, fusion, rng) if o.T_cam_obj_sim3 is not None]
    pred_RTs = np.array([o.T_cam_obj_sim3 for o in posed], dtype=np.float64).reshape(-1, 4, 4)
    pred_RTs[:, 3] = [0.0, 0.0, 0.0, 1.0]
    result = NocsResult(
        gt_class_ids=np.asarray(gt["gt_class_ids"]), gt_RTs=np.asarray(gt["gt_RTs"]),
        gt_scales=np.asarray(gt["gt_scales"]), gt_handle_visibility=np.asarray(gt["gt_handle_visibility"]),
        pred_class_ids=np.array([o.class_id for o in posed], dtype=np.int64), pred_RTs=pred_RTs,
        pred_scales=np.array([o.nocs_extents for o in posed], dtype=np.float64).reshape(-1, 3),
        pred_scores=np.array([o.score for o in posed], dtype=np.float64))
    return ViewScoreInput(result, predict_s, segmentation)


def single_view_scores(checkpoint: str | Path | None, test_dir: str | Path, max_views: int | None = None,
                       seed: int = 0, progress: Callable[[int, int], None] | None = None) -> dict:
    """``{"mean": {...}, "per_class": {...}, "n_views", "predict_ms"}`` (percent, as eval-pose
    --json) of the predictor at ``checkpoint`` ("gt" scores the ground-truth NOCS maps)."""
    views = [v for v in find_views(test_dir) if v.path("gt.pkl").is_file() and v.path("depth.png").is_file()]
    if not views:
        raise InputFileError(test_dir, "no views with _depth.png and _gt.pkl to score")
    views = views[:max_views] if max_views else views
    predictor = None if checkpoint == "gt" else NocsPredictor.load(checkpoint)
    rng = np.random.default_rng(seed)
    results, times = [], []
    for n, view in enumerate(views, start=1):
        scored = score_view(view, predictor, rng)
        results.append(scored.result)
        times.append(scored.predict_s)
        if progress is not None:
            progress(n, len(views))
    summary = evaluate_nocs(results).summary()
    summary.update(n_views=len(views), predict_ms=1000 * float(np.median(times)))
    return summary
