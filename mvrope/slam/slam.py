"""Incremental dense SLAM with the depth scale factor: frames in one at a time, keyframes out.

Per frame: flow from the last keyframe (DIS, predicted from the previous frame's flow), the
motion filter and the tracking-loss check (:mod:`mvrope.slam.keyframes`). Per new keyframe: a
motion-only BA for its initial pose, its inverse depth from the sensor prior (holes filled from
the previous keyframe's map), flow edges to its neighbours and co-visible keyframes
(:mod:`mvrope.slam.frame_graph`), each measured by DIS around the flow the current estimate
predicts, then a local dense BA over the window (:mod:`mvrope.slam.dense_ba`). A keyframe whose
edges the BA cannot explain is dropped and reported. :meth:`DenseSlam.finish` runs a global BA
over all keyframes and edges and returns poses, metric depth and pose covariances.

With the IMU as the scale factor the SLAM starts monocular (scale pinned loosely by a weak
inverse-depth prior on the first keyframe), aligns the keyframes with the IMU once enough of
them exist (:mod:`mvrope.slam.imu_alignment`: scale, gravity, velocities, gyroscope bias),
rescales the map, and from then on every BA carries the preintegrated IMU terms between
consecutive keyframes (:mod:`mvrope.slam.scale_imu`) and the IMU predicts each new keyframe's pose.
"""

from __future__ import annotations

import logging
import math
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace

import gtsam
import numpy as np

from mvrope.slam.dense_ba import BAConfig, BAProblem, bundle_adjust, reproject
from mvrope.slam.flow import DisFlowEstimator, FlowEstimator, induced_flow, pixel_confidence, pool_flow, \
    texture_weight, to_gray
from mvrope.slam.frame_graph import FrameGraphConfig, frame_distance, new_keyframe_neighbours
from mvrope.slam.grid import Grid
from mvrope.slam.keyframes import CONFIDENT, MotionFilterConfig, motion_decision
from mvrope.slam.lie import adjoint
from mvrope.errors import MvropeError
from mvrope.slam.imu_alignment import align_visual_inertial, refine_inertial_only
from mvrope.slam.imu_preintegration import ImuNoise, preintegrate
from mvrope.slam.imu_static import StaticGyroBias, static_gyro_bias
from mvrope.slam.scale_depth import DepthPrior, DepthPriorConfig, depth_prior
from mvrope.slam.scale_imu import GyroTerms, ImuTerms
from mvrope.slam.scale_stereo import stereo_keyframe
from mvrope.slam.two_view_depth import TwoViewGeometryError, choose_partners, fuse_two_view_depths, two_view_depth
from mvrope.types import ImuSamples, Intrinsics

logger = logging.getLogger(__name__)

LOST_TEXTURE = "textureless"
LOST_MATCHES = "no-matches"
LOST_BA = "ba-rejected"
STILL_FLOW_PX = 0.3
"""With the IMU, frames whose mean flow against the first frame stays below this (full-resolution
px; DIS on two images of a still camera: sensor noise) extend the still start."""
TWO_VIEW_THREADS = 2
"""Threads for the monocular keyframes' two-view depth in finish (the project's 2-core target)."""
MIN_CONFIDENT_FRACTION = 0.05
"""A new keyframe's edges need confident flow on at least 5 % of their cells to be judged at all."""


COVARIANCE_INFLATION = {"depth": 15.0, "stereo": 7.0, "imu": 15.0}
"""The BA's pose covariance treats every cell's flow as independent, but neighbouring cells'
errors are correlated, so it is over-confident: against the generator's ground truth, the
relative keyframe poses' NEES (6 for a consistent 6-dof estimate) came out 90 / 92 (depth,
orbit / hand-held), 42 (stereo) and 91 (IMU) on 120-frame small-preset sequences. The output
covariances are multiplied by NEES / 6, rounded (calibrated on generated data, as the
platform is for)."""


class ImuInitializationError(MvropeError):
    """The IMU never aligned with the visual trajectory: no metric scale."""


@dataclass(frozen=True)
class ImuSlamConfig:
    """init_keyframes / init_min_s : keyframes and seconds the monocular start gathers before
    the visual-inertial alignment is tried (then after every keyframe until it passes);
    mono_gauge_info : information (m^2) per cell of the first keyframe's unit inverse-depth
    prior that pins the monocular scale until the alignment (weak: a flow edge gives ~10^2);
    init_iterations : steps of the global visual-inertial BA right after the alignment;
    refine_span_factors : a global visual-inertial BA over all keyframes runs again once the map
    spans these multiples of the alignment's time span (ORB-SLAM3 refines at 5 s and 15 s), and
    in finish; inertial_only : each of those (and the one at the alignment) starts with
    ORB-SLAM3's inertial-only scale refinement (:func:`mvrope.slam.imu_alignment.refine_inertial_only`).
    It takes the visual map as exact; off by default: on four 300-frame sequences (orbit and
    hand-held, seeds 0 and 1) the final scale errors were 0.50 / 1.12 / 2.51 / 0.18 % with it
    and 0.82 / 0.50 / 2.31 / 0.20 % without; init_accel_bias_sigma : m/s^2, its
    accelerometer-bias prior at the alignment: over those few seconds bias and scale are hard
    to tell apart, so the bias is held near zero as in VINS-Mono's linear alignment and
    ORB-SLAM3's first inertial-only step; later refinements use the noise model's prior;
    max_keyframe_interval_s : the motion filter's max_interval_s with the IMU (where
    SlamConfig.motion leaves it None; ORB-SLAM3 bounds the keyframe interval with an IMU): the
    scale lives in the accelerations, which on a smooth path come where the camera is slow and the
    flow alone makes few keyframes (the 300-frame orbit's first two keyframes are frames 0 and 23;
    its scale's Cramer-Rao bound is 1.44 % on the flow's keyframes, 1.17 % with frames 8, 16 and
    299 added, mvrope.slam.imu_scale_bound). Off by default: 0.3 s measured scale errors of RMS
    0.24 % against 0.44 % on six hand-held seeds, but 2.05 % against 1.73 % on ten orbit seeds
    (seed 0: 3.89 % against 0.83 %); neither is a significant change on the orbit, where the
    IMU's information is small whatever the keyframes."""

    init_keyframes: int = 10
    init_min_s: float = 1.5
    mono_gauge_info: float = 1.0
    init_iterations: int = 6
    refine_span_factors: tuple[float, ...] = (2.0, 4.0)
    init_accel_bias_sigma: float = 0.02
    inertial_only: bool = False
    max_keyframe_interval_s: float | None = None


@dataclass(frozen=True)
class SlamConfig:
    """window : newest keyframes whose poses the local BA frees; active : newest keyframes in the
    local BA (the older ones fixed, the gauge); refine_passes : re-measurements of the new edges
    around the BA's prediction; min_inlier_fraction : fraction of a new keyframe's edge cells the BA
    must explain (of the confident ones, those within the Huber threshold), else it is rejected;
    min_texture_fraction : fraction of textured cells a frame needs to be tracked;
    local_iterations : BA steps per pass (DROID: 2); final_iterations : global BA steps in
    finish (0 = none); output_consistency_rel : full-res
    sensor depth is kept where it agrees with the BA depth within this relative band;
    output_smooth_rel : the BA depth is upsampled where neighbouring cells agree within this band
    (not across depth edges); remeasure_px : a refine pass measures the new edges again only
    where the BA moved their prediction by more than this (median, full-resolution px; DIS
    errs by ~0.2 px): 0.5 skips 10-12 of ~30 second passes on the 120-frame orbit and
    hand-held with ATE unchanged (1.22 / 1.41 mm against 1.28 / 1.41 mm re-measuring always);
    two_view_depth : with the IMU (monocular colour), each keyframe's output depth is the
    two-view stereo depth from its best partner keyframes, checked against the BA depth like a
    sensor's, instead of the BA depth alone; covariance_inflation : factor on the output pose
    covariances (None: COVARIANCE_INFLATION of the scale factor); use_schur :
    False solves the full BA system instead (the benchmark's baseline)."""

    motion: MotionFilterConfig = field(default_factory=MotionFilterConfig)
    graph: FrameGraphConfig = field(default_factory=FrameGraphConfig)
    ba: BAConfig = field(default_factory=BAConfig)
    depth: DepthPriorConfig = field(default_factory=DepthPriorConfig)
    window: int = 5
    active: int = 9
    refine_passes: int = 1
    min_inlier_fraction: float = 0.5
    min_texture_fraction: float = 0.1
    local_iterations: int = 2
    final_iterations: int = 4
    output_consistency_rel: float = 0.03
    output_smooth_rel: float = 0.05
    use_schur: bool = True
    remeasure_px: float = 0.5
    covariance_inflation: float | None = None
    two_view_depth: bool = True
    imu: ImuSlamConfig = field(default_factory=ImuSlamConfig)

    @classmethod
    def fast(cls, **changes) -> "SlamConfig":
        """The throughput profile: a new keyframe's edges are measured again only where the BA
        moved their prediction by over 1 px, and it links one co-visible older keyframe instead
        of two. On the 300-frame small-preset sequences (benchmarks/bench_slam.py) with the depth
        factor, orbit / hand-held: 5.4-5.6 / 4.7-5.3 keyframes/s against 4.4 / 4.1-4.5 (runs on 2
        cores, best of two), ATE 1.41 / 1.74 mm against 1.28 / 1.58 mm, scale error 0.25 / 0.43 %
        against 0.17 / 0.38 %."""
        return cls(**{"remeasure_px": 1.0, "graph": FrameGraphConfig(max_proximity=1), **changes})


SLAM_PROFILES = {"accurate": SlamConfig, "fast": SlamConfig.fast}
"""`mvrope run --slam-profile`: the SlamConfig each profile builds."""


@dataclass(frozen=True)
class TrackingEvent:
    """frame_index : the frame not integrated; reason : LOST_*; detail : numbers behind it."""

    frame_index: int
    reason: str
    detail: str


@dataclass(frozen=True)
class SlamKeyframe:
    """frame_index, timestamp_s; T_world_cam : (4, 4), world = the first keyframe's camera;
    depth_m : (H, W) float32 metric depth (m), 0 where invalid; inv_depth_grid : (h, w) BA inverse
    depth (1/m); covariance_rel : (6, 6) covariance of T_prev_cur in gtsam Pose3 local
    coordinates [rot (rad), trans (m)] from the global BA's reduced camera system, None for the
    first keyframe."""

    frame_index: int
    timestamp_s: float
    T_world_cam: np.ndarray
    depth_m: np.ndarray
    inv_depth_grid: np.ndarray
    covariance_rel: np.ndarray | None


@dataclass(frozen=True)
class SlamResult:
    keyframes: tuple[SlamKeyframe, ...]
    events: tuple[TrackingEvent, ...]
    n_frames: int
    timings_s: dict


class _Keyframe:
    """Mutable state of one keyframe inside the SLAM."""

    def __init__(self, frame_index, timestamp_s, rgb, depth_m, prior, T_cam_world, inv_depth, stereo=None):
        self.stereo = stereo  # (target (M, 2), weight (M,)) in the right image, or None
        self.frame_index = frame_index
        self.timestamp_s = timestamp_s
        self.rgb = rgb
        self.gray = to_gray(rgb)
        self.depth_m = depth_m
        self.prior = prior
        self.T_cam_world = T_cam_world
        self.inv_depth = inv_depth  # (M,)
        self.velocity = None  # (3,) m/s IMU velocity, navigation frame (IMU mode, once aligned)
        self.bias = None      # (6,) IMU bias (accel m/s^2, gyro rad/s)


class DenseSlam:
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
        self._refine_at_s: list[float] = []
        self._pims: dict[tuple[int, int], object] = {}
        self.intrinsics = intrinsics
        self.T_right_left = None if T_left_right is None else np.linalg.inv(T_left_right)
        self.K = intrinsics.K
        self.grid = Grid.from_intrinsics(intrinsics)
        self.config = config
        self._motion_config = config.motion if imu is None or config.motion.max_interval_s is not None \
            else replace(config.motion, max_interval_s=config.imu.max_keyframe_interval_s)
        self.flow = flow if flow is not None else DisFlowEstimator()
        self.kfs: list[_Keyframe] = []
        self.edges: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}
        self.events: list[TrackingEvent] = []
        self._track_flow = None
        self._still_until, self._still_done = None, False  # the still start (IMU mode)
        self.static_gyro_bias: StaticGyroBias | None = None
        self._n_frames = 0
        self.passes_skipped = 0
        self.timings = {"flow": 0.0, "stereo": 0.0, "ba": 0.0, "track": 0.0, "final_ba": 0.0, "imu": 0.0}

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
        if not self.kfs:
            if texture_weight(to_gray(rgb), self.grid).mean() < self.config.min_texture_fraction:
                return self._lost(frame_index, LOST_TEXTURE, "first frame has no texture")
            prior, stereo, init, depth_m = self._measurements(rgb, depth_m, right_rgb)
            d = self._fill(init, None, None)
            self.kfs.append(_Keyframe(frame_index, timestamp_s, rgb, depth_m, prior, np.eye(4), d, stereo))
            return None
        t0 = time.perf_counter()
        kf = self.kfs[-1]
        gray = to_gray(rgb)
        tex = texture_weight(gray, self.grid)
        if np.mean(tex > 0.5) < self.config.min_texture_fraction:
            return self._lost(frame_index, LOST_TEXTURE, f"textured cells {np.mean(tex > 0.5):.2f}")
        flow = self.flow.flow(kf.gray, gray, self._track_flow)
        conf = pixel_confidence(kf.gray, gray, flow, None)
        decision = motion_decision(flow, conf, self.grid.factor, self._motion_config, timestamp_s - kf.timestamp_s)
        self.timings["track"] += time.perf_counter() - t0
        if decision.lost:
            return self._lost(frame_index, LOST_MATCHES, f"matched pixels {decision.match_fraction:.2f}")
        if self.imu is not None and len(self.kfs) == 1 and not self._still_done:
            self._note_stillness(timestamp_s, decision.mean_flow_grid_px * self.grid.factor)
        self._track_flow = flow
        if decision.is_keyframe:
            return self._add_keyframe(frame_index, timestamp_s, rgb, depth_m, right_rgb, flow, conf)
        return None

    def _note_stillness(self, timestamp_s: float, mean_flow_px: float) -> None:
        """Extend the still start while a frame barely moves against the first one; at the first
        frame that does, estimate the gyroscope bias over it (:mod:`mvrope.slam.imu_static`)."""
        if mean_flow_px < STILL_FLOW_PX:
            self._still_until = timestamp_s
            return
        self._still_done = True
        if self._still_until is not None:
            self.static_gyro_bias = static_gyro_bias(self.imu, self.kfs[0].timestamp_s, self._still_until,
                                                     self.imu_noise)
            if self.static_gyro_bias is not None:
                logger.info("still start %.2f-%.2f s: gyroscope bias %s rad/s (+- %.1e)", self.static_gyro_bias.t0_s,
                            self.static_gyro_bias.t1_s, np.round(self.static_gyro_bias.gyro_bias_rad_s, 5),
                            self.static_gyro_bias.sigma_rad_s)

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
        st = stereo_keyframe(rgb, right_rgb, self.K, self.grid, self.T_right_left, self.config.depth)
        self.timings["stereo"] += time.perf_counter() - t0
        zero = np.zeros((self.grid.h, self.grid.w))
        return DepthPrior(zero, zero), (st.target_uv, st.weight), st.inv_depth, st.depth_m

    def _lost(self, frame_index, reason, detail) -> TrackingEvent:
        event = TrackingEvent(frame_index, reason, detail)
        logger.warning("frame %d not integrated: %s (%s)", frame_index, reason, detail)
        self.events.append(event)
        return event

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

    def _full_inv_depth(self, kf: _Keyframe) -> np.ndarray:
        """(H, W) inverse depth at full resolution: the sensor's where it reads, else the BA's."""
        H, W = kf.gray.shape
        up = self.grid.upsample(kf.inv_depth.reshape(self.grid.h, self.grid.w), H, W)
        if kf.depth_m is None:
            return up.astype(np.float64)
        valid = kf.depth_m > 0
        return np.where(valid, 1.0 / np.where(valid, kf.depth_m, 1.0), up).astype(np.float64)

    def _measure_edges(self, a: int, b: int):
        """Flow both ways between keyframes a and b, around the current prediction."""
        t0 = time.perf_counter()
        ka, kb = self.kfs[a], self.kfs[b]
        init_ab = induced_flow(self.K, self._full_inv_depth(ka), ka.T_cam_world, kb.T_cam_world)
        init_ba = induced_flow(self.K, self._full_inv_depth(kb), kb.T_cam_world, ka.T_cam_world)
        f_ab, f_ba = self.flow.estimate(ka.rgb, kb.rgb, self.grid, init_ab, init_ba)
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

    def _add_keyframe(self, frame_index, timestamp_s, rgb, depth_m, right_rgb, track_flow, track_conf):
        cfg = self.config
        last = len(self.kfs) - 1
        src = self.kfs[last]
        prior, stereo, init, depth_m = self._measurements(rgb, depth_m, right_rgb)
        # motion-only BA on the tracking flow: the new pose, the last keyframe's depth fixed
        pooled = pool_flow(track_flow, track_conf, self.grid)
        weight = pooled.weight * texture_weight(src.gray, self.grid)
        T_init, motion_terms = src.T_cam_world, None
        if self.imu_aligned:
            T_init, motion_terms = self._imu_prediction(src, frame_index, timestamp_s)
        elif self.imu is not None:
            motion_terms = GyroTerms(self.T_cam_imu, (self._gyro_pair(0, 1, src.timestamp_s, timestamp_s),))
        t0 = time.perf_counter()
        motion = BAProblem(self.grid, np.stack([src.T_cam_world, T_init]), np.stack([src.inv_depth, src.inv_depth]),
                           np.array([0]), np.array([1]), pooled.target_uv.reshape(1, -1, 2), weight.reshape(1, -1),
                           np.zeros((2, self.grid.n)), np.zeros((2, self.grid.n)), np.array([False, True]),
                           np.array([False, False]))
        result = bundle_adjust(motion, cfg.ba, cfg.use_schur, covariance=False, extra=motion_terms)
        T_new = result.problem.T_cam_world[1]
        self.timings["ba"] += time.perf_counter() - t0
        d = self._fill(init, src, T_new)
        self.kfs.append(_Keyframe(frame_index, timestamp_s, rgb, depth_m, prior, T_new, d, stereo))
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
            result = bundle_adjust(problem, replace(cfg.ba, iterations=cfg.local_iterations), cfg.use_schur,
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

    # ---------------------------------------------------------------- IMU
    def _pim(self, a: int, b: int):
        """Preintegrated IMU readings between keyframes a and b (positions in self.kfs) about a's
        bias, cached by frame indices."""
        ka, kb = self.kfs[a], self.kfs[b]
        key = (ka.frame_index, kb.frame_index)
        if key not in self._pims:
            t0 = time.perf_counter()
            self._pims[key] = preintegrate(self.imu, ka.timestamp_s, kb.timestamp_s, self.imu_noise, ka.bias)
            self.timings["imu"] += time.perf_counter() - t0
        return self._pims[key]

    def _imu_terms(self, members: list[int], state_free, gravity_free: bool = False,
                   bias_prior: bool = False) -> ImuTerms | None:
        """The IMU terms between consecutive members (None before the alignment). gravity_free
        only where the members are all keyframes (the tilt turns every velocity)."""
        if not self.imu_aligned:
            return None
        pims = tuple((n, n + 1, self._pim(members[n], members[n + 1])) for n in range(len(members) - 1))
        span = self.kfs[members[-1]].timestamp_s - self.kfs[members[0]].timestamp_s
        still, prior_mean, prior_sigma = self.static_gyro_bias, None, None
        if still is not None:  # the still start's bias, its error and the random walk since
            prior_mean = still.gyro_bias_rad_s
            prior_sigma = math.hypot(still.sigma_rad_s, self.imu_noise.gyro_random_walk * math.sqrt(max(span, 1.0)))
        return ImuTerms(self.T_cam_imu, self.R_nav_world, pims, np.stack([self.kfs[k].velocity for k in members]),
                        np.stack([self.kfs[k].bias for k in members]), np.asarray(state_free, dtype=bool),
                        gravity_free, self.imu_noise, 0 if bias_prior else None, span, prior_mean, prior_sigma)

    def _gyro_pair(self, i: int, j: int, t0_s: float, t1_s: float):
        """(i, j, R_imu_i_imu_j, covariance) from the gyroscope between two times, bias taken as
        zero with the bias's std at t1 (turn-on bias and random walk) added to the covariance, or
        as the still start's estimate with its error and the random walk since."""
        t0 = time.perf_counter()
        bias, still = None, self.static_gyro_bias
        _, gyro_sigma = self.imu_noise.bias_sigmas(t1_s - self.kfs[0].timestamp_s if self.kfs else 0.0)
        if still is not None:  # the still start's bias, its error and the random walk since
            bias = np.r_[np.zeros(3), still.gyro_bias_rad_s]
            gyro_sigma = math.hypot(still.sigma_rad_s, self.imu_noise.gyro_random_walk * math.sqrt(max(t1_s - still.t1_s, 0.0)))
        pim = preintegrate(self.imu, t0_s, t1_s, self.imu_noise, bias)
        dt = t1_s - t0_s
        cov = pim.preintMeasCov()[:3, :3] + np.eye(3) * (gyro_sigma * dt) ** 2
        self.timings["imu"] += time.perf_counter() - t0
        return i, j, pim.deltaRij().matrix(), cov

    def _gyro_terms(self, members: list[int]) -> GyroTerms:
        pairs = tuple(self._gyro_pair(n, n + 1, self.kfs[members[n]].timestamp_s, self.kfs[members[n + 1]].timestamp_s)
                      for n in range(len(members) - 1))
        return GyroTerms(self.T_cam_imu, pairs)

    def _imu_prediction(self, src: _Keyframe, frame_index: int, timestamp_s: float):
        """The new keyframe's pose predicted from the source keyframe's IMU state, and the IMU
        terms of the motion-only BA (source fixed, new pose, velocity and bias free)."""
        t0 = time.perf_counter()
        pim = preintegrate(self.imu, src.timestamp_s, timestamp_s, self.imu_noise, src.bias)
        self._pims[(src.frame_index, frame_index)] = pim
        T_nav_world = np.eye(4)
        T_nav_world[:3, :3] = self.R_nav_world
        T_nav_imu = T_nav_world @ np.linalg.inv(src.T_cam_world) @ self.T_cam_imu
        bias = gtsam.imuBias.ConstantBias(src.bias[:3], src.bias[3:])
        state = pim.predict(gtsam.NavState(gtsam.Pose3(T_nav_imu), src.velocity), bias)
        T_nav_imu_new = state.pose().matrix()
        T_cam_world = np.linalg.inv(T_nav_world.T @ T_nav_imu_new @ np.linalg.inv(self.T_cam_imu))
        terms = ImuTerms(self.T_cam_imu, self.R_nav_world, ((0, 1, pim),), np.stack([src.velocity, state.velocity()]),
                         np.stack([src.bias, src.bias]), np.array([False, True]), False, self.imu_noise)
        self.timings["imu"] += time.perf_counter() - t0
        return T_cam_world, terms

    def _try_imu_alignment(self) -> None:
        """Align the monocular keyframes with the IMU once enough exist; on success rescale the
        map to metres, set the IMU states and run a global visual-inertial BA."""
        cfg = self.config.imu
        n = len(self.kfs)
        if n < cfg.init_keyframes or self.kfs[-1].timestamp_s - self.kfs[0].timestamp_s < cfg.init_min_s:
            return
        t0 = time.perf_counter()
        times = np.array([kf.timestamp_s for kf in self.kfs])
        T_world_cam = np.stack([np.linalg.inv(kf.T_cam_world) for kf in self.kfs])
        still = self.static_gyro_bias
        alignment = align_visual_inertial(times, T_world_cam, self.T_cam_imu, self.imu, self.imu_noise,
                                          None if still is None else still.gyro_bias_rad_s)
        self.timings["imu"] += time.perf_counter() - t0
        if not alignment.ok:
            self._imu_reason = alignment.reason
            return
        zero = np.zeros((self.grid.h, self.grid.w))
        R = alignment.R_nav_world()
        self._rescale(alignment.scale)
        for kf, v in zip(self.kfs, alignment.velocities_world):
            kf.prior = DepthPrior(zero, zero)  # the monocular gauge is not needed any more
            kf.velocity = R @ v
            kf.bias = np.r_[np.zeros(3), alignment.gyro_bias]
        self.R_nav_world = R
        self._pims.clear()
        span = times[-1] - times[0]
        logger.info("IMU aligned after %d keyframes (%.2f s): scale %.4f", n, span, alignment.scale)
        self._refine_at_s = [times[0] + f * span for f in cfg.refine_span_factors]
        self._refine_visual_inertial(cfg.init_iterations, accel_bias_sigma=cfg.init_accel_bias_sigma)

    def _rescale(self, factor: float) -> None:
        """Scale the map about the first keyframe's camera (the world origin)."""
        for kf in self.kfs:
            kf.T_cam_world = kf.T_cam_world.copy()
            kf.T_cam_world[:3, 3] *= factor
            kf.inv_depth = kf.inv_depth / factor

    def _refine_visual_inertial(self, iterations: int, accel_bias_sigma: float | None = None) -> None:
        """A global visual-inertial BA over all keyframes (after the inertial-only scale
        refinement, where configured)."""
        t0 = time.perf_counter()
        n = len(self.kfs)
        members = list(range(n))
        T_cw = np.stack([kf.T_cam_world for kf in self.kfs])
        if self.config.imu.inertial_only:
            terms = self._imu_terms(members, [True] * n, True, True)
            if accel_bias_sigma is not None:
                terms = replace(terms, noise=replace(terms.noise, accel_bias_sigma=accel_bias_sigma))
            factor, terms = refine_inertial_only(terms, T_cw)
            self._rescale(factor)
            for k, kf in enumerate(self.kfs):
                kf.velocity, kf.bias = terms.velocities[k], terms.biases[k]
            self.R_nav_world = terms.R_nav_world
            self.timings["imu"] += time.perf_counter() - t0
            logger.info("inertial-only refinement over %d keyframes: scale x %.4f", n, factor)
        t0 = time.perf_counter()
        result = bundle_adjust(self._problem(members, set(range(1, n))),
                               replace(self.config.ba, iterations=iterations), self.config.use_schur,
                               covariance=False, extra=self._imu_terms(members, [True] * n, True, True))
        self._store(members, result.problem, result.extra)
        self.timings["ba"] += time.perf_counter() - t0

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
        uv, _, _, valid = reproject(problem, problem.T_cam_world, problem.inv_depth)
        r = np.linalg.norm(problem.target_uv - uv, axis=-1) / self.config.ba.sigma_px
        confident = valid & (problem.weight > CONFIDENT)
        sel = (problem.ii == n) | (problem.jj == n)
        if not sel.any() or confident[sel].mean() < MIN_CONFIDENT_FRACTION:
            return 0.0
        return float((confident & (r < self.config.ba.huber))[sel].sum() / confident[sel].sum())

    # ---------------------------------------------------------------- output
    def current_poses(self) -> list[tuple[int, np.ndarray]]:
        """(frame index, T_world_cam (4, 4)) of every keyframe so far, as the local BA left them."""
        return [(kf.frame_index, np.linalg.inv(kf.T_cam_world)) for kf in self.kfs]

    def _two_view_depth(self, k: int) -> np.ndarray | None:
        """Full-resolution metric depth of monocular keyframe k from the keyframes on either side
        that make the best stereo pairs with it (:mod:`mvrope.slam.two_view_depth`), fused; None
        where no pair qualifies (the output is then the BA depth alone)."""
        kf = self.kfs[k]
        T_world_cam = [np.linalg.inv(other.T_cam_world) for other in self.kfs]
        others = [j for j in range(len(self.kfs)) if j != k]
        median_depth = float(np.median(1.0 / np.maximum(kf.inv_depth, 1e-6)))
        depths = []
        for pick in choose_partners(T_world_cam[k], [T_world_cam[j] for j in others], median_depth):
            if pick is None:
                continue
            j = others[pick]
            T_b_a = self.kfs[j].T_cam_world @ T_world_cam[k]
            try:
                depths.append(two_view_depth(kf.rgb, self.kfs[j].rgb, self.K, T_b_a))
            except TwoViewGeometryError as exc:
                logger.info("keyframe %d: no two-view depth with keyframe %d (%s)", kf.frame_index,
                            self.kfs[j].frame_index, exc)
        return fuse_two_view_depths(depths) if depths else None

    def _covariance_inflation(self) -> float:
        if self.config.covariance_inflation is not None:
            return self.config.covariance_inflation
        mode = "imu" if self.imu is not None else "stereo" if self.T_right_left is not None else "depth"
        return COVARIANCE_INFLATION[mode]

    def finish(self) -> SlamResult:
        """Global BA over all keyframes (the first fixed) and the keyframes with covariances."""
        t0 = time.perf_counter()
        n = len(self.kfs)
        members = list(range(n))
        covariance = None
        if self.imu is not None and not self.imu_aligned:
            span = self.kfs[-1].timestamp_s - self.kfs[0].timestamp_s if self.kfs else 0.0
            raise ImuInitializationError(
                f"the IMU never aligned with the visual trajectory ({n} keyframes over {span:.1f} s"
                f"{'; last try: ' + self._imu_reason if self._imu_reason else ''}): no metric scale")
        if n >= 2:
            problem = self._problem(members, set(range(1, n)))
            terms = self._imu_terms(members, [True] * n, True, True)
            result = bundle_adjust(problem, replace(self.config.ba, iterations=self.config.final_iterations),
                                   self.config.use_schur, extra=terms)
            self._store(members, result.problem, result.extra)
            covariance = result.pose_covariance  # free poses 1..n-1, (v, w) of T_cam_world
        self.timings["final_ba"] += time.perf_counter() - t0
        if self.imu is not None and self.config.two_view_depth:
            t0 = time.perf_counter()
            # independent per keyframe; SGBM and the big numpy steps release the GIL: two threads
            with ThreadPoolExecutor(max_workers=TWO_VIEW_THREADS, thread_name_prefix="two-view") as pool:
                depths = list(pool.map(self._two_view_depth, range(len(self.kfs))))
            for kf, depth_m in zip(self.kfs, depths):
                kf.depth_m = depth_m
            self.timings["stereo"] += time.perf_counter() - t0
        out = []
        for k, kf in enumerate(self.kfs):
            T_world_cam = np.linalg.inv(kf.T_cam_world)
            cov_rel = None
            if k >= 1 and covariance is not None:
                cov_rel = self._covariance_inflation() * relative_covariance(
                    covariance, k, self.kfs[k - 1].T_cam_world, kf.T_cam_world)
            out.append(SlamKeyframe(kf.frame_index, kf.timestamp_s, T_world_cam, self._output_depth(kf),
                                    kf.inv_depth.reshape(self.grid.h, self.grid.w).copy(), cov_rel))
        return SlamResult(tuple(out), tuple(self.events), self._n_frames, dict(self.timings))

    def _output_depth(self, kf: _Keyframe) -> np.ndarray:
        """Full-resolution metric depth: the sensor (or stereo) depth where it agrees with the BA depth, else
        the BA depth upsampled, except across depth edges (where cells disagree) and where the BA
        depth is unsupported (no prior and no flow)."""
        H, W = kf.gray.shape
        q = kf.inv_depth.reshape(self.grid.h, self.grid.w)
        lin = self.grid.upsample(q, H, W)
        lo = self.grid.upsample(_min_filter(q), H, W)
        hi = self.grid.upsample(_max_filter(q), H, W)
        smooth = (hi - lo) <= self.config.output_smooth_rel * lin
        depth_ba = np.where(smooth & (lin > 0), 1.0 / np.maximum(lin, 1e-6), 0.0)
        if kf.depth_m is None:
            return depth_ba.astype(np.float32)
        sensor = kf.depth_m
        agree = (sensor > 0) & (np.abs(sensor * lin - 1.0) <= self.config.output_consistency_rel)
        agree |= (sensor > 0) & ~smooth
        return np.where(agree, sensor, depth_ba).astype(np.float32)


def _min_filter(q):
    from scipy.ndimage import minimum_filter
    return minimum_filter(q, size=2, mode="nearest")


def _max_filter(q):
    from scipy.ndimage import maximum_filter
    return maximum_filter(q, size=2, mode="nearest")


def relative_covariance(cov_free: np.ndarray, k: int, T_cw_prev: np.ndarray, T_cw_cur: np.ndarray) -> np.ndarray:
    """Covariance of T_prev_cur (gtsam Pose3 local coordinates [rot, trans], right perturbation)
    from the joint covariance of the free poses 1..N-1 ((v, w) left perturbations of T_cam_world).

    A left perturbation xi of T_cam_world is the right perturbation -xi of T_world_cam, so
    T_prev_cur perturbs by eta_cur - Ad(T_cur_prev) eta_prev (first order); pose 0 is fixed.
    """
    def block(a, b):
        if a == 0 or b == 0:
            return np.zeros((6, 6))
        return cov_free[6 * (a - 1):6 * a, 6 * (b - 1):6 * b]

    joint = np.block([[block(k - 1, k - 1), block(k - 1, k)], [block(k, k - 1), block(k, k)]])
    T_cur_prev = T_cw_cur @ np.linalg.inv(T_cw_prev)
    J = np.hstack([-adjoint(T_cur_prev), np.eye(6)])
    cov_vw = J @ joint @ J.T
    perm = [3, 4, 5, 0, 1, 2]
    return cov_vw[np.ix_(perm, perm)]


def run_slam(sequence, config: SlamConfig = SlamConfig(), flow: FlowEstimator | None = None,
             frames: range | None = None, progress=None, scale: str = "depth") -> SlamResult:
    """Feed a :class:`mvrope.types.Sequence`'s frames to a DenseSlam: colour plus sensor depth
    (scale "depth"), plus the right image (scale "stereo", needs the sequence's T_left_right), or
    colour only with the sequence's IMU (scale "imu", needs imu and T_cam_imu)."""
    from mvrope.errors import InputFileError

    if scale == "stereo" and sequence.T_left_right is None:
        raise InputFileError(sequence.name, "no stereo extrinsic T_left_right (needed by --scale stereo)")
    if scale == "imu" and (sequence.imu is None or sequence.T_cam_imu is None):
        raise InputFileError(sequence.name, "no IMU readings or T_cam_imu (needed by --scale imu)")
    if scale == "imu":
        slam = DenseSlam(sequence.intrinsics, config, flow, imu=sequence.imu, T_cam_imu=sequence.T_cam_imu,
                         imu_noise=ImuNoise.from_meta(sequence.meta))
    else:
        slam = DenseSlam(sequence.intrinsics, config, flow, sequence.T_left_right if scale == "stereo" else None)
    indices = list(frames if frames is not None else range(len(sequence)))
    parts = {"depth": {"depth_m"}, "stereo": {"right_rgb"}, "imu": set()}[scale]
    # the next frame is read (PNG decoding releases the GIL) while this one is tracked
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="frame-reader") as reader:
        pending = reader.submit(sequence.frame, indices[0], parts) if indices else None
        for n, index in enumerate(indices):
            frame = pending.result()
            pending = reader.submit(sequence.frame, indices[n + 1], parts) if n + 1 < len(indices) else None
            if scale == "depth" and frame.depth_m is None:
                raise InputFileError(sequence.name, f"frame {index} has no sensor depth (needed by --scale depth)")
            if scale == "stereo" and frame.right_rgb is None:
                raise InputFileError(sequence.name, f"frame {index} has no right image (needed by --scale stereo)")
            if scale == "depth":
                slam.add_frame(frame.index, frame.timestamp_s, frame.color_rgb, frame.depth_m)
            elif scale == "imu":
                slam.add_frame(frame.index, frame.timestamp_s, frame.color_rgb)
            else:
                slam.add_frame(frame.index, frame.timestamp_s, frame.color_rgb, right_rgb=frame.right_rgb)
            if progress is not None:
                progress(n + 1, len(indices))
    return slam.finish()
