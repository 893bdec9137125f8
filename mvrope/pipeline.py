"""The MV-ROPE pipeline: ``run(sequence, config) -> RunResult``, its stages in order.

Stages in order (../shared/DESIGN.md, "The two flows"): keyframes with poses and metric depth
(the SLAM), masks and NOCS maps (the segmentation and the NOCS predictor), then the object stage
(:mod:`mvrope.objects.fusion`: registration, association, pose graph). Each input stage can be
replaced by the sequence's ground truth (``--oracle poses``, ``--oracle depth``, ``--oracle
nocs``, ``--masks gt``), so the object stage is scored alone. Masks come from the sequence
(``gt``), a folder the user's segmenter wrote, or the predictor's segmentation head
(``predicted``); ``auto`` takes the sequence's where it has them and predicts them where not. Without ``oracle_poses`` the
dense SLAM (:mod:`mvrope.slam`) gives the keyframes, with the scale factor ``scale`` ("depth",
"stereo" or "imu"). Without ``oracle_nocs`` the NOCS predictor
(:mod:`mvrope.objects.nocs_predictor`, the shipped checkpoint or ``checkpoint``) predicts each
keyframe's NOCS map from its colour image and masks. Without ``oracle_depth`` the oracle path's depth is the sequence's sensor
depth (noisy) and the SLAM's is its own metric depth.

Timings (s) per stage: "load" (reading frames, masks), "slam", "nocs" (the predictor), then the
object stage's. Scoring is :func:`mvrope.eval.run_evaluation.evaluate_run`.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from dataclasses import dataclass, field
from typing import Callable, Iterator

import numpy as np

from mvrope.errors import ConfigError, InputFileError
from mvrope.eval.depth_errors import ObjectDepthErrors
from mvrope.io.mask_folder import MaskFolder
from mvrope.io.nocs_results import NocsResult
from mvrope.objects.fusion import FusionConfig, ObjectFusion, nocs_results
from mvrope.types import Frame, Keyframe, RunResult, Sequence

logger = logging.getLogger(__name__)

ORACLE_POSE_SIGMA = 1e-6
"""Sigma (rad and m) of the camera-camera edges between ground-truth poses: they are exact to
round-off; the sigma only has to be far below the object edges' so those do not move the cameras."""


SCALE_SOURCES: tuple[str, ...] = ("depth", "stereo", "imu")
BUILT_SCALE_SOURCES: tuple[str, ...] = ("depth", "stereo", "imu")


class StageUnavailableError(ConfigError):
    """A pipeline stage that is not built yet was asked for."""


@dataclass(frozen=True)
class RunConfig:
    """oracle_poses / oracle_depth / oracle_nocs : take keyframe poses, depth (noiseless), NOCS
    maps from the ground truth; masks : "auto" (the sequence's where it has them, else
    "predicted"), "gt" (the sequence's instance masks and labels), "predicted" (the NOCS
    checkpoint's segmentation head, cut by depth edges) or a folder with NNNN_mask.png and
    NNNN_meta.txt per frame (the sequence-folder layout); keyframe_every :
    every N-th frame is a keyframe under oracle_poses (the SLAM chooses its own); scale : the
    SLAM's scale factor ("depth", "stereo" or "imu"); slam_profile : "accurate" or "fast"
    (mvrope.slam.slam.SLAM_PROFILES); checkpoint : the NOCS predictor's checkpoint file (None:
    the shipped one; unused with oracle_nocs); seed : seeds all randomness."""

    oracle_poses: bool = False
    oracle_depth: bool = False
    oracle_nocs: bool = False
    masks: str = "auto"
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


def _require(value, what: str, frame: Frame, sequence: Sequence):
    if value is None:
        raise InputFileError(sequence.name, f"frame {frame.index} has no {what}")
    return value


MASK_SOURCES: tuple[str, ...] = ("auto", "gt", "predicted")
"""RunConfig.masks values other than a folder path."""


@dataclass(frozen=True)
class FrameLabels:
    """What the mask and NOCS stages give a keyframe: nocs (H, W, 3) in [0, 1], NaN off the
    instances; mask (H, W) uint8 (255 = background); per instance: ids, class ids, handle
    visibility, segmentation scores."""

    nocs: np.ndarray
    mask: np.ndarray
    instance_ids: tuple[int, ...]
    class_ids: tuple[int, ...]
    handle_visible: tuple[bool, ...]
    scores: tuple[float, ...]


def resolve_mask_source(config: RunConfig, sequence: Sequence) -> str:
    """The config's mask source for this sequence: "auto" becomes "gt" when the sequence's first
    frame has an instance mask, "predicted" otherwise (logged); others are returned as they are."""
    if config.masks != "auto":
        return config.masks
    has_masks = len(sequence) > 0 and sequence.frame(0).mask is not None
    if not has_masks:
        logger.info("%s has no instance masks: the predictor's segmentation head makes them", sequence.name)
    return "gt" if has_masks else "predicted"


class NocsStage:
    """Where keyframes' masks and NOCS maps come from: masks from the sequence, a folder or the
    predictor's segmentation head (``mask_source``); NOCS from the ground truth (``oracle_nocs``)
    or the predictor. ``seconds`` adds up the predictor's time. A mask folder is checked against
    ``sequence`` (its frame count and image size) before anything runs."""

    def __init__(self, config: RunConfig, mask_source: str = "gt", sequence: Sequence | None = None):
        self.predictor = None
        self.seconds = 0.0
        self.oracle_nocs = config.oracle_nocs
        self.mask_source = mask_source
        self.masks = None
        if mask_source not in MASK_SOURCES:
            shape = None if sequence is None else (sequence.intrinsics.height, sequence.intrinsics.width)
            self.masks = MaskFolder(mask_source, None if sequence is None else len(sequence), shape)
        if not config.oracle_nocs or mask_source == "predicted":
            from mvrope.objects.nocs_predictor import NocsPredictor

            self.predictor = NocsPredictor.load(config.checkpoint)
            logger.info("NOCS predictor: %s", self.predictor.source)
            if mask_source == "predicted" and not self.predictor.can_segment:
                raise InputFileError(self.predictor.source, "this checkpoint has no segmentation head, so it cannot "
                                                            "make masks: give them with --masks DIR")

    def labels(self, frame: Frame, sequence: Sequence, depth: np.ndarray) -> FrameLabels:
        """Masks, labels and NOCS of a keyframe; ``depth`` (H, W, m) is the keyframe's (it cuts
        predicted instances at depth edges)."""
        shape = depth.shape
        if self.mask_source == "predicted":
            t0 = time.perf_counter()
            instances, nocs = self.predictor.segment_and_predict(frame.color_rgb, depth)
            self.seconds += time.perf_counter() - t0
            if self.oracle_nocs:
                nocs = np.where((instances.mask != 255)[..., None],
                                _require(frame.nocs, "ground-truth NOCS map", frame, sequence), np.nan).astype(np.float32)
            return FrameLabels(nocs, instances.mask, instances.instance_ids, instances.class_ids,
                               (True,) * len(instances.instance_ids), instances.scores)
        if self.masks is None:
            mask = _require(frame.mask, "instance mask", frame, sequence)
            ids = tuple(inst.inst_id for inst in frame.instances)
            classes = tuple(inst.class_id for inst in frame.instances)
            handles = tuple(bool(inst.handle_visible) for inst in frame.instances)
        else:
            mask, labels = self.masks.load(frame.index, shape)
            ids = tuple(i for i, _ in labels)
            classes = tuple(c for _, c in labels)
            handles = (True,) * len(labels)  # unknown without a predictor: the full rotation is used
        if mask.shape != tuple(shape):
            raise InputFileError(sequence.name, f"frame {frame.index}: mask {mask.shape} and depth {tuple(shape)} differ in size")
        return FrameLabels(self.nocs(frame, sequence, mask, ids, classes), mask, ids, classes, handles, (1.0,) * len(ids))

    def nocs(self, frame: Frame, sequence: Sequence, mask: np.ndarray, ids, classes) -> np.ndarray:
        if self.oracle_nocs:
            return _require(frame.nocs, "ground-truth NOCS map", frame, sequence)
        t0 = time.perf_counter()
        nocs = self.predictor.predict(frame.color_rgb, mask, ids, classes)
        self.seconds += time.perf_counter() - t0
        return nocs


def run_slam_stage(sequence: Sequence, config: RunConfig, progress: Callable[[int, int], None] | None = None):
    """The dense SLAM over the sequence with the config's scale factor and profile (a
    :class:`mvrope.slam.slam.SlamResult`); frames it could not integrate are logged."""
    from mvrope.slam.slam import SLAM_PROFILES, run_slam

    check_stages_available(config)
    result = run_slam(sequence, SLAM_PROFILES[config.slam_profile](), progress=progress, scale=config.scale)
    for event in result.events:
        logger.warning("SLAM: frame %d not integrated (%s: %s)", event.frame_index, event.reason, event.detail)
    return result


def keyframe_parts(config: RunConfig) -> frozenset[str]:
    """The frame parts (mvrope.types.FRAME_PARTS) the object stage reads of a keyframe: its
    ground truth (instances, pose, mask and noiseless depth, for scoring and the depth errors),
    the NOCS map with oracle_nocs, the sensor depth on the oracle-pose path; never the right image."""
    parts = {"instances", "T_world_cam", "mask", "depth_gt_m"}
    if config.oracle_nocs:
        parts.add("nocs")
    if config.oracle_poses and not config.oracle_depth:
        parts.add("depth_m")
    return frozenset(parts)


def slam_keyframes(sequence: Sequence, config: RunConfig, slam,
                   stage: NocsStage | None = None) -> Iterator[tuple[Keyframe, Frame]]:
    """Keyframes from a result of :func:`run_slam_stage` (poses in the first keyframe's frame,
    metric depth, pose covariances); masks and NOCS maps as the config asks."""
    stage = stage if stage is not None else NocsStage(config, resolve_mask_source(config, sequence), sequence)
    parts = keyframe_parts(config)
    # read here, not one ahead on a second thread: that thread's numpy work slowed registration
    # by as much as the read took (measured: 2.1 s both ways for the 150-frame orbit's object stage)
    for k, skf in enumerate(slam.keyframes):
        frame = sequence.frame(skf.frame_index, parts)
        depth = (_require(frame.depth_gt_m, "noiseless depth (depth_gt)", frame, sequence) if config.oracle_depth
                 else skf.depth_m)
        labels = stage.labels(frame, sequence, depth)
        yield Keyframe(index=k, frame_index=skf.frame_index, timestamp_s=skf.timestamp_s,
                       T_world_cam=skf.T_world_cam, depth_m=depth, mask=labels.mask, nocs=labels.nocs,
                       instance_ids=labels.instance_ids, class_ids=labels.class_ids, scores=labels.scores,
                       handle_visible=labels.handle_visible, covariance_rel=skf.covariance_rel), frame


def oracle_keyframes(sequence: Sequence, config: RunConfig,
                     stage: NocsStage | None = None) -> Iterator[tuple[Keyframe, Frame]]:
    """Keyframes built from the sequence's ground truth as the config asks (see the module docstring)."""
    check_stages_available(config)
    stage = stage if stage is not None else NocsStage(config, resolve_mask_source(config, sequence), sequence)
    sigma2 = ORACLE_POSE_SIGMA ** 2
    parts = keyframe_parts(config)
    for k, index in enumerate(keyframe_frame_indices(len(sequence), config.keyframe_every)):
        frame = sequence.frame(index, parts)
        T_world_cam = _require(frame.T_world_cam, "ground-truth camera pose", frame, sequence)
        depth = (_require(frame.depth_gt_m, "noiseless depth (depth_gt)", frame, sequence) if config.oracle_depth
                 else _require(frame.depth_m, "sensor depth", frame, sequence))
        labels = stage.labels(frame, sequence, depth)
        yield Keyframe(index=k, frame_index=index, timestamp_s=frame.timestamp_s, T_world_cam=T_world_cam,
                       depth_m=depth, mask=labels.mask, nocs=labels.nocs, instance_ids=labels.instance_ids,
                       class_ids=labels.class_ids, scores=labels.scores, handle_visible=labels.handle_visible,
                       covariance_rel=None if k == 0 else np.eye(6) * sigma2), frame


def run(sequence: Sequence, config: RunConfig,
        progress: Callable[[int, int], None] | None = None,
        on_keyframe: Callable[[Keyframe, Frame], None] | None = None) -> RunResult:
    """Run the pipeline on a sequence. ``progress(done, total)`` is called after each keyframe,
    ``on_keyframe(keyframe, frame)`` after each keyframe has been fused (a live viewer's hook)."""
    start = time.perf_counter()
    check_stages_available(config)
    stage = NocsStage(config, resolve_mask_source(config, sequence), sequence)
    fusion = ObjectFusion(sequence.intrinsics, config.fusion, np.random.default_rng(config.seed))
    n_keyframes = len(keyframe_frame_indices(len(sequence), config.keyframe_every))
    frame_indices, timestamps, ground_truth, T_gt = [], [], [], []
    load_s = slam_s = 0.0
    slam_report = None
    if config.oracle_poses:
        source = oracle_keyframes(sequence, config, stage)
    else:  # the SLAM reports progress over frames; the object stage's keyframes follow quickly
        t_slam = time.perf_counter()
        slam = run_slam_stage(sequence, config, progress)
        slam_s = time.perf_counter() - t_slam
        slam_report = {"n_frames": slam.n_frames, "n_keyframes": len(slam.keyframes),
                       "frames_not_integrated": [e.frame_index for e in slam.events],
                       "n_loop_edges": len(slam.loop_edges), "scale_sigma_rel": slam.scale_sigma_rel,
                       "timings_s": dict(slam.timings_s)}
        if slam.imu_time_offset is not None:  # the camera-IMU clock offset the SLAM measured (s)
            slam_report["imu_time_offset"] = {"offset_s": slam.imu_time_offset.offset_s,
                                              "sigma_s": slam.imu_time_offset.sigma_s,
                                              "applied": slam.imu_time_offset.significant}
        source = slam_keyframes(sequence, config, slam, stage)
        progress = None
    depth_errors = ObjectDepthErrors()
    t_load = time.perf_counter()
    for keyframe, frame in source:
        load_s += time.perf_counter() - t_load
        if slam_report is not None and frame.depth_gt_m is not None and frame.mask is not None:
            depth_errors.add(keyframe.depth_m, frame.depth_gt_m, frame.mask)
        fusion.add_keyframe(keyframe)
        if on_keyframe is not None:
            on_keyframe(keyframe, frame)
        frame_indices.append(keyframe.frame_index)
        timestamps.append(keyframe.timestamp_s)
        ground_truth.append(tuple(frame.instances))
        T_gt.append(frame.T_world_cam)
        if progress is not None:
            progress(len(frame_indices), n_keyframes)
        t_load = time.perf_counter()
    fused = fusion.finish()
    if slam_report is not None:
        slam_report["object_depth_error"] = depth_errors.summary()
    timings = {"load": load_s - stage.seconds, "slam": slam_s, "nocs": stage.seconds, **fused.timings_s,
               "total": time.perf_counter() - start}
    T_world_cam_gt = np.stack(T_gt) if T_gt and all(T is not None for T in T_gt) else None
    return RunResult(sequence_name=sequence.name, frame_indices=np.array(frame_indices, dtype=np.int64),
                     timestamps_s=np.array(timestamps, dtype=np.float64), T_world_cam=fused.T_world_cam,
                     objects=fused.objects, observations=fused.observations,
                     ground_truth=tuple(ground_truth), T_world_cam_gt=T_world_cam_gt, timings_s=timings,
                     config={**config.to_dict(), "masks_used": stage.mask_source}, slam=slam_report)


def run_nocs_results(result: RunResult) -> list[NocsResult]:
    """One official-format NOCS result per keyframe of a run."""
    return nocs_results(result.T_world_cam, list(range(len(result.frame_indices))), result.objects,
                        result.observations, result.ground_truth)


