"""The MV-ROPE pipeline: ``run(sequence, config) -> RunResult``, and its evaluation.

Stages in order (../shared/DESIGN.md, "The two flows"): keyframes with poses and metric depth
(the SLAM), masks and NOCS maps (the segmentation and the NOCS predictor), then the object stage
(:mod:`mvrope.objects.fusion`: registration, association, pose graph). Each input stage can be
replaced by the sequence's ground truth (``--oracle poses``, ``--oracle depth``, ``--oracle
nocs``, ``--masks gt``), so the object stage is scored alone. Without ``oracle_poses`` the
dense SLAM (:mod:`mvrope.slam`) gives the keyframes, with the scale factor ``scale`` ("depth",
"stereo" or "imu"). Without ``oracle_nocs`` the NOCS predictor
(:mod:`mvrope.objects.nocs_predictor`, the shipped checkpoint or ``checkpoint``) predicts each
keyframe's NOCS map from its colour image and masks. Without ``oracle_depth`` the oracle path's depth is the sequence's sensor
depth (noisy) and the SLAM's is its own metric depth.

:func:`evaluate_run` scores a run against the ground truth it carries: NOCS mAP of the
per-keyframe results (:mod:`mvrope.eval`), per-object pose errors of the fused objects, the
single-view errors for comparison, the trajectory error, and the timings.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterator

import numpy as np
from scipy.optimize import linear_sum_assignment

from mvrope.errors import ConfigError, InputFileError
from mvrope.eval.iou3d import nocs_iou
from mvrope.eval.nocs_eval import NocsEvaluation, evaluate_nocs
from mvrope.eval.nocs_pose_errors import rotation_translation_errors
from mvrope.eval.trajectory_metrics import align_poses, trajectory_metrics
from mvrope.io.nocs_results import NocsResult
from mvrope.io.sequence_folder import frame_stem, read_mask_png, read_meta
from mvrope.objects.fusion import FusionConfig, ObjectFusion, nocs_results
from mvrope.types import CATEGORIES, SYMMETRIC_CATEGORIES, Frame, FrameInstance, Keyframe, RunResult, Sequence

logger = logging.getLogger(__name__)

ORACLE_POSE_SIGMA = 1e-6
"""Sigma (rad and m) of the camera-camera edges between ground-truth poses: they are exact to
round-off; the sigma only has to be far below the object edges' so those do not move the cameras."""
MATCH_GATE_FRACTION = 0.5
"""A fused object and a ground-truth object are the same when their centres are closer than this
fraction of the ground-truth box diagonal (distinct rigid objects cannot be that close)."""


SCALE_SOURCES: tuple[str, ...] = ("depth", "stereo", "imu")
BUILT_SCALE_SOURCES: tuple[str, ...] = ("depth", "stereo", "imu")


class StageUnavailableError(ConfigError):
    """A pipeline stage that is not built yet was asked for."""


@dataclass(frozen=True)
class RunConfig:
    """oracle_poses / oracle_depth / oracle_nocs : take keyframe poses, depth (noiseless), NOCS
    maps from the ground truth; masks : "gt" (the sequence's instance masks and labels) or a folder
    with NNNN_mask.png and NNNN_meta.txt per frame (the sequence-folder layout); keyframe_every :
    every N-th frame is a keyframe under oracle_poses (the SLAM chooses its own); scale : the
    SLAM's scale factor ("depth", "stereo" or "imu"); slam_profile : "accurate" or "fast"
    (mvrope.slam.slam.SLAM_PROFILES); checkpoint : the NOCS predictor's checkpoint file (None:
    the shipped one; unused with oracle_nocs); seed : seeds all randomness."""

    oracle_poses: bool = False
    oracle_depth: bool = False
    oracle_nocs: bool = False
    masks: str = "gt"
    keyframe_every: int = 5
    seed: int = 0
    fusion: FusionConfig = field(default_factory=FusionConfig)
    scale: str = "depth"
    slam_profile: str = "accurate"
    checkpoint: str | None = None

    def __post_init__(self):
        from mvrope.slam.slam import SLAM_PROFILES

        if self.slam_profile not in SLAM_PROFILES:
            raise ConfigError(f"slam_profile must be one of {', '.join(SLAM_PROFILES)}, got {self.slam_profile!r}")
        if self.scale not in SCALE_SOURCES:
            raise ConfigError(f"scale must be one of {', '.join(SCALE_SOURCES)}, got {self.scale!r}")
        if self.keyframe_every < 1:
            raise ConfigError(f"keyframe_every must be >= 1, got {self.keyframe_every}")
        if self.seed < 0:
            raise ConfigError(f"seed must be >= 0, got {self.seed}")

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def check_stages_available(config: RunConfig) -> None:
    """Raise StageUnavailableError when the config needs a stage that does not exist yet."""
    if not config.oracle_poses and config.scale not in BUILT_SCALE_SOURCES:
        raise StageUnavailableError(f"the SLAM's {config.scale} scale factor is not built yet; "
                                    f"run with --scale depth or --oracle poses")


def keyframe_frame_indices(n_frames: int, every: int) -> list[int]:
    return list(range(0, n_frames, every))


class _MaskFolder:
    """Instance masks and labels from a folder: NNNN_mask.png (uint8, 255 = background) and
    NNNN_meta.txt ("<inst_id> <class_id> [<name>]") per frame."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        if not self.path.is_dir():
            raise InputFileError(self.path, "mask folder not found")

    def load(self, index: int, shape: tuple[int, int]) -> tuple[np.ndarray, list[tuple[int, int]]]:
        stem = self.path / frame_stem(index)
        mask = read_mask_png(Path(f"{stem}_mask.png"))
        if mask.shape != shape:
            raise InputFileError(f"{stem}_mask.png", f"size {mask.shape[1]}x{mask.shape[0]} does not "
                                                     f"match the sequence's {shape[1]}x{shape[0]}")
        labels = [(inst_id, class_id) for inst_id, class_id, _ in read_meta(Path(f"{stem}_meta.txt"))]
        for inst_id, class_id in labels:
            if not 1 <= class_id <= len(CATEGORIES):
                raise InputFileError(f"{stem}_meta.txt", f"class id {class_id} is not a NOCS class")
        return mask, labels


def _require(value, what: str, frame: Frame, sequence: Sequence):
    if value is None:
        raise InputFileError(sequence.name, f"frame {frame.index} has no {what}")
    return value


class NocsStage:
    """Where keyframes' NOCS maps come from: the sequence's ground truth (``predictor`` None) or
    the predictor; ``seconds`` adds up the predictor's time."""

    def __init__(self, config: RunConfig):
        self.predictor = None
        self.seconds = 0.0
        if not config.oracle_nocs:
            from mvrope.objects.nocs_predictor import NocsPredictor

            self.predictor = NocsPredictor.load(config.checkpoint)
            logger.info("NOCS predictor: %s", self.predictor.source)

    def nocs(self, frame: Frame, sequence: Sequence, mask: np.ndarray, ids, classes) -> np.ndarray:
        if self.predictor is None:
            return _require(frame.nocs, "ground-truth NOCS map", frame, sequence)
        t0 = time.perf_counter()
        nocs = self.predictor.predict(frame.color_rgb, mask, ids, classes)
        self.seconds += time.perf_counter() - t0
        return nocs


def _frame_labels(frame: Frame, sequence: Sequence, masks: "_MaskFolder | None", shape, stage: NocsStage):
    """(nocs, mask, instance ids, class ids, handle visibility) of a frame: labels from its ground
    truth or the mask folder, NOCS from ``stage``."""
    if masks is None:
        mask = _require(frame.mask, "instance mask", frame, sequence)
        ids = tuple(inst.inst_id for inst in frame.instances)
        classes = tuple(inst.class_id for inst in frame.instances)
        handles = tuple(bool(inst.handle_visible) for inst in frame.instances)
    else:
        mask, labels = masks.load(frame.index, shape)
        ids = tuple(i for i, _ in labels)
        classes = tuple(c for _, c in labels)
        handles = (True,) * len(labels)  # unknown without a predictor: the full rotation is used
    if mask.shape != tuple(shape):
        raise InputFileError(sequence.name, f"frame {frame.index}: mask {mask.shape} and depth {tuple(shape)} differ in size")
    return stage.nocs(frame, sequence, mask, ids, classes), mask, ids, classes, handles


def slam_keyframes(sequence: Sequence, config: RunConfig, stage: NocsStage | None = None,
                   progress: Callable[[int, int], None] | None = None) -> Iterator[tuple[Keyframe, Frame]]:
    """Keyframes from the dense SLAM (poses in the first keyframe's frame, metric depth, pose
    covariances); masks and NOCS maps as the config asks. ``progress(frame, n_frames)``."""
    from mvrope.slam.slam import SLAM_PROFILES, run_slam

    check_stages_available(config)
    stage = stage if stage is not None else NocsStage(config)
    masks = None if config.masks == "gt" else _MaskFolder(config.masks)
    result = run_slam(sequence, SLAM_PROFILES[config.slam_profile](), progress=progress, scale=config.scale)
    for event in result.events:
        logger.warning("SLAM: frame %d not integrated (%s: %s)", event.frame_index, event.reason, event.detail)
    for k, skf in enumerate(result.keyframes):
        frame = sequence.frame(skf.frame_index)
        depth = (_require(frame.depth_gt_m, "noiseless depth (depth_gt)", frame, sequence) if config.oracle_depth
                 else skf.depth_m)
        nocs, mask, ids, classes, handles = _frame_labels(frame, sequence, masks, depth.shape, stage)
        yield Keyframe(index=k, frame_index=skf.frame_index, timestamp_s=skf.timestamp_s,
                       T_world_cam=skf.T_world_cam, depth_m=depth, mask=mask, nocs=nocs, instance_ids=ids,
                       class_ids=classes, scores=(1.0,) * len(ids), handle_visible=handles,
                       covariance_rel=skf.covariance_rel), frame


def oracle_keyframes(sequence: Sequence, config: RunConfig,
                     stage: NocsStage | None = None) -> Iterator[tuple[Keyframe, Frame]]:
    """Keyframes built from the sequence's ground truth as the config asks (see the module docstring)."""
    check_stages_available(config)
    stage = stage if stage is not None else NocsStage(config)
    masks = None if config.masks == "gt" else _MaskFolder(config.masks)
    sigma2 = ORACLE_POSE_SIGMA ** 2
    for k, index in enumerate(keyframe_frame_indices(len(sequence), config.keyframe_every)):
        frame = sequence.frame(index)
        T_world_cam = _require(frame.T_world_cam, "ground-truth camera pose", frame, sequence)
        depth = (_require(frame.depth_gt_m, "noiseless depth (depth_gt)", frame, sequence) if config.oracle_depth
                 else _require(frame.depth_m, "sensor depth", frame, sequence))
        nocs, mask, ids, classes, handles = _frame_labels(frame, sequence, masks, depth.shape, stage)
        yield Keyframe(index=k, frame_index=index, timestamp_s=frame.timestamp_s, T_world_cam=T_world_cam,
                       depth_m=depth, mask=mask, nocs=nocs, instance_ids=ids, class_ids=classes,
                       scores=(1.0,) * len(ids), handle_visible=handles,
                       covariance_rel=None if k == 0 else np.eye(6) * sigma2), frame


def run(sequence: Sequence, config: RunConfig,
        progress: Callable[[int, int], None] | None = None) -> RunResult:
    """Run the pipeline on a sequence. ``progress(done, total)`` is called after each keyframe."""
    start = time.perf_counter()
    check_stages_available(config)
    stage = NocsStage(config)
    fusion = ObjectFusion(sequence.intrinsics, config.fusion, np.random.default_rng(config.seed))
    n_keyframes = len(keyframe_frame_indices(len(sequence), config.keyframe_every))
    frame_indices, timestamps, ground_truth, T_gt = [], [], [], []
    load_s = 0.0
    t_load = time.perf_counter()
    if config.oracle_poses:
        source = oracle_keyframes(sequence, config, stage)
    else:  # the SLAM reports progress over frames; the object stage's keyframes follow quickly
        source = slam_keyframes(sequence, config, stage, progress)
        progress = None
    for keyframe, frame in source:
        load_s += time.perf_counter() - t_load
        fusion.add_keyframe(keyframe)
        frame_indices.append(keyframe.frame_index)
        timestamps.append(keyframe.timestamp_s)
        ground_truth.append(tuple(frame.instances))
        T_gt.append(frame.T_world_cam)
        if progress is not None:
            progress(len(frame_indices), n_keyframes)
        t_load = time.perf_counter()
    fused = fusion.finish()
    timings = {"load": load_s - stage.seconds, "nocs": stage.seconds, **fused.timings_s,
               "total": time.perf_counter() - start}
    T_world_cam_gt = np.stack(T_gt) if T_gt and all(T is not None for T in T_gt) else None
    return RunResult(sequence_name=sequence.name, frame_indices=np.array(frame_indices, dtype=np.int64),
                     timestamps_s=np.array(timestamps, dtype=np.float64), T_world_cam=fused.T_world_cam,
                     objects=fused.objects, observations=fused.observations,
                     ground_truth=tuple(ground_truth), T_world_cam_gt=T_world_cam_gt, timings_s=timings,
                     config=config.to_dict())


def run_nocs_results(result: RunResult) -> list[NocsResult]:
    """One official-format NOCS result per keyframe of a run."""
    return nocs_results(result.T_world_cam, list(range(len(result.frame_indices))), result.objects,
                        result.observations, result.ground_truth)


# ------------------------------------------------------------------ evaluation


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


@dataclass(frozen=True)
class RunEvaluation:
    """metrics : the metrics.json dict; nocs : the NOCS mAP evaluation (None without ground truth)."""

    metrics: dict
    nocs: NocsEvaluation | None


def evaluate_run(result: RunResult, results: list[NocsResult]) -> RunEvaluation:
    """Score a run (see the module docstring); ``results`` are its per-keyframe NOCS results."""
    metrics: dict = {"sequence": result.sequence_name, "n_keyframes": int(len(result.frame_indices)),
                     "n_objects": len(result.objects), "seed": result.config.get("seed"),
                     "timings_s": dict(result.timings_s), "config": result.config}
    failures = Counter(o.failure for o in result.observations if o.failure is not None)
    metrics["observations"] = {"n": len(result.observations),
                               "n_posed": sum(o.has_pose for o in result.observations),
                               "failures": dict(failures)}
    has_gt = any(len(g) for g in result.ground_truth)
    nocs = None
    if has_gt:
        nocs = evaluate_nocs(results)
        summary = nocs.summary()
        present = [name for name, n in zip(CATEGORIES, nocs.n_gt) if n]
        # the official mean counts absent classes as 0; a small scene needs the mean over its own
        mean_present = {key: float(np.mean([summary["per_class"][c][key] for c in present]))
                        for key in summary["mean"]} if present else None
        metrics["nocs_map"] = dict(summary, mean_present_classes=mean_present, present_classes=present,
                                   iou_mode=nocs.iou_mode, n_images=nocs.n_images)
    T_align = np.eye(4)
    if result.T_world_cam_gt is not None and len(result.frame_indices) >= 2:
        align = "none" if result.config.get("oracle_poses") else "se3"
        try:
            metrics["trajectory"] = trajectory_metrics(result.T_world_cam_gt, result.T_world_cam, align).to_dict()
            if align != "none":
                aligned, _ = align_poses(result.T_world_cam, result.T_world_cam_gt, align)
                T_align = aligned[0] @ np.linalg.inv(result.T_world_cam[0])
        except ValueError as exc:
            logger.warning("no trajectory metrics: %s", exc)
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
    return RunEvaluation(metrics, nocs)
