"""Incremental dense SLAM with the depth scale factor: frames in one at a time, keyframes out.

Per frame: flow from the last keyframe (DIS, predicted from the previous frame's flow), the
motion filter and the tracking-loss check (:mod:`mvrope.slam.keyframes`). Per new keyframe: a
motion-only BA for its initial pose, its inverse depth from the sensor prior (holes filled from
the previous keyframe's map), flow edges to its neighbours and co-visible keyframes
(:mod:`mvrope.slam.frame_graph`), each measured by DIS around the flow the current estimate
predicts, then a local dense BA over the window (:mod:`mvrope.slam.dense_ba`). A keyframe whose
edges the BA cannot explain is dropped and reported. :meth:`DenseSlam.finish` first links the
keyframes whose views overlap but that the window never linked (loop edges, as DROID-SLAM's
backend rebuilds its graph: :func:`mvrope.slam.frame_graph.loop_edges`), then runs a global BA
over all keyframes and edges and returns poses, metric depth and pose covariances.

With the IMU as the scale factor the SLAM starts monocular (scale pinned loosely by a weak
inverse-depth prior on the first keyframe), aligns the keyframes with the IMU once enough of
them exist (:mod:`mvrope.slam.imu_alignment`: scale, gravity, velocities, gyroscope bias),
rescales the map, and from then on every BA carries the preintegrated IMU terms between
consecutive keyframes (:mod:`mvrope.slam.scale_imu`) and the IMU predicts each new keyframe's pose
(DenseSlam's IMU methods: :mod:`mvrope.slam.slam_imu`). The configuration and result types are in
:mod:`mvrope.slam.slam_types`, the per-keyframe output depth and covariance in
:mod:`mvrope.slam.slam_output`; all are importable from here.
"""

from __future__ import annotations

import logging
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace

import numpy as np

from mvrope.slam.dense_ba import BAProblem, bundle_adjust, reproject
from mvrope.io.frame_prefetch import prefetched_frames
from mvrope.slam.flow import DIS_PRESETS, DisFlowEstimator, FlowEstimator, induced_flow, pixel_confidence, pool_flow, \
    texture_weight, to_gray
from mvrope.slam.frame_graph import frame_distance, loop_distance_matrix, loop_edges, new_keyframe_neighbours
from mvrope.slam.grid import FlowView
from mvrope.slam.imu_preintegration import ImuNoise
from mvrope.slam.imu_static import StaticGyroBias
from mvrope.slam.keyframes import CONFIDENT, motion_decision
from mvrope.slam.scale_depth import DepthPrior, depth_prior
from mvrope.slam.scale_imu import GyroTerms, ImuTerms
from mvrope.slam.motion_model import constant_velocity_pose
from mvrope.slam.scale_stereo import stereo_keyframe
from mvrope.slam.slam_imu import ImuCoupling
from mvrope.slam.slam_output import output_depth, relative_covariance
from mvrope.slam.slam_types import (COVARIANCE_INFLATION, LOST_BA, LOST_MATCHES, LOST_TEXTURE, SLAM_PROFILES,
                                    ImuInitializationError, ImuSlamConfig, SlamConfig, SlamKeyframe, SlamResult,
                                    TrackingEvent)
from mvrope.slam.two_view_depth import TwoViewGeometryError, choose_partners, fuse_two_view_depths, two_view_depth
from mvrope.types import ImuSamples, Intrinsics

logger = logging.getLogger(__name__)

__all__ = ["DenseSlam", "run_slam", "slam_for_sequence", "add_sequence_frame", "FRAME_PARTS", "SlamConfig",
           "ImuSlamConfig", "SLAM_PROFILES", "SlamKeyframe", "SlamResult",
           "TrackingEvent", "ImuInitializationError", "LOST_TEXTURE", "LOST_MATCHES", "LOST_BA",
           "COVARIANCE_INFLATION"]

TWO_VIEW_THREADS = 2
"""Threads for the monocular keyframes' two-view depth in finish (the project's 2-core target)."""
MIN_CONFIDENCE_MASS = 0.02
"""A new keyframe's edges need a confidence mass (their flow weights' mean over all their cells) of
0.02, as much as 2 % of the cells fully confident, to be judged at all. Measured on the demo scene:
0.13-0.18 with the ideal camera, 0.05-0.10 with the D435 preset (motion blur lowers the texture
term, sensor noise the photometric and consistency terms)."""

class _Keyframe:
    """Mutable state of one keyframe inside the SLAM."""

    def __init__(self, frame_index, timestamp_s, rgb, flow_rgb, track_gray, depth_m, prior, T_cam_world, inv_depth,
                 stereo=None):
        self.stereo = stereo  # (target (M, 2), weight (M,)) in the right image, or None
        self.frame_index = frame_index
        self.timestamp_s = timestamp_s
        self.rgb = rgb
        self.shape = rgb.shape[:2]
        self.flow_rgb = flow_rgb    # the image the flow is measured on (FlowView)
        self.flow_gray = to_gray(flow_rgb)
        self.track_gray = track_gray  # the image frames are tracked against (the track view)
        self.depth_m = depth_m
        self.prior = prior
        self.T_cam_world = T_cam_world
        self.inv_depth = inv_depth  # (M,)
        self.velocity = None  # (3,) m/s IMU velocity, navigation frame (IMU mode, once aligned)
        self.bias = None      # (6,) IMU bias (accel m/s^2, gyro rad/s)


class DenseSlam(ImuCoupling):
    """The incremental front end (see the module docstring)."""

    def __init__(self, intrinsics: Intrinsics, config: SlamConfig = SlamConfig(),
                 flow: FlowEstimator | None = None, T_left_right: np.ndarray | None = None,
                 imu: ImuSamples | None = None, T_cam_imu: np.ndarray | None = None,
                 imu_noise: ImuNoise | None = None):
        """T_left_right : (4, 4) right-to-left extrinsic of a rectified stereo pair (same
        intrinsics): then frames bring right images and the stereo factor sets the scale.
        imu, T_cam_imu (4, 4) IMU-to-camera, imu_noise : the IMU sets the scale instead (frames
        bring colour only)."""
        if imu is not None and (T_cam_imu is None or T_left_right is not None):
            raise ValueError("DenseSlam with an IMU needs T_cam_imu and no stereo extrinsic")
        self.imu = imu
        self.T_cam_imu = None if T_cam_imu is None else np.asarray(T_cam_imu, dtype=np.float64)
        self.imu_noise = imu_noise if imu_noise is not None else ImuNoise()
        self.R_nav_world = None  # set by the visual-inertial alignment
        self._imu_reason = ""
        self.imu_time_offset = None  # TimeOffsetEstimate, measured at the alignment
        self._refine_at_s: list[float] = []
        self._pims: dict[tuple[int, int], object] = {}
        self.intrinsics = intrinsics
        self.T_right_left = None if T_left_right is None else np.linalg.inv(T_left_right)
        self.grid = config.grid_for(intrinsics)
        flow_ds, track_ds, stereo_ds = config.downsampling_for(intrinsics)
        self.view = FlowView.for_grid(intrinsics, self.grid, flow_ds)
        self.track_view = FlowView.for_grid(intrinsics, self.grid, track_ds)
        self.stereo_view = FlowView.for_grid(intrinsics, self.grid, stereo_ds)
        self.config = config
        self._motion_config = config.motion if imu is None or config.motion.max_interval_s is not None \
            else replace(config.motion, max_interval_s=config.imu.max_keyframe_interval_s)
        self.flow = flow if flow is not None else DisFlowEstimator(track_preset=DIS_PRESETS[config.track_flow_preset])
        self.kfs: list[_Keyframe] = []
        self.edges: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}
        self.events: list[TrackingEvent] = []
        self._track_flow = None
        self._still_until, self._still_done = None, False  # the still start (IMU mode)
        self.static_gyro_bias: StaticGyroBias | None = None
        self._n_frames = 0
        self.passes_skipped = 0
        self.loop_edges: list[tuple[int, int]] = []
        # seconds per step: "track" (per-frame flow and motion filter), "flow" (keyframe edges),
        # "stereo" (the stereo pair's matching), "two_view_depth" (the IMU mode's output depth),
        # "ba" / "final_ba" (local and motion-only / global BA, all in), "ba_linearize" /
        # "ba_solve" / "ba_cost" (their parts, over every BA), "loop_search", "output_depth", "imu"
        self.timings = {"track": 0.0, "flow": 0.0, "stereo": 0.0, "two_view_depth": 0.0, "ba": 0.0, "final_ba": 0.0,
                        "ba_linearize": 0.0, "ba_solve": 0.0, "ba_cost": 0.0, "loop_search": 0.0,
                        "output_depth": 0.0, "imu": 0.0}

    @property
    def imu_aligned(self) -> bool:
        return self.R_nav_world is not None

    # ---------------------------------------------------------------- frames in
    def add_frame(self, frame_index: int, timestamp_s: float, rgb: np.ndarray,
                  depth_m: np.ndarray | None = None, right_rgb: np.ndarray | None = None) -> TrackingEvent | None:
        """Feed one frame (RGB (H, W, 3) uint8; sensor depth (H, W) m, 0 = none, for the depth
        factor; the right image for the stereo factor). Returns a TrackingEvent when the frame
        could not be integrated, else None."""
        self._n_frames += 1
        t0 = time.perf_counter()
        gray = self.track_view.image(to_gray(rgb))
        if not self.kfs:
            if texture_weight(gray, self.track_view.grid).mean() < self.config.min_texture_fraction:
                return self._lost(frame_index, LOST_TEXTURE, "first frame has no texture")
            prior, stereo, init, depth_m = self._measurements(rgb, depth_m, right_rgb)
            d = self._fill(init, None, None)
            self.kfs.append(_Keyframe(frame_index, timestamp_s, rgb, self.view.image(rgb), gray, depth_m, prior,
                                      np.eye(4), d, stereo))
            return None
        kf = self.kfs[-1]
        tex = texture_weight(gray, self.track_view.grid)
        if np.mean(tex > 0.5) < self.config.min_texture_fraction:
            return self._lost(frame_index, LOST_TEXTURE, f"textured cells {np.mean(tex > 0.5):.2f}")
        flow = self.flow.flow(kf.track_gray, gray, self._track_flow)
        conf = pixel_confidence(kf.track_gray, gray, flow, None)
        decision = motion_decision(flow, conf, self.track_view.grid.factor, self._motion_config,
                                   timestamp_s - kf.timestamp_s)
        self.timings["track"] += time.perf_counter() - t0
        if decision.lost:
            return self._lost(frame_index, LOST_MATCHES, f"matched pixels {decision.match_fraction:.2f}")
        if self.imu is not None and len(self.kfs) == 1 and not self._still_done:
            self._note_stillness(timestamp_s, decision.mean_flow_grid_px * self.grid.factor)
        self._track_flow = flow
        if decision.is_keyframe:
            return self._add_keyframe(frame_index, timestamp_s, rgb, gray, depth_m, right_rgb, flow, conf)
        return None

    def _measurements(self, rgb, depth_m, right_rgb):
        """(depth prior, stereo edge or None, initial inverse depth (M,), 0 = unknown, full-resolution
        depth (H, W) m or None: the sensor's, or the stereo pair's) of a new keyframe."""
        if self.imu is not None:
            zero = np.zeros((self.grid.h, self.grid.w))
            if not self.kfs:  # the monocular gauge: unit inverse depth, weakly
                gauge = DepthPrior(np.ones_like(zero), np.full_like(zero, self.config.imu.mono_gauge_info))
                return gauge, None, gauge.inv_depth.reshape(-1), depth_m
            return DepthPrior(zero, zero), None, zero.reshape(-1), depth_m
        if self.T_right_left is None:
            if depth_m is None:
                raise ValueError("DenseSlam without a stereo extrinsic needs sensor depth")
            prior = depth_prior(depth_m, self.grid, self.config.depth)
            return prior, None, prior.inv_depth.reshape(-1), depth_m
        if right_rgb is None:
            raise ValueError("DenseSlam with a stereo extrinsic needs the right image")
        t0 = time.perf_counter()
        sv = self.stereo_view
        st = stereo_keyframe(sv.image(rgb), sv.image(right_rgb), sv.K, sv.grid, self.T_right_left, self.config.depth)
        self.timings["stereo"] += time.perf_counter() - t0
        zero = np.zeros((self.grid.h, self.grid.w))
        depth = sv.full_depth(st.depth_m, *rgb.shape[:2])
        return DepthPrior(zero, zero), (st.target_uv, st.weight), st.inv_depth, depth

    def _lost(self, frame_index, reason, detail) -> TrackingEvent:
        event = TrackingEvent(frame_index, reason, detail)
        logger.warning("frame %d not integrated: %s (%s)", frame_index, reason, detail)
        self.events.append(event)
        return event

    def _bundle_adjust(self, problem: BAProblem, config, covariance: bool, extra=None):
        """bundle_adjust with its parts' seconds added to the timings."""
        result = bundle_adjust(problem, config, self.config.use_schur, covariance=covariance, extra=extra)
        for key, seconds in result.timings_s.items():
            self.timings["ba_" + key] += seconds
        return result

    # ---------------------------------------------------------------- keyframes
    def _fill(self, inv_depth: np.ndarray, src: _Keyframe | None, T_cam_world: np.ndarray | None) -> np.ndarray:
        """Cells without a prior get the source keyframe's BA depth splatted into this view (the
        nearest surface wins), the rest the median."""
        d = inv_depth.copy()
        hole = d <= 0
        if src is not None and hole.any():
            g = self.grid
            G = T_cam_world @ np.linalg.inv(src.T_cam_world)
            X = g.rays() @ G[:3, :3].T + G[:3, 3] * src.inv_depth[:, None]
            ok = X[:, 2] > 1e-6
            Z = np.where(ok, X[:, 2], 1.0)
            u = np.rint(g.fx * X[:, 0] / Z + g.cx).astype(int)
            v = np.rint(g.fy * X[:, 1] / Z + g.cy).astype(int)
            ok &= (u >= 0) & (u < g.w) & (v >= 0) & (v < g.h)
            splat = np.zeros(g.n)
            np.maximum.at(splat, v[ok] * g.w + u[ok], src.inv_depth[ok] / Z[ok])  # 1/z in this view
            fill = hole & (splat > 0)
            d[fill] = splat[fill]
            hole &= ~fill
        if hole.any():
            known = d[~hole]
            d[hole] = np.median(known) if known.size else 1.0
        return d

    def _flow_inv_depth(self, kf: _Keyframe) -> np.ndarray:
        """Inverse depth (1/m) at the flow view's resolution: the sensor's where it reads, else the BA's."""
        H, W = kf.flow_gray.shape
        up = self.view.grid.upsample(kf.inv_depth.reshape(self.grid.h, self.grid.w), H, W)
        if kf.depth_m is None:
            return up.astype(np.float64)
        depth = self.view.depth(kf.depth_m)
        valid = depth > 0
        return np.where(valid, 1.0 / np.where(valid, depth, 1.0), up).astype(np.float64)

    def _measure_edges(self, a: int, b: int):
        """Flow both ways between keyframes a and b, around the current prediction."""
        t0 = time.perf_counter()
        ka, kb = self.kfs[a], self.kfs[b]
        init_ab = induced_flow(self.view.K, self._flow_inv_depth(ka), ka.T_cam_world, kb.T_cam_world)
        init_ba = induced_flow(self.view.K, self._flow_inv_depth(kb), kb.T_cam_world, ka.T_cam_world)
        f_ab, f_ba = self.flow.estimate(ka.flow_rgb, kb.flow_rgb, self.view.grid, init_ab, init_ba)
        self.edges[(a, b)] = (f_ab.target_uv.reshape(-1, 2), f_ab.weight.reshape(-1))
        self.edges[(b, a)] = (f_ba.target_uv.reshape(-1, 2), f_ba.weight.reshape(-1))
        self.timings["flow"] += time.perf_counter() - t0

    def _problem(self, members: list[int], free_poses: set[int], edges=None) -> BAProblem:
        pos = {k: n for n, k in enumerate(members)}
        keys = [e for e in (edges if edges is not None else self.edges) if e[0] in pos and e[1] in pos]
        kfs = [self.kfs[k] for k in members]
        return BAProblem(
            grid=self.grid, T_cam_world=np.stack([k.T_cam_world for k in kfs]),
            inv_depth=np.stack([k.inv_depth for k in kfs]),
            ii=np.array([pos[i] for i, _ in keys], dtype=int), jj=np.array([pos[j] for _, j in keys], dtype=int),
            target_uv=np.stack([self.edges[e][0] for e in keys]) if keys else np.zeros((0, self.grid.n, 2)),
            weight=np.stack([self.edges[e][1] for e in keys]) if keys else np.zeros((0, self.grid.n)),
            prior_inv_depth=np.stack([k.prior.inv_depth.reshape(-1) for k in kfs]),
            prior_info=np.stack([k.prior.info.reshape(-1) for k in kfs]),
            pose_free=np.array([k in free_poses for k in members]),
            depth_free=np.ones(len(members), dtype=bool),
            stereo_target_uv=None if self.T_right_left is None else np.stack([k.stereo[0] for k in kfs]),
            stereo_weight=None if self.T_right_left is None else np.stack([k.stereo[1] for k in kfs]),
            T_right_left=self.T_right_left)

    def _store(self, members, problem: BAProblem, imu_terms: ImuTerms | None = None):
        for n, k in enumerate(members):
            self.kfs[k].T_cam_world = problem.T_cam_world[n]
            self.kfs[k].inv_depth = problem.inv_depth[n]
            if imu_terms is not None:
                self.kfs[k].velocity, self.kfs[k].bias = imu_terms.velocities[n], imu_terms.biases[n]
        if imu_terms is not None:
            self.R_nav_world = imu_terms.R_nav_world

    def _add_keyframe(self, frame_index, timestamp_s, rgb, track_gray, depth_m, right_rgb, track_flow, track_conf):
        cfg = self.config
        last = len(self.kfs) - 1
        src = self.kfs[last]
        prior, stereo, init, depth_m = self._measurements(rgb, depth_m, right_rgb)
        # motion-only BA on the tracking flow: the new pose, the last keyframe's depth fixed
        pooled = pool_flow(track_flow, track_conf, self.track_view.grid)
        weight = pooled.weight * texture_weight(src.track_gray, self.track_view.grid)
        T_init, motion_terms = src.T_cam_world, None
        if cfg.constant_velocity_init and len(self.kfs) >= 2 and self.imu is None:
            prev = self.kfs[last - 1]
            T_init = constant_velocity_pose(prev.T_cam_world, prev.timestamp_s, src.T_cam_world, src.timestamp_s,
                                            timestamp_s)
        if self.imu_aligned:
            T_init, motion_terms = self._imu_prediction(src, frame_index, timestamp_s)
        elif self.imu is not None:
            motion_terms = GyroTerms(self.T_cam_imu, (self._gyro_pair(0, 1, src.timestamp_s, timestamp_s),))
        t0 = time.perf_counter()
        motion = BAProblem(self.grid, np.stack([src.T_cam_world, T_init]), np.stack([src.inv_depth, src.inv_depth]),
                           np.array([0]), np.array([1]), pooled.target_uv.reshape(1, -1, 2), weight.reshape(1, -1),
                           np.zeros((2, self.grid.n)), np.zeros((2, self.grid.n)), np.array([False, True]),
                           np.array([False, False]))
        result = self._bundle_adjust(motion, cfg.ba, covariance=False, extra=motion_terms)
        T_new = result.problem.T_cam_world[1]
        self.timings["ba"] += time.perf_counter() - t0
        d = self._fill(init, src, T_new)
        self.kfs.append(_Keyframe(frame_index, timestamp_s, rgb, self.view.image(rgb), track_gray, depth_m, prior,
                                  T_new, d, stereo))
        new = len(self.kfs) - 1
        if isinstance(motion_terms, ImuTerms):
            self.kfs[new].velocity, self.kfs[new].bias = result.extra.velocities[1], result.extra.biases[1]
        active = list(range(max(0, new - cfg.active + 1), new + 1))
        distances = {k: 0.5 * (frame_distance(self.grid, self.kfs[k].inv_depth, self.kfs[k].T_cam_world, T_new)
                               + frame_distance(self.grid, d, T_new, self.kfs[k].T_cam_world)) for k in active[:-1]}
        neighbours = new_keyframe_neighbours(new, active[:-1], distances, cfg.graph)
        free = {k for k in active[-cfg.window:] if k != 0}
        saved = [(self.kfs[k].T_cam_world, self.kfs[k].inv_depth, self.kfs[k].velocity, self.kfs[k].bias)
                 for k in active[:-1]]
        measured_uv = None
        for p in range(1 + cfg.refine_passes):
            if measured_uv is not None and self._prediction_shift_px(active, free, new, measured_uv) < cfg.remeasure_px:
                self.passes_skipped += 1
                break
            for k in neighbours:
                self._measure_edges(k, new)
            measured_uv = self._new_edge_prediction(active, free, new)[0]
            t0 = time.perf_counter()
            problem = self._problem(active, free)
            terms = self._imu_terms(active, [k in free for k in active])
            if terms is None and self.imu is not None:
                terms = self._gyro_terms(active)
            result = self._bundle_adjust(problem, replace(cfg.ba, iterations=cfg.local_iterations),
                                         covariance=False, extra=terms)
            self._store(active, result.problem, result.extra if isinstance(terms, ImuTerms) else None)
            self.timings["ba"] += time.perf_counter() - t0
        # was the new keyframe explained?
        fraction = self._explained_fraction(result.problem, active.index(new))
        if fraction < cfg.min_inlier_fraction:
            for k in neighbours:
                self.edges.pop((k, new), None)
                self.edges.pop((new, k), None)
            self.kfs.pop()
            for k, (T, d_k, v_k, b_k) in zip(active[:-1], saved):  # undo what its edges did to the window
                self.kfs[k].T_cam_world, self.kfs[k].inv_depth = T, d_k
                self.kfs[k].velocity, self.kfs[k].bias = v_k, b_k
            return self._lost(frame_index, LOST_BA, f"explained edge cells {fraction:.2f}")
        self._track_flow = None
        if self.imu is not None and not self.imu_aligned:
            self._try_imu_alignment()
        elif self.imu is not None and self._refine_at_s and timestamp_s >= self._refine_at_s[0]:
            self._refine_at_s.pop(0)
            self._refine_visual_inertial(self.config.imu.init_iterations)
        return None

    def _new_edge_prediction(self, active: list[int], free: set[int], new: int):
        """Where the current estimate puts the cells of the new keyframe's edges: (uv (E', M, 2)
        grid px, confident and valid (E', M))."""
        problem = self._problem(active, free, edges=[e for e in self.edges if new in e])
        uv, _, _, valid = reproject(problem, problem.T_cam_world, problem.inv_depth)
        return uv, valid & (problem.weight > CONFIDENT)

    def _prediction_shift_px(self, active, free, new, measured_uv) -> float:
        """Median shift (full-resolution px) of the new edges' prediction since they were measured."""
        uv, ok = self._new_edge_prediction(active, free, new)
        if not ok.any():
            return np.inf
        return float(np.median(np.linalg.norm(uv - measured_uv, axis=-1)[ok]) * self.grid.factor)

    def _explained_fraction(self, problem: BAProblem, n: int) -> float:
        """Confidence-weighted fraction of keyframe n's edge cells whose flow the BA's poses and
        depth reproduce within the Huber threshold (0 without enough confidence to judge)."""
        uv, _, _, valid = reproject(problem, problem.T_cam_world, problem.inv_depth)
        r = np.linalg.norm(problem.target_uv - uv, axis=-1) / self.config.ba.sigma_px
        sel = (problem.ii == n) | (problem.jj == n)
        if not sel.any():
            return 0.0
        w = np.where(valid[sel], problem.weight[sel], 0.0)
        if w.mean() < MIN_CONFIDENCE_MASS:
            return 0.0
        return float(np.sum(w * (r[sel] < self.config.ba.huber)) / np.sum(w))

    # ---------------------------------------------------------------- output
    def current_poses(self) -> list[tuple[int, np.ndarray]]:
        """(frame index, T_world_cam (4, 4)) of every keyframe so far, as the local BA left them."""
        return [(kf.frame_index, np.linalg.inv(kf.T_cam_world)) for kf in self.kfs]

    def _two_view_depth(self, k: int) -> np.ndarray | None:
        """Full-resolution metric depth of monocular keyframe k from the keyframes on either side
        that make the best stereo pairs with it (:mod:`mvrope.slam.two_view_depth`, matched on the
        stereo view), fused; None
        where no pair qualifies (the output is then the BA depth alone)."""
        kf = self.kfs[k]
        T_world_cam = [np.linalg.inv(other.T_cam_world) for other in self.kfs]
        others = [j for j in range(len(self.kfs)) if j != k]
        median_depth = float(np.median(1.0 / np.maximum(kf.inv_depth, 1e-6)))
        depths, sv = [], self.stereo_view  # matched at the stereo view's resolution
        for pick in choose_partners(T_world_cam[k], [T_world_cam[j] for j in others], median_depth):
            if pick is None:
                continue
            j = others[pick]
            T_b_a = self.kfs[j].T_cam_world @ T_world_cam[k]
            try:
                depths.append(two_view_depth(sv.image(kf.rgb), sv.image(self.kfs[j].rgb), sv.K, T_b_a))
            except TwoViewGeometryError as exc:
                logger.info("keyframe %d: no two-view depth with keyframe %d (%s)", kf.frame_index,
                            self.kfs[j].frame_index, exc)
        return sv.full_depth(fuse_two_view_depths(depths), *kf.shape) if depths else None

    def _covariance_inflation(self) -> float:
        if self.config.covariance_inflation is not None:
            return self.config.covariance_inflation
        mode = "imu" if self.imu is not None else "stereo" if self.T_right_left is not None else "depth"
        return COVARIANCE_INFLATION[mode]

    def finish(self) -> SlamResult:
        """Global BA over all keyframes (the first fixed) and the keyframes with covariances."""
        n = len(self.kfs)
        members = list(range(n))
        covariance = None
        if self.imu is not None and not self.imu_aligned:
            span = self.kfs[-1].timestamp_s - self.kfs[0].timestamp_s if self.kfs else 0.0
            raise ImuInitializationError(
                f"the IMU never aligned with the visual trajectory ({n} keyframes over {span:.1f} s"
                f"{'; last try: ' + self._imu_reason if self._imu_reason else ''}): no metric scale")
        t0 = time.perf_counter()
        if n >= 2:
            self._add_loop_edges()  # its flows count under "flow"
            t0 = time.perf_counter()
            problem = self._problem(members, set(range(1, n)))
            terms = self._imu_terms(members, [True] * n, True, True)
            result = self._bundle_adjust(problem, replace(self.config.ba, iterations=self.config.final_iterations,
                                                          pose_tol=self.config.final_pose_tol),
                                         covariance=True, extra=terms)
            self._store(members, result.problem, result.extra)
            logger.info("global BA: %d steps over %d keyframes and %d edges", result.iterations, n, len(problem.ii))
            covariance = result.pose_covariance  # free poses 1..n-1, (v, w) of T_cam_world
        self.timings["final_ba"] += time.perf_counter() - t0
        if self.imu is not None and self.config.two_view_depth:
            t0 = time.perf_counter()
            # independent per keyframe; SGBM and the big numpy steps release the GIL: two threads
            with ThreadPoolExecutor(max_workers=TWO_VIEW_THREADS, thread_name_prefix="two-view") as pool:
                depths = list(pool.map(self._two_view_depth, range(len(self.kfs))))
            for kf, depth_m in zip(self.kfs, depths):
                kf.depth_m = depth_m
            self.timings["two_view_depth"] += time.perf_counter() - t0
        out = []
        for k, kf in enumerate(self.kfs):
            t0 = time.perf_counter()
            T_world_cam = np.linalg.inv(kf.T_cam_world)
            cov_rel = None
            if k >= 1 and covariance is not None:
                cov_rel = self._covariance_inflation() * relative_covariance(
                    covariance, k, self.kfs[k - 1].T_cam_world, kf.T_cam_world)
            out.append(SlamKeyframe(kf.frame_index, kf.timestamp_s, T_world_cam, self._output_depth(kf),
                                    kf.inv_depth.reshape(self.grid.h, self.grid.w).copy(), cov_rel))
            self.timings["output_depth"] += time.perf_counter() - t0
        loops = tuple((self.kfs[a].frame_index, self.kfs[b].frame_index) for a, b in self.loop_edges)
        return SlamResult(tuple(out), tuple(self.events), self._n_frames, dict(self.timings),
                          self._scale_bound() if self.imu is not None else None, loops, self.imu_time_offset)

    def _add_loop_edges(self):
        """Flow edges between keyframes the window never linked whose views overlap again
        (:func:`mvrope.slam.frame_graph.loop_edges`), measured around the current estimate."""
        t0 = time.perf_counter()
        pairs = loop_edges(loop_distance_matrix(self.grid, np.stack([k.inv_depth for k in self.kfs]),
                                                np.stack([k.T_cam_world for k in self.kfs]), self.config.graph),
                           set(self.edges), self.config.graph)
        self.timings["loop_search"] += time.perf_counter() - t0
        for a, b in pairs:
            self._measure_edges(b, a)
        self.loop_edges = pairs
        if pairs:
            logger.info("global BA: %d loop edges, e.g. keyframes %s", len(pairs),
                        ", ".join(f"{self.kfs[a].frame_index}-{self.kfs[b].frame_index}" for a, b in pairs[:5]))

    def _output_depth(self, kf: _Keyframe) -> np.ndarray:
        return output_depth(kf.inv_depth.reshape(self.grid.h, self.grid.w), self.grid, kf.shape, kf.depth_m,
                            self.config.output_consistency_rel, self.config.output_smooth_rel)


FRAME_PARTS = {"depth": {"depth_m"}, "stereo": {"right_rgb"}, "imu": set()}
"""The frame parts (besides colour) each scale factor reads (mvrope.types.Sequence.frame)."""


def slam_for_sequence(sequence, config: SlamConfig = SlamConfig(), flow: FlowEstimator | None = None,
                      scale: str = "depth") -> DenseSlam:
    """A DenseSlam set up for a :class:`mvrope.types.Sequence` and a scale factor: "depth" (colour
    plus sensor depth), "stereo" (plus the right image; needs T_left_right) or "imu" (colour only
    with the sequence's IMU; needs imu and T_cam_imu). Missing parts are a one-line InputFileError."""
    from mvrope.errors import InputFileError

    if scale == "stereo" and sequence.T_left_right is None:
        raise InputFileError(sequence.name, "no stereo extrinsic T_left_right (needed by --scale stereo)")
    if scale == "imu" and (sequence.imu is None or sequence.T_cam_imu is None):
        raise InputFileError(sequence.name, "no IMU readings or T_cam_imu (needed by --scale imu)")
    if scale == "imu":
        return DenseSlam(sequence.intrinsics, config, flow, imu=sequence.imu, T_cam_imu=sequence.T_cam_imu,
                         imu_noise=ImuNoise.from_meta(sequence.meta))
    return DenseSlam(sequence.intrinsics, config, flow, sequence.T_left_right if scale == "stereo" else None)


def add_sequence_frame(slam: DenseSlam, frame, scale: str, sequence_name: str) -> TrackingEvent | None:
    """Feed one :class:`mvrope.types.Frame` (read with FRAME_PARTS[scale]) to a SLAM made by
    :func:`slam_for_sequence`."""
    from mvrope.errors import InputFileError

    if scale == "depth" and frame.depth_m is None:
        raise InputFileError(sequence_name, f"frame {frame.index} has no sensor depth (needed by --scale depth)")
    if scale == "stereo" and frame.right_rgb is None:
        raise InputFileError(sequence_name, f"frame {frame.index} has no right image (needed by --scale stereo)")
    if scale == "depth":
        return slam.add_frame(frame.index, frame.timestamp_s, frame.color_rgb, frame.depth_m)
    if scale == "imu":
        return slam.add_frame(frame.index, frame.timestamp_s, frame.color_rgb)
    return slam.add_frame(frame.index, frame.timestamp_s, frame.color_rgb, right_rgb=frame.right_rgb)


def run_slam(sequence, config: SlamConfig = SlamConfig(), flow: FlowEstimator | None = None,
             frames: range | None = None, progress=None, scale: str = "depth") -> SlamResult:
    """Feed a :class:`mvrope.types.Sequence`'s frames to a DenseSlam (:func:`slam_for_sequence`)
    and finish it."""
    slam = slam_for_sequence(sequence, config, flow, scale)
    indices = list(frames if frames is not None else range(len(sequence)))
    for n, frame in enumerate(prefetched_frames(sequence, indices, FRAME_PARTS[scale])):
        add_sequence_frame(slam, frame, scale, sequence.name)
        if progress is not None:
            progress(n + 1, len(indices))
    return slam.finish()
