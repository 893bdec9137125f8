"""The object stage of the pipeline: keyframes (poses, depth, masks, NOCS) -> fused objects.

Per keyframe (paper Sec. III-B, III-C): every segmented instance is registered alone
(RANSAC-Umeyama of its NOCS points to its back-projected depth, :mod:`.registration`), the
observations are associated with the object tracks (:mod:`.association`), and the incremental
pose graph (ISAM2, :mod:`.pose_graph`) takes the keyframe; its running object estimates feed the
3D re-identification of the association. :meth:`ObjectFusion.finish` solves the whole graph once
more in batch with the configured loss (GNC by default) and returns the fused objects.

:func:`nocs_results` turns a run into one official-format NOCS result per keyframe: the fused
objects seen in that keyframe, projected into it, as predictions; the frame's ground truth.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from mvrope.errors import ConfigError
from mvrope.geometry.camera import backproject_pixels
from mvrope.geometry.transforms import invert_transform
from mvrope.io.nocs_results import NocsResult, posed_ground_truth
from mvrope.objects.association import AssociationConfig, InstanceAssociator, mask_box_and_crop
from mvrope.objects.pose_graph import (CameraEdge, IncrementalPoseGraph, ObjectEdge, PoseGraphConfig,
                                       PoseGraphProblem, PoseGraphSolution, solve_pose_graph)
from mvrope.objects.registration import Registration, RegistrationConfig, register_nocs_to_depth
from mvrope.types import (CATEGORIES, SYMMETRIC_CATEGORIES, FrameInstance, Intrinsics, Keyframe,
                          ObjectEstimate, ObjectObservation)

logger = logging.getLogger(__name__)

EXTENT_QUANTILE = 0.99
"""Per view, an axis' NOCS extent is twice this quantile of |x| over the RANSAC inliers: the
extreme points of a surface, without the few wrong NOCS values that fall inside the 3D inlier
threshold. The object's extents are the largest over the views the pose graph kept (each view
sees part of the object), then scaled to the unit diagonal of the NOCS box."""


@dataclass(frozen=True)
class FusionConfig:
    """max_points : pixels per registration (a seeded random subset beyond that: 4,000 points fix a
    pose far below the sensor noise and keep registration at a few ms); incremental : run ISAM2
    as keyframes arrive (its estimates re-identify objects); otherwise only the final batch solve;
    min_views : fewest views an object needs, posed with its class, to be reported (1: all; on the
    cluttered preset with predicted masks 2 drops 16 of 62 objects, spurious instances of the
    segmenter, and one true object seen in one keyframe: the mAP hardly moves, see the README)."""

    registration: RegistrationConfig = field(default_factory=RegistrationConfig)
    association: AssociationConfig = field(default_factory=AssociationConfig)
    pose_graph: PoseGraphConfig = field(default_factory=PoseGraphConfig)
    max_points: int = 4000
    incremental: bool = True
    min_views: int = 1

    def __post_init__(self):
        if self.max_points < 4:
            raise ConfigError(f"fusion.max_points must be >= 4, got {self.max_points}")
        if self.min_views < 1:
            raise ConfigError(f"fusion.min_views must be >= 1, got {self.min_views}")


@dataclass(frozen=True)
class FusionResult:
    """keyframes : keyframe numbers in order; T_world_cam : (K, 4, 4) optimised keyframe poses;
    objects; observations (with track ids); solution : the batch pose graph's; timings_s."""

    keyframes: tuple[int, ...]
    T_world_cam: np.ndarray
    objects: tuple[ObjectEstimate, ...]
    observations: tuple[ObjectObservation, ...]
    solution: PoseGraphSolution
    timings_s: dict


def is_y_symmetric(class_id: int, handle_visible: bool) -> bool:
    """Rotation about y unobservable: bottle, bowl, can always, a mug when its handle does not show."""
    category = CATEGORIES[class_id - 1]
    return category in SYMMETRIC_CATEGORIES or (category == "mug" and not handle_visible)


def view_nocs_extents(nocs_points: np.ndarray, y_symmetric_category: bool) -> np.ndarray:
    """(3,) NOCS box extents seen in one view: 2 x the EXTENT_QUANTILE of |x| per axis."""
    ext = 2 * np.quantile(np.abs(nocs_points), EXTENT_QUANTILE, axis=0)
    if y_symmetric_category:
        ext[0] = ext[2] = max(ext[0], ext[2])
    return np.minimum(ext, 1.0)


def observe_instance(keyframe: Keyframe, position: int, K: np.ndarray, config: FusionConfig,
                     rng: np.random.Generator) -> ObjectObservation | None:
    """Register instance ``position`` of a keyframe; None when its mask is empty."""
    inst_id = keyframe.instance_ids[position]
    class_id = keyframe.class_ids[position]
    mask = keyframe.mask == inst_id
    box, crop = mask_box_and_crop(mask)
    rows, cols = np.nonzero(mask)
    n_pixels = int(rows.size)
    if n_pixels == 0:
        logger.debug("keyframe %d: instance %d has no pixels", keyframe.index, inst_id)
        return None
    common = dict(keyframe=keyframe.index, frame_index=keyframe.frame_index, source_id=int(inst_id),
                  class_id=int(class_id), score=float(keyframe.scores[position]),
                  y_symmetric=is_y_symmetric(class_id, keyframe.handle_visible[position]),
                  box_xyxy=box, mask_crop=crop, n_pixels=n_pixels)
    if n_pixels > config.max_points:
        pick = np.sort(rng.choice(n_pixels, size=config.max_points, replace=False))
        rows, cols = rows[pick], cols[pick]
    nocs = keyframe.nocs[rows, cols].astype(np.float64) - 0.5
    points = backproject_pixels(K, np.stack([cols, rows], axis=1), keyframe.depth_m[rows, cols])
    reg = register_nocs_to_depth(nocs, points, config.registration, rng)
    if not isinstance(reg, Registration):
        logger.info("keyframe %d (frame %d): %s instance %d: no pose (%s: %s)", keyframe.index,
                    keyframe.frame_index, CATEGORIES[class_id - 1], inst_id, reg.reason, reg.detail)
        return ObjectObservation(**common, failure=reg.reason)
    extents = view_nocs_extents(nocs[reg.inlier_mask], CATEGORIES[class_id - 1] in SYMMETRIC_CATEGORIES)
    return ObjectObservation(**common, T_cam_obj_sim3=reg.T_cam_obj_sim3,
                             covariance_pose3=reg.covariance_pose3_body(),
                             log_scale_variance=float(reg.covariance[6, 6]), nocs_extents=extents,
                             n_inliers=reg.n_inliers)


def observe_keyframe(keyframe: Keyframe, intrinsics: Intrinsics, config: FusionConfig,
                     rng: np.random.Generator) -> list[ObjectObservation]:
    """Single-view observations of every segmented instance of a keyframe (no track ids yet)."""
    K = intrinsics.K
    out = []
    for position in range(len(keyframe.instance_ids)):
        obs = observe_instance(keyframe, position, K, config, rng)
        if obs is not None:
            out.append(obs)
    return out


def object_edge(obs: ObjectObservation) -> ObjectEdge:
    """The pose-graph edge of an associated observation with a pose."""
    return ObjectEdge(camera=obs.keyframe, obj=obs.track_id, T_cam_obj=obs.T_cam_obj,
                      covariance=obs.covariance_pose3, log_scale=float(np.log(obs.scale_m)),
                      log_scale_variance=obs.log_scale_variance, y_symmetric=obs.y_symmetric)


class ObjectFusion:
    """Keyframes in, fused objects out: see the module docstring. ``rng`` seeds the RANSAC."""

    def __init__(self, intrinsics: Intrinsics, config: FusionConfig, rng: np.random.Generator):
        self.intrinsics = intrinsics
        self.config = config
        self._rng = rng
        self._associator = InstanceAssociator(config.association)
        self._incremental = IncrementalPoseGraph(config.pose_graph) if config.incremental else None
        self._T_world_cam: dict[int, np.ndarray] = {}
        self._camera_edges: list[CameraEdge] = []
        self._observations: list[ObjectObservation] = []
        self.timings_s = {"registration": 0.0, "association": 0.0, "pose_graph_incremental": 0.0,
                          "pose_graph_batch": 0.0}

    def add_keyframe(self, keyframe: Keyframe) -> list[ObjectObservation]:
        """Register, associate and add one keyframe; returns its observations with track ids."""
        if keyframe.index in self._T_world_cam:
            raise ValueError(f"keyframe {keyframe.index} was already added")
        t0 = time.perf_counter()
        observations = observe_keyframe(keyframe, self.intrinsics, self.config, self._rng)
        t1 = time.perf_counter()
        observations = self._associator.associate(keyframe.index, keyframe.T_world_cam, observations)
        t2 = time.perf_counter()
        edge = None
        if self._T_world_cam:
            prev = max(self._T_world_cam)
            edge = CameraEdge(prev, keyframe.index,
                              invert_transform(self._T_world_cam[prev]) @ keyframe.T_world_cam,
                              keyframe.covariance_rel)
            self._camera_edges.append(edge)
        self._T_world_cam[keyframe.index] = np.array(keyframe.T_world_cam, dtype=np.float64)
        self._observations.extend(observations)
        if self._incremental is not None:
            edges = [object_edge(o) for o in observations if self._is_edge(o)]
            try:
                self._incremental.add_keyframe(keyframe.index, keyframe.T_world_cam, edge, edges)
            except RuntimeError as exc:  # gtsam's indeterminant system: keep going with the batch solve
                logger.warning("keyframe %d: incremental pose graph stopped (%s); the batch solve remains",
                               keyframe.index, " ".join(str(exc).split())[:200])
                self._incremental = None
                edges = []
            for e in edges:
                T_world_obj, log_s = self._incremental.object_pose(e.obj)
                self._associator.set_track_estimate(e.obj, T_world_obj[:3, 3], float(np.exp(log_s)))
        t3 = time.perf_counter()
        self.timings_s["registration"] += t1 - t0
        self.timings_s["association"] += t2 - t1
        self.timings_s["pose_graph_incremental"] += t3 - t2
        return observations

    @property
    def observations(self) -> tuple[ObjectObservation, ...]:
        return tuple(self._observations)

    def track_class(self, track_id: int) -> int:
        """The class id its views vote for so far (:attr:`mvrope.objects.association.Track.class_id`)."""
        return self._associator.tracks[track_id].class_id

    def _is_edge(self, obs: ObjectObservation) -> bool:
        """A posed view is a pose-graph edge when it was registered with its track's class: a view
        labelled otherwise was fitted to another category's canonical shape."""
        return obs.has_pose and obs.class_id == self.track_class(obs.track_id)

    def problem(self) -> PoseGraphProblem:
        """The batch pose-graph problem of everything added so far."""
        edges = tuple(object_edge(o) for o in self._observations if self._is_edge(o))
        return PoseGraphProblem(dict(self._T_world_cam), tuple(self._camera_edges), edges)

    def finish(self) -> FusionResult:
        """Batch-solve the pose graph with the configured loss and return the fused objects."""
        t0 = time.perf_counter()
        problem = self.problem()
        solution = solve_pose_graph(problem, self.config.pose_graph)
        self.timings_s["pose_graph_batch"] += time.perf_counter() - t0
        posed = [o for o in self._observations if self._is_edge(o)]
        objects = []
        for track_id in sorted({o.track_id for o in self._observations}):
            views = [o for o in self._observations if o.track_id == track_id]
            class_id = self.track_class(track_id)
            if track_id not in solution.T_world_obj:
                logger.info("object %d (%s): none of its %d views gave a pose", track_id,
                            CATEGORIES[class_id - 1], len(views))
                continue
            kept = [o for o, inlier in zip(posed, solution.edge_inlier) if o.track_id == track_id and inlier]
            all_posed = [o for o in posed if o.track_id == track_id]
            if len(all_posed) < self.config.min_views:
                logger.info("object %d (%s): %d posed view(s) of its class (of %d), fewer than %d: not reported",
                            track_id, CATEGORIES[class_id - 1], len(all_posed), len(views), self.config.min_views)
                continue
            extents = np.max(np.stack([o.nocs_extents for o in (kept or all_posed)]), axis=0)
            extents = extents / np.linalg.norm(extents)
            objects.append(ObjectEstimate(
                object_id=track_id, class_id=class_id, T_world_obj=solution.T_world_obj[track_id],
                scale_m=float(np.exp(solution.log_scale[track_id])), nocs_extents=extents,
                y_symmetric=all(o.y_symmetric for o in all_posed), n_views=len(all_posed),
                n_inlier_views=len(kept), covariance=solution.covariance.get(track_id),
                # views labelled with another class count against the object's confidence
                score=float(sum(o.score for o in views if o.class_id == class_id) / len(views))))
        keyframes = tuple(sorted(self._T_world_cam))
        T = np.stack([solution.T_world_cam[k] for k in keyframes]) if keyframes else np.zeros((0, 4, 4))
        return FusionResult(keyframes, T, tuple(objects), tuple(self._observations), solution,
                            dict(self.timings_s))


def keyframe_nocs_result(ground_truth: Sequence[FrameInstance], class_ids, T_cam_obj_sim3, nocs_extents,
                         scores) -> NocsResult:
    """One keyframe's official-format NOCS result: predictions (class ids, (N, 4, 4) Sim(3) poses in
    the camera frame, (N, 3) NOCS extents, scores) against the frame's instances that carry a pose."""
    gts = posed_ground_truth(ground_truth)
    pred_RTs = np.array(T_cam_obj_sim3, dtype=np.float64).reshape(-1, 4, 4)
    pred_RTs[:, 3] = [0.0, 0.0, 0.0, 1.0]  # exact, as the official evaluation asserts
    return NocsResult(
        gt_class_ids=np.array([g.class_id for g in gts], dtype=np.int64),
        gt_RTs=np.array([g.T_cam_obj_sim3 for g in gts], dtype=np.float64).reshape(-1, 4, 4),
        gt_scales=np.array([g.nocs_extents for g in gts], dtype=np.float64).reshape(-1, 3),
        gt_handle_visibility=np.array([g.handle_visible for g in gts], dtype=bool),
        pred_class_ids=np.array(class_ids, dtype=np.int64), pred_RTs=pred_RTs,
        pred_scales=np.array(nocs_extents, dtype=np.float64).reshape(-1, 3),
        pred_scores=np.array(scores, dtype=np.float64))


def nocs_results(T_world_cam: np.ndarray, keyframes: Sequence[int], objects: Sequence[ObjectEstimate],
                 observations: Sequence[ObjectObservation],
                 ground_truth: Sequence[Sequence[FrameInstance]]) -> list[NocsResult]:
    """One official-format NOCS result per keyframe (in ``keyframes`` order).

    Predictions: each fused object observed (segmented) in that keyframe, as
    ``T_cam_world @ T_world_obj_sim3`` with its NOCS extents and its mean segmentation score.
    Ground truth: the frame's instances that carry a pose."""
    by_id = {o.object_id: o for o in objects}
    out = []
    for position, k in enumerate(keyframes):
        T_cam_world = invert_transform(T_world_cam[position])
        seen = sorted({o.track_id for o in observations if o.keyframe == k and o.track_id in by_id})
        preds = [by_id[t] for t in seen]
        out.append(keyframe_nocs_result(ground_truth[position], [p.class_id for p in preds],
                                        [T_cam_world @ p.T_world_obj_sim3 for p in preds],
                                        [p.nocs_extents for p in preds], [p.score for p in preds]))
    return out
