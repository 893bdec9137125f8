"""What the dense SLAM takes and gives: its configuration (SlamConfig, ImuSlamConfig, the
profiles) and its results (SlamKeyframe, SlamResult, TrackingEvent, the tracking-loss reasons)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mvrope.errors import ConfigError, MvropeError
from mvrope.slam.dense_ba import BAConfig
from mvrope.slam.flow import DIS_PRESETS
from mvrope.slam.imu_time_offset import TimeOffsetEstimate
from mvrope.slam.frame_graph import FrameGraphConfig
from mvrope.slam.grid import Grid, auto_grid_factor
from mvrope.slam.keyframes import MotionFilterConfig
from mvrope.slam.scale_depth import DepthPriorConfig

LOST_TEXTURE = "textureless"
LOST_MATCHES = "no-matches"
LOST_BA = "ba-rejected"
MIN_TRACK_WIDTH_PX = 320
"""The tracking flow's image is halved (track_downsample None) only while it stays this wide: DIS
on a 160 px image loses the small-preset keyframes' flow (the IMU start then gathered 9 keyframes
in 2.4 s where it needs 10), on 320 px it tracks as well as on 640 px (ATE 0.51 / 0.54 mm)."""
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
    hand-held, seeds 0 and 1; measured with a 4-step final BA, before it ran to its pose
    tolerance, as the next comparison too) the final scale errors were 0.50 / 1.12 / 2.51 / 0.18 % with it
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
    IMU's information is small whatever the keyframes. estimate_time_offset : at the alignment,
    measure the camera clock's offset against the IMU's from the gyroscope and the keyframes'
    visual rotations (mvrope.slam.imu_time_offset) and, where it is significant, read the IMU on
    the camera's clock from then on (a phone's 10-30 ms bias the metric scale by percents). On
    150-frame 640x480 small-preset sequences with the camera clock 15 ms ahead (EuRoC IMU, the
    SLAM alone): orbit scale error 1.53 -> 0.99 %, ATE 6.88 -> 4.44 mm (13.6 ms found); hand-held
    1.12 -> 0.22 %, 5.10 -> 1.03 mm (15.2 ms found); without an offset nothing is applied."""

    init_keyframes: int = 10
    init_min_s: float = 1.5
    mono_gauge_info: float = 1.0
    init_iterations: int = 6
    refine_span_factors: tuple[float, ...] = (2.0, 4.0)
    init_accel_bias_sigma: float = 0.02
    inertial_only: bool = False
    max_keyframe_interval_s: float | None = None
    estimate_time_offset: bool = True


@dataclass(frozen=True)
class SlamConfig:
    """window : newest keyframes whose poses the local BA frees; active : newest keyframes in the
    local BA (the older ones fixed, the gauge); refine_passes : re-measurements of the new edges
    around the BA's prediction; min_inlier_fraction : fraction of a new keyframe's edge cells the BA
    must explain (weighted by their flow confidence, those within the Huber threshold), else it is rejected;
    min_texture_fraction : fraction of textured cells a frame needs to be tracked;
    local_iterations : BA steps per pass (DROID: 2); final_iterations : global BA steps in
    finish, at most (0 = none); final_pose_tol : the global BA stops once a step moves no pose
    by more than this (m, rad): with the depth or stereo factor it gets there in 4 steps (the
    300-frame orbit: 1.7e-5 at the 4th), with the IMU in ~12 (the scale direction is flat: a
    full circle's scale moved -0.98 -> -0.71 % from step 4 to 12); output_consistency_rel : full-res
    sensor depth is kept where it agrees with the BA depth within this relative band;
    output_smooth_rel : the BA depth is upsampled where neighbouring cells agree within this band
    (not across depth edges); remeasure_px : a refine pass measures the new edges again only
    where the BA moved their prediction by more than this (median, full-resolution px; DIS
    errs by ~0.2 px): 0.5 skips 10-12 of ~30 second passes on the 120-frame orbit and
    hand-held with ATE unchanged (1.22 / 1.41 mm against 1.28 / 1.41 mm re-measuring always);
    two_view_depth : with the IMU (monocular colour), each keyframe's output depth is the
    two-view stereo depth from its best partner keyframes, checked against the BA depth like a
    sensor's, instead of the BA depth alone; covariance_inflation : factor on the output pose
    covariances (None: COVARIANCE_INFLATION of the scale factor); constant_velocity_init : the
    motion-only BA of a new keyframe starts from the last two keyframes' motion carried on
    (mvrope.slam.motion_model) instead of the last keyframe's pose (with the IMU, its own
    prediction once aligned): on the demo's 60-frame orbit with stereo scale the last pose as the
    start lost tracking at frame 31 (the BA settled 12 mm off, the edges' flow around that
    prediction failed, and every later frame was rejected), the prediction keeps all 60 frames
    (ATE 0.24 mm), and with depth scale it gives 0.19 mm against 0.22 mm; use_schur :
    False solves the full BA system instead (the benchmark's baseline); grid_factor : full-resolution
    pixels per BA grid cell side (None: mvrope.slam.grid.auto_grid_factor, 16 on 640x480 images,
    8 up to 384 px wide; DROID-SLAM: 8 on its ~384 px images); flow_downsample : the keyframe
    edges' flow is measured on the image downsampled by this factor (mvrope.slam.grid.FlowView;
    it must divide the grid factor) and pooled onto the same cells (None: 8 flow pixels per cell);
    track_downsample : the same for the per-frame tracking flow, the motion filter's and the new
    keyframe's first pose, which its edges then refine (None: see downsampling_for);
    stereo_downsample : the same for the stereo pair's matching and the IMU mode's two-view depth,
    whose depth is the output depth at full resolution (each pixel its matched pixel's value;
    None: 8 px per cell); track_flow_preset : the DIS preset of the per-frame tracking flow
    ("medium", "fast" or "ultrafast"; the edges' flow is always "medium"): "ultrafast" tracks in
    a third of the time, but its rougher first poses make the local BA re-measure more edges,
    so it pays only with the fast profile's 1 px re-measure threshold (with the default's 0.5 px
    the 150-frame 640x480 orbit measured 55 % more edge flow, and the SLAM took 37 % longer).
    Measured on a 150-frame 640x480 small-preset orbit, the SLAM alone, depth factor, 2 cores,
    nothing else running: the 1/8 grid with full-resolution flow (the "reference" profile) 61
    keyframes, ATE 0.63 mm, 3.1 frames/s; the 1/16 grid 35 keyframes, 0.54 mm, 5.6 frames/s;
    tracking at half resolution with it 0.51 mm, 7.1 frames/s (these defaults); tracking at a
    quarter 0.53 mm but 20 % slower (the edges' flow then starts further off); all flow at 8 px
    per cell (the "fast" profile's) 1.44 mm, 15.4 frames/s. End to end:
    benchmarks/bench_slam_speed.py."""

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
    final_iterations: int = 16
    final_pose_tol: float = 2e-5
    output_consistency_rel: float = 0.03
    output_smooth_rel: float = 0.05
    use_schur: bool = True
    remeasure_px: float = 0.5
    covariance_inflation: float | None = None
    two_view_depth: bool = True
    constant_velocity_init: bool = True
    grid_factor: int | None = None
    flow_downsample: int | None = 1
    track_downsample: int | None = None
    stereo_downsample: int | None = None
    track_flow_preset: str = "medium"
    imu: ImuSlamConfig = field(default_factory=ImuSlamConfig)

    def __post_init__(self):
        if self.track_flow_preset not in DIS_PRESETS:
            raise ConfigError(f"SlamConfig: track_flow_preset {self.track_flow_preset!r} is not one of {sorted(DIS_PRESETS)}")

    def grid_for(self, intrinsics) -> Grid:
        """The BA grid this configuration uses on images of these intrinsics."""
        return Grid.from_intrinsics(intrinsics, self.grid_factor or auto_grid_factor(intrinsics.width))

    def downsampling_for(self, intrinsics) -> tuple[int, int, int]:
        """(flow, track, stereo) downsampling factors on images of these intrinsics (the None
        fields resolved: flow and stereo 8 px per cell; tracking on the image halved down to no
        less than MIN_TRACK_WIDTH_PX, at least the flow's)."""
        factor = self.grid_for(intrinsics).factor
        flow = self.flow_downsample or max(1, factor // 8)
        track = self.track_downsample
        if track is None:
            track = flow
            while 2 * track <= factor and intrinsics.width / (2 * track) >= MIN_TRACK_WIDTH_PX:
                track *= 2
        return flow, track, self.stereo_downsample or max(1, factor // 8)

    @classmethod
    def fast(cls, **changes) -> "SlamConfig":
        """The throughput profile: a new keyframe's edges are measured again only where the BA
        moved their prediction by over 1 px, it links one co-visible older keyframe instead of
        two, and the global BA adds no loop edges (frame_graph.loop_edges: ~1.2 s of flow and BA
        per 300 frames here). Measured on the 300-frame small-preset sequences
        (benchmarks/bench_slam.py, depth factor, orbit / hand-held, 2 cores, same run): 5.2 / 6.4
        keyframes/s against 4.1 / 4.4 for the default, ATE 1.41 / 1.74 mm against 1.00 / 1.04 mm,
        scale error 0.25 / 0.43 % against 0.06 / 0.21 %. Around a full circle, where loop edges
        matter most, the default without them drifts to 6.0 mm ATE against 2.1 mm with them. The
        edges' flow is also measured at 8 px per cell (flow_downsample None: the same as the
        default up to 384 px wide, half resolution on 640x480): on the 150-frame 640x480 orbit of
        benchmarks/bench_slam_speed.py, mvrope run end to end, 11.6 frames/s against 6.4 (depth),
        7.9 / 4.9 (stereo), 5.6 / 3.7 (IMU), ATE 0.94 / 0.23 mm with depth; it tracks with DIS's
        ultrafast preset (track_flow_preset)."""
        return cls(**{"remeasure_px": 1.0, "graph": FrameGraphConfig(max_proximity=1, loop_thresh=None),
                      "flow_downsample": None, "track_flow_preset": "ultrafast", **changes})

    @classmethod
    def reference(cls, **changes) -> "SlamConfig":
        """The settings before the speed work of issue 17, the benchmark's baseline: the 1/8 grid
        and full-resolution flow, tracking and stereo matching whatever the image size."""
        return cls(**{"grid_factor": 8, "flow_downsample": 1, "track_downsample": 1, "stereo_downsample": 1,
                      **changes})


SLAM_PROFILES = {"accurate": SlamConfig, "fast": SlamConfig.fast, "reference": SlamConfig.reference}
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
    """keyframes; events : frames not integrated; n_frames : frames fed; timings_s : seconds per
    stage; scale_sigma_rel : with the IMU, the Cramer-Rao bound (1 sigma, relative) of the metric
    scale the IMU gives on the estimated trajectory with its visual shape taken as exact
    (mvrope.slam.imu_scale_bound): a floor under the scale's uncertainty, large where the motion
    hardly accelerates; None without the IMU; loop_edges : (later, earlier) frame indices of the
    keyframe pairs the global BA linked beyond the local window (frame_graph.loop_edges);
    imu_time_offset : with the IMU, the camera-IMU clock offset measured at the alignment
    (mvrope.slam.imu_time_offset.TimeOffsetEstimate; applied where significant), else None."""

    keyframes: tuple[SlamKeyframe, ...]
    events: tuple[TrackingEvent, ...]
    n_frames: int
    timings_s: dict
    scale_sigma_rel: float | None = None
    loop_edges: tuple[tuple[int, int], ...] = ()
    imu_time_offset: TimeOffsetEstimate | None = None
