"""Frozen dataclasses for the data that flows between stages.

Shapes, dtypes, units and frames are in each docstring. Constructors validate what they hold.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mvrope.geometry.camera import intrinsic_matrix

CATEGORIES: tuple[str, ...] = ("bottle", "bowl", "camera", "can", "laptop", "mug")
"""NOCS categories; class id = index + 1 (1 bottle ... 6 mug)."""

CATEGORY_IDS: dict[str, int] = {name: i + 1 for i, name in enumerate(CATEGORIES)}
BACKGROUND_ID = 255
"""Instance-mask value of pixels that belong to no object (NOCS convention)."""
SYMMETRIC_CATEGORIES: frozenset[str] = frozenset({"bottle", "bowl", "can"})
"""Categories symmetric about the canonical y axis (a mug too, when its handle is not visible)."""


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics in pixels, OpenCV convention (pixel centres at integer coordinates).

    fx, fy : focal lengths (px); cx, cy : principal point (px); width, height : image size (px).
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def __post_init__(self):
        if not (self.fx > 0 and self.fy > 0):
            raise ValueError(f"focal lengths must be positive, got fx={self.fx}, fy={self.fy}")
        if not (self.width > 0 and self.height > 0):
            raise ValueError(f"image size must be positive, got {self.width}x{self.height}")

    @property
    def K(self) -> np.ndarray:
        """3x3 camera matrix."""
        return intrinsic_matrix(self.fx, self.fy, self.cx, self.cy)

    def to_dict(self) -> dict:
        return {"fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy,
                "width": self.width, "height": self.height}

    @classmethod
    def from_dict(cls, d: dict) -> "Intrinsics":
        return cls(float(d["fx"]), float(d["fy"]), float(d["cx"]), float(d["cy"]),
                   int(d["width"]), int(d["height"]))

    @classmethod
    def from_fov(cls, width: int, height: int, hfov_deg: float) -> "Intrinsics":
        """Square pixels, principal point at the image centre, given horizontal field of view."""
        fx = 0.5 * width / np.tan(np.radians(hfov_deg) / 2)
        return cls(fx, fx, (width - 1) / 2, (height - 1) / 2, width, height)


@dataclass(frozen=True)
class FrameInstance:
    """One object instance seen in a frame (from meta.txt and the frame's ground truth).

    inst_id : mask value; class_id : NOCS class id (1..6); model_name : asset name;
    T_cam_obj_sim3 : (4, 4) sR|t mapping canonical (NOCS - 0.5) coordinates to the camera frame (m),
        s = metric box diagonal (the official NOCS gt_RTs); None when unknown
    nocs_extents : (3,) canonical box extents (the official gt_scales); None when unknown
    handle_visible : mug handle visibility (True for other categories)
    """

    inst_id: int
    class_id: int
    model_name: str
    T_cam_obj_sim3: np.ndarray | None = None
    nocs_extents: np.ndarray | None = None
    handle_visible: bool = True


@dataclass(frozen=True)
class Frame:
    """One frame of a sequence; optional parts are None when the source lacks them.

    index : frame number; timestamp_s : capture time (s)
    color_rgb : (H, W, 3) uint8
    depth_m : (H, W) float32 sensor depth (m), 0 where the sensor gave none
    depth_gt_m : (H, W) float32 noiseless depth (m), 0 where nothing was hit
    mask : (H, W) uint8 instance ids, 255 = background
    nocs : (H, W, 3) float32 NOCS coordinates in [0, 1], NaN outside objects
    right_rgb : (H, W, 3) uint8 right stereo image
    T_world_cam : (4, 4) ground-truth camera pose
    instances : per-instance labels and ground truth
    """

    index: int
    timestamp_s: float
    color_rgb: np.ndarray
    depth_m: np.ndarray | None = None
    depth_gt_m: np.ndarray | None = None
    mask: np.ndarray | None = None
    nocs: np.ndarray | None = None
    right_rgb: np.ndarray | None = None
    T_world_cam: np.ndarray | None = None
    instances: tuple[FrameInstance, ...] = ()


FRAME_PARTS = ("depth_m", "depth_gt_m", "mask", "nocs", "right_rgb", "T_world_cam", "instances")
"""The Frame fields besides the colour image that a reader can be asked to read or skip."""


@dataclass(frozen=True)
class ImuSamples:
    """IMU readings in the IMU body frame (../shared/CONTRACT.md).

    timestamps_s : (N,) float64 s, increasing
    gyro_rad_s : (N, 3) float64 body angular rate (rad/s)
    accel_m_s2 : (N, 3) float64 specific force (m/s^2): acceleration minus gravity, so +9.81 on
        the up axis at rest
    """

    timestamps_s: np.ndarray
    gyro_rad_s: np.ndarray
    accel_m_s2: np.ndarray

    def __post_init__(self):
        n = len(self.timestamps_s)
        if self.gyro_rad_s.shape != (n, 3) or self.accel_m_s2.shape != (n, 3):
            raise ValueError(f"IMU arrays must be (N, 3) for N = {n} timestamps, got "
                             f"{self.gyro_rad_s.shape} and {self.accel_m_s2.shape}")
        if n > 1 and not np.all(np.diff(self.timestamps_s) > 0):
            raise ValueError("IMU timestamps must increase")


@dataclass(frozen=True)
class Sequence:
    """A recording held in memory: sequence-level data, and frames loaded on demand.

    Every reader (the project's sequence folder, NOCS REAL275/CAMERA, TUM RGB-D, EuRoC) returns
    one. name : for messages; intrinsics : of the (left) colour camera; timestamps_s : (N,) s;
    load_frame : (index, parts=None) -> Frame, ``parts`` as in :meth:`frame`; T_world_cam :
    (N, 4, 4) ground-truth poses or None;
    imu : IMU readings or None; T_cam_imu : (4, 4) IMU-to-camera extrinsic or None;
    T_left_right : (4, 4) right-to-left stereo extrinsic or None; meta : source-specific facts
    (sequence.json of the project's folders, sensor settings of real recordings).
    """

    name: str
    intrinsics: Intrinsics
    timestamps_s: np.ndarray
    load_frame: object  # Callable[[int, frozenset[str] | None], Frame]
    T_world_cam: np.ndarray | None = None
    imu: ImuSamples | None = None
    T_cam_imu: np.ndarray | None = None
    T_left_right: np.ndarray | None = None
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        n = len(self.timestamps_s)
        if self.T_world_cam is not None and np.shape(self.T_world_cam) != (n, 4, 4):
            raise ValueError(f"T_world_cam must be ({n}, 4, 4), got {np.shape(self.T_world_cam)}")

    def __len__(self) -> int:
        return len(self.timestamps_s)

    def frame(self, index: int, parts: frozenset[str] | set[str] | None = None) -> Frame:
        """Frame ``index``. parts : the optional Frame fields (FRAME_PARTS) to read, the others
        stay None / empty (the SLAM reads colour and its scale cue, not the ground truth); None
        reads all the recording has. The colour image is always read."""
        if not 0 <= index < len(self):
            raise IndexError(f"{self.name}: frame {index} out of range 0..{len(self) - 1}")
        if parts is None:
            return self.load_frame(index)
        unknown = set(parts) - set(FRAME_PARTS)
        if unknown:
            raise ValueError(f"{self.name}: unknown frame parts {sorted(unknown)}, expected some of {FRAME_PARTS}")
        return self.load_frame(index, parts=frozenset(parts))


@dataclass(frozen=True)
class Keyframe:
    """One keyframe as the object stage receives it (from SLAM, or ground truth under --oracle).

    index : keyframe number (0, 1, ...); frame_index : sequence frame; timestamp_s : (s)
    T_world_cam : (4, 4) float64 camera pose (estimated, or ground truth)
    covariance_rel : (6, 6) float64 covariance of T_prev_cur (this keyframe's pose in the previous
        keyframe's frame) in gtsam Pose3 local coordinates [rot (rad), trans (m)], right
        perturbation; None for the first keyframe or when unknown (the pose graph's default)
    depth_m : (H, W) float32 metric depth (m), 0 where invalid
    mask : (H, W) uint8 instance labels, 255 = background
    nocs : (H, W, 3) float32 NOCS coordinates in [0, 1], NaN where none
    instance_ids, class_ids : per segmented instance: its mask value and NOCS class id (1..6)
    scores : per instance: segmentation confidence in [0, 1]
    handle_visible : per instance: whether a mug's handle shows (True for other categories)
    """

    index: int
    frame_index: int
    timestamp_s: float
    T_world_cam: np.ndarray
    depth_m: np.ndarray
    mask: np.ndarray
    nocs: np.ndarray
    instance_ids: tuple[int, ...] = ()
    class_ids: tuple[int, ...] = ()
    scores: tuple[float, ...] = ()
    handle_visible: tuple[bool, ...] = ()
    covariance_rel: np.ndarray | None = None

    def __post_init__(self):
        if np.shape(self.T_world_cam) != (4, 4) or not np.isfinite(self.T_world_cam).all():
            raise ValueError(f"keyframe {self.index}: T_world_cam must be a finite 4x4 matrix")
        shape = np.shape(self.depth_m)
        if len(shape) != 2 or np.shape(self.mask) != shape or np.shape(self.nocs) != (*shape, 3):
            raise ValueError(f"keyframe {self.index}: depth (H, W), mask (H, W) and nocs (H, W, 3) "
                             f"must agree, got {shape}, {np.shape(self.mask)}, {np.shape(self.nocs)}")
        n = len(self.instance_ids)
        if not (len(self.class_ids) == len(self.scores) == len(self.handle_visible) == n):
            raise ValueError(f"keyframe {self.index}: instance_ids, class_ids, scores and "
                             f"handle_visible must have one entry per instance")
        if self.covariance_rel is not None and np.shape(self.covariance_rel) != (6, 6):
            raise ValueError(f"keyframe {self.index}: covariance_rel must be 6x6")


@dataclass(frozen=True)
class ObjectObservation:
    """One segmented object in one keyframe, with its single-view pose when registration worked.

    keyframe : keyframe number; frame_index : sequence frame
    source_id : the instance's mask value in that keyframe; class_id : NOCS class id (1..6)
    score : segmentation confidence; y_symmetric : rotation about the object's y axis is not
        observable in this view (bottle, bowl, can; a mug whose handle does not show)
    box_xyxy : (4,) int64 pixel box [x0, y0, x1, y1), half-open; mask_crop : (y1-y0, x1-x0) bool,
        the mask inside the box
    T_cam_obj_sim3 : (4, 4) [sR | t], canonical (NOCS - 0.5) -> camera (m), s = box diagonal (m);
        None when registration failed
    covariance_pose3 : (6, 6) covariance of the rigid T_cam_obj in gtsam Pose3 local coordinates
        (rad, m); log_scale_variance : variance of log s; nocs_extents : (3,) NOCS box extents of
        the inlier points (diagonal ~1); all None without a pose
    n_pixels : mask pixels; n_inliers : RANSAC inliers (0 without a pose)
    failure : None, or the registration's failure reason (mvrope.objects.registration.REASON_*)
    track_id : object (track) id given by association; None before association
    """

    keyframe: int
    frame_index: int
    source_id: int
    class_id: int
    score: float
    y_symmetric: bool
    box_xyxy: np.ndarray
    mask_crop: np.ndarray
    n_pixels: int
    T_cam_obj_sim3: np.ndarray | None = None
    covariance_pose3: np.ndarray | None = None
    log_scale_variance: float | None = None
    nocs_extents: np.ndarray | None = None
    n_inliers: int = 0
    failure: str | None = None
    track_id: int | None = None

    def __post_init__(self):
        box = np.asarray(self.box_xyxy, dtype=np.int64).reshape(4)
        if np.shape(self.mask_crop) != (box[3] - box[1], box[2] - box[0]):
            raise ValueError(f"observation k={self.keyframe} id={self.source_id}: mask_crop shape "
                             f"{np.shape(self.mask_crop)} does not match box {box.tolist()}")
        if self.T_cam_obj_sim3 is not None and not np.isfinite(self.T_cam_obj_sim3).all():
            raise ValueError(f"observation k={self.keyframe} id={self.source_id}: non-finite pose")
        object.__setattr__(self, "box_xyxy", box)

    @property
    def has_pose(self) -> bool:
        return self.T_cam_obj_sim3 is not None

    @property
    def scale_m(self) -> float:
        """Metric box diagonal s (m) of the single-view estimate."""
        return float(np.cbrt(np.linalg.det(self.T_cam_obj_sim3[:3, :3])))

    @property
    def T_cam_obj(self) -> np.ndarray:
        """(4, 4) rigid [R | t] of the single-view estimate."""
        T = np.array(self.T_cam_obj_sim3, dtype=np.float64)
        T[:3, :3] /= self.scale_m
        return T


@dataclass(frozen=True)
class ObjectEstimate:
    """A fused object: pose and size in the world (reference) frame.

    object_id : track id; class_id : NOCS class id (1..6)
    T_world_obj : (4, 4) rigid pose of the canonical frame (y up, origin at the box centre)
    scale_m : metric box diagonal (m); nocs_extents : (3,) box extents in NOCS units (diagonal 1)
    y_symmetric : every view left the rotation about y free (it is then arbitrary)
    n_views : observations with a pose fused; n_inlier_views : those the robust solver kept
    covariance : (7, 7) over [Pose3 local coordinates of T_world_obj (rad, m), log scale], or None
    score : mean segmentation score of its observations
    """

    object_id: int
    class_id: int
    T_world_obj: np.ndarray
    scale_m: float
    nocs_extents: np.ndarray
    y_symmetric: bool
    n_views: int
    n_inlier_views: int
    covariance: np.ndarray | None = None
    score: float = 1.0

    @property
    def category(self) -> str:
        return CATEGORIES[self.class_id - 1]

    @property
    def size_m(self) -> np.ndarray:
        """(3,) metric box extents (m)."""
        return self.scale_m * np.asarray(self.nocs_extents, dtype=np.float64)

    @property
    def T_world_obj_sim3(self) -> np.ndarray:
        """(4, 4) [sR | t]: canonical (NOCS - 0.5) coordinates -> world (m)."""
        T = np.array(self.T_world_obj, dtype=np.float64)
        T[:3, :3] *= self.scale_m
        return T


@dataclass(frozen=True)
class RunResult:
    """What ``mvrope.pipeline.run`` returns.

    sequence_name; frame_indices : (K,) int sequence frame of each keyframe; timestamps_s : (K,)
    T_world_cam : (K, 4, 4) estimated keyframe poses (after the pose graph)
    objects : fused objects; observations : every object observation, with track ids
    ground_truth : per keyframe, the frame's ground-truth instances (empty tuples when unknown)
    T_world_cam_gt : (K, 4, 4) ground-truth keyframe poses, or None
    timings_s : wall time per stage (s); config : the resolved run configuration (with the seed)
    slam : without oracle poses, the SLAM's report: frames fed and keyframes, frames not integrated,
    loop edges, its own step timings (s) and, with the IMU, the Cramer-Rao bound of the scale
    (``scale_sigma_rel``, 1 sigma relative); None with oracle poses
    """

    sequence_name: str
    frame_indices: np.ndarray
    timestamps_s: np.ndarray
    T_world_cam: np.ndarray
    objects: tuple[ObjectEstimate, ...]
    observations: tuple[ObjectObservation, ...]
    ground_truth: tuple[tuple[FrameInstance, ...], ...]
    T_world_cam_gt: np.ndarray | None
    timings_s: dict
    config: dict
    slam: dict | None = None
