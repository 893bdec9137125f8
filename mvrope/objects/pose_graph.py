"""The object-level pose graph (MV-ROPE paper, Sec. III-C), solved with gtsam.

Nodes: one ``Pose3`` per keyframe camera (``T_world_cam``), one ``Pose3`` per object
(``T_world_obj``, the rigid canonical frame: y up, origin at the box centre) and one scalar per
object, its log box diagonal ``log s`` (m).

Why Pose3 + a log-scale scalar and not ``Similarity3`` nodes: the cameras are metric (the SLAM
is scale-aware), so an object's scale is coupled to nothing but its own observations; Sim(3)
object nodes would need a custom Sim(3)-vs-SE(3) factor (gtsam's BetweenFactorSimilarity3 wants
Sim(3) at both ends, i.e. camera nodes with a scale pinned by extra priors). Keeping the scale
apart uses gtsam's own, C++-fast BetweenFactorPose3 with the registration covariance
(``Registration.covariance_pose3_body()``) and a PriorFactorDouble per view on ``log s`` with the
registration's log-scale variance. The pose-scale correlation of one view is dropped (the
marginals are kept), which is exact when the NOCS points are centred and small otherwise.

Edges (paper eq. for the objective): camera-camera ``BetweenFactorPose3`` with the SLAM
covariance, object-camera ``BetweenFactorPose3(camera, object, T_cam_obj)`` whose error
``Log(Z^-1 T_cam^-1 T_obj)`` lives in the measured object frame (gtsam's right perturbation, the
frame of ``covariance_pose3_body``). For a view in which the object is symmetric about y the
rotation about the object y axis (tangent index 1) is freed: the y-rotation is marginalised out
of the covariance and given the information of ``free_rotation_sigma_rad`` instead, and the
measurement is first turned about its y axis to the representative nearest the current object
estimate, so that the free direction of the Logmap is the y-rotation itself (for a pure
y-rotation residual ``Log(Ry(a)) = (0, a, 0, 0, 0, 0)`` exactly).

Losses: ``l2`` (plain least squares, Levenberg-Marquardt), ``huber`` (gtsam Robust noise with
Huber on the whitened error norm, k at the chi-square quantile of the factor's dimension), and
``gnc`` (graduated non-convexity, Yang et al. 2020, gtsam.GncLMOptimizer with truncated least
squares; camera edges and camera priors are known inliers) for many gross outliers.
Initialisation: per object, the L1 geodesic median of the per-view world rotations (Weiszfeld on
SO(3), Hartley et al. CVPR 2011), with y-symmetric views turned to the median, the geometric
median of the per-view centres and the median log scale; cameras start at their given poses.
Incremental operation: :class:`IncrementalPoseGraph` (gtsam.ISAM2, Huber) as keyframes arrive.
"""

from __future__ import annotations

import functools
import logging
import time
from dataclasses import dataclass, field
from typing import Sequence

import gtsam
import numpy as np
from gtsam import symbol
from scipy.spatial.transform import Rotation

from mvrope.errors import ConfigError

logger = logging.getLogger(__name__)

LOSSES: tuple[str, ...] = ("l2", "huber", "gnc")
GNC_LOSSES: tuple[str, ...] = ("tls", "gm")
Y_ROTATION_INDEX = 1
"""Index of the rotation about the object's y axis in gtsam's Pose3 tangent [wx, wy, wz, vx, vy, vz]."""
_WEISZFELD_ITERATIONS = 100
_WEISZFELD_TOL = 1e-12
_WEISZFELD_EPS = 1e-12
_MEDOID_MAX_SAMPLES = 200
"""The medoid that starts the rotation median is searched among at most this many views (O(n^2))."""


@functools.lru_cache(maxsize=None)
def _chi2_radius(probability: float, dof: int) -> float:
    from scipy.stats import chi2  # imported here: scipy.stats costs 0.4 s of every command's start-up

    return float(np.sqrt(chi2.ppf(probability, dof)))


@dataclass(frozen=True)
class PoseGraphConfig:
    """Settings of the object-level pose graph.

    loss : l2 | huber | gnc (see the module docstring); the incremental solver uses huber for gnc
    huber_probability : Huber's k is the chi-square radius of the factor's dimension at this
        probability (k = 3.55 for a 6-D edge, 1.96 for the 1-D scale): an inlier with the
        modelled covariance is down-weighted only 5 % of the time
    gnc_loss : tls (truncated least squares) | gm (Geman-McClure)
    gnc_inlier_probability : GNC's inlier cost threshold is 0.5 chi2(p, dim) per factor
    min_object_sigma_rot_rad, min_object_sigma_m, min_log_scale_sigma : added in quadrature to
        each registration covariance. (J^T J)^-1 assumes independent pixel errors; NOCS errors
        and depth biases are correlated over an object, so one view is never as good as a few
        thousand independent pixels would say (0.2 deg, 1 mm, 0.5 % are below the per-view
        accuracy of any real sensor and predictor, so they do not blur good data)
    free_rotation_sigma_rad : sigma given to the free y-rotation of symmetric views; a residual
        angle is at most pi, so it adds < (pi / 100)^2 to the whitened cost
    camera_prior_sigma_rot_rad, camera_prior_sigma_m : prior on the first keyframe (gauge) and
        on any keyframe without a camera-camera edge
    default_camera_sigma_rot_rad, default_camera_sigma_m : camera-camera edge sigma when the
        keyframe carries no covariance
    max_iterations : Levenberg-Marquardt iterations (per GNC step)
    relinearize_threshold : ISAM2 relinearisation threshold (tangent units)
    compute_covariance : marginal covariances of the objects (gtsam.Marginals)
    """

    loss: str = "gnc"
    huber_probability: float = 0.95
    gnc_loss: str = "tls"
    gnc_inlier_probability: float = 0.99
    min_object_sigma_rot_rad: float = float(np.radians(0.2))
    min_object_sigma_m: float = 1e-3
    min_log_scale_sigma: float = 5e-3
    free_rotation_sigma_rad: float = 1e2
    camera_prior_sigma_rot_rad: float = 1e-6
    camera_prior_sigma_m: float = 1e-6
    default_camera_sigma_rot_rad: float = 1e-3
    default_camera_sigma_m: float = 1e-3
    max_iterations: int = 100
    relinearize_threshold: float = 1e-4
    compute_covariance: bool = True

    def __post_init__(self):
        if self.loss not in LOSSES:
            raise ConfigError(f"pose_graph.loss must be one of {', '.join(LOSSES)}, got {self.loss!r}")
        if self.gnc_loss not in GNC_LOSSES:
            raise ConfigError(f"pose_graph.gnc_loss must be one of {', '.join(GNC_LOSSES)}, "
                              f"got {self.gnc_loss!r}")
        for name in ("huber_probability", "gnc_inlier_probability"):
            if not 0 < getattr(self, name) < 1:
                raise ConfigError(f"pose_graph.{name} must be in (0, 1), got {getattr(self, name)}")
        for name in ("min_object_sigma_rot_rad", "min_object_sigma_m", "min_log_scale_sigma"):
            if not getattr(self, name) >= 0:
                raise ConfigError(f"pose_graph.{name} must be >= 0, got {getattr(self, name)}")
        for name in ("free_rotation_sigma_rad", "camera_prior_sigma_rot_rad", "camera_prior_sigma_m",
                     "default_camera_sigma_rot_rad", "default_camera_sigma_m", "relinearize_threshold"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"pose_graph.{name} must be > 0, got {getattr(self, name)}")
        if self.max_iterations < 1:
            raise ConfigError(f"pose_graph.max_iterations must be >= 1, got {self.max_iterations}")

    def huber_k(self, dim: int) -> float:
        return _chi2_radius(self.huber_probability, dim)


@dataclass(frozen=True)
class CameraEdge:
    """Relative pose T_i_j of keyframe j in keyframe i (4x4), covariance (6, 6) in Pose3 local
    coordinates (right perturbation of T_i_j), or None for the config's default."""

    i: int
    j: int
    T_i_j: np.ndarray
    covariance: np.ndarray | None = None


@dataclass(frozen=True)
class ObjectEdge:
    """One single-view object pose: rigid T_cam_obj (4x4) of object ``obj`` seen from keyframe
    ``camera``, its (6, 6) Pose3 covariance (rad, m; right perturbation), log s (s = box diagonal,
    m) with its variance, and whether the rotation about the object's y axis is free."""

    camera: int
    obj: int
    T_cam_obj: np.ndarray
    covariance: np.ndarray
    log_scale: float
    log_scale_variance: float
    y_symmetric: bool = False


@dataclass(frozen=True)
class PoseGraphProblem:
    """All measurements: initial camera poses (keyframe id -> T_world_cam), edges."""

    T_world_cam: dict[int, np.ndarray]
    camera_edges: tuple[CameraEdge, ...] = ()
    object_edges: tuple[ObjectEdge, ...] = ()


@dataclass(frozen=True)
class PoseGraphSolution:
    """Optimised poses (4x4), log scales, (7, 7) marginal covariances over [Pose3 local (rad, m),
    log s] (None when not computed or singular), per object edge whether the solver kept it as an
    inlier, the total graph error before and after, and the solve time (s)."""

    T_world_cam: dict[int, np.ndarray]
    T_world_obj: dict[int, np.ndarray]
    log_scale: dict[int, float]
    covariance: dict[int, np.ndarray | None] = field(default_factory=dict)
    edge_inlier: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    error_initial: float = 0.0
    error_final: float = 0.0
    solve_time_s: float = 0.0


# ------------------------------------------------------------------ SO(3) and robust averaging


def rotation_y(angle: np.ndarray | float) -> np.ndarray:
    """(..., 3, 3) rotation(s) by ``angle`` (rad) about the y axis."""
    a = np.asarray(angle, dtype=np.float64)
    c, s = np.cos(a), np.sin(a)
    R = np.zeros(a.shape + (3, 3))
    R[..., 0, 0] = c
    R[..., 0, 2] = s
    R[..., 1, 1] = 1.0
    R[..., 2, 0] = -s
    R[..., 2, 2] = c
    return R


def y_alignment_angle(R_ref: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Angle phi (rad) with R @ Ry(phi) closest to R_ref (chordal and geodesic), batched.

    Maximises trace(R_ref^T R Ry(phi)) = (M00 + M22) cos phi + (M20 - M02) sin phi + M11,
    M = R_ref^T R."""
    M = np.swapaxes(R_ref, -1, -2) @ R
    return np.arctan2(M[..., 2, 0] - M[..., 0, 2], M[..., 0, 0] + M[..., 2, 2])


def align_about_y(R_ref: np.ndarray, R: np.ndarray, y_free: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotations R_i, those with y_free turned about their y axis to be nearest R_ref."""
    R = np.array(R, dtype=np.float64)
    y_free = np.asarray(y_free, dtype=bool)
    if y_free.any():
        R[y_free] = R[y_free] @ rotation_y(y_alignment_angle(R_ref, R[y_free]))
    return R


def _so3_log(R: np.ndarray) -> np.ndarray:
    return Rotation.from_matrix(R).as_rotvec()


def _so3_exp(w: np.ndarray) -> np.ndarray:
    return Rotation.from_rotvec(w).as_matrix()


def _medoid_rotation(R: np.ndarray, y_free: np.ndarray) -> np.ndarray:
    """The sample with the least summed geodesic distance to the others (y-free ones aligned)."""
    n = len(R)
    cand = np.arange(n) if n <= _MEDOID_MAX_SAMPLES else np.linspace(0, n - 1, _MEDOID_MAX_SAMPLES).astype(int)
    M = np.einsum("aji,bjk->abik", R[cand], R)  # R_c^T R_j
    tr_full = np.trace(M, axis1=-2, axis2=-1)
    tr_free = M[..., 1, 1] + np.hypot(M[..., 0, 0] + M[..., 2, 2], M[..., 2, 0] - M[..., 0, 2])
    tr = np.where(y_free[None, :], tr_free, tr_full)
    angle = np.arccos(np.clip((tr - 1) / 2, -1.0, 1.0))
    return R[cand[int(np.argmin(angle.sum(axis=1)))]]


def _weiszfeld_step(v: np.ndarray) -> np.ndarray:
    """Weiszfeld step from the current estimate, given the samples as (N, d) tangent vectors
    at it, with the Vardi-Zhang (PNAS 2000) rule at a sample: samples at the estimate (|v| ~ 0)
    hold it with their count, and it moves only by the part of the pull that exceeds them."""
    norm = np.linalg.norm(v, axis=1)
    away = norm > _WEISZFELD_EPS
    if not away.any():
        return np.zeros(v.shape[1])
    w = 1.0 / norm[away]
    step = (w[:, None] * v[away]).sum(axis=0) / w.sum()
    n_here = int((~away).sum())
    if n_here:
        pull = np.linalg.norm((w[:, None] * v[away]).sum(axis=0))
        step *= max(0.0, 1.0 - n_here / pull) if pull > 0 else 0.0
    return step


def robust_rotation_mean(R: np.ndarray, y_free: np.ndarray | None = None) -> np.ndarray:
    """L1 geodesic median of rotations (N, 3, 3) (Hartley, Aftab, Trumpf, CVPR 2011, Weiszfeld
    on SO(3)), started at the medoid; samples with y_free are turned about their y axis to the
    current estimate at every step. Breakdown point 50 %."""
    R = np.asarray(R, dtype=np.float64)
    y_free = np.zeros(len(R), dtype=bool) if y_free is None else np.asarray(y_free, dtype=bool)
    if len(R) == 0:
        raise ValueError("robust_rotation_mean: no rotations")
    estimate = _medoid_rotation(R, y_free)
    for _ in range(_WEISZFELD_ITERATIONS):
        aligned = align_about_y(estimate, R, y_free)
        delta = _weiszfeld_step(_so3_log(np.swapaxes(estimate, -1, -2)[None] @ aligned))
        estimate = estimate @ _so3_exp(delta)
        if np.linalg.norm(delta) < _WEISZFELD_TOL:
            break
    return estimate


def geometric_median(points: np.ndarray) -> np.ndarray:
    """(3,) point minimising the summed Euclidean distance to (N, 3) points (Weiszfeld 1937,
    with the Vardi-Zhang rule), started at the coordinate-wise median."""
    points = np.asarray(points, dtype=np.float64)
    estimate = np.median(points, axis=0)
    for _ in range(_WEISZFELD_ITERATIONS):
        delta = _weiszfeld_step(points - estimate)
        estimate = estimate + delta
        if np.linalg.norm(delta) < _WEISZFELD_TOL:
            break
    return estimate


def initial_object_poses(problem: PoseGraphProblem) -> dict[int, tuple[np.ndarray, float]]:
    """Per object: (T_world_obj (4x4) by robust averaging of the per-view world poses, median log s)."""
    by_object: dict[int, list[ObjectEdge]] = {}
    for e in problem.object_edges:
        by_object.setdefault(e.obj, []).append(e)
    out = {}
    for obj, edges in by_object.items():
        T = np.stack([problem.T_world_cam[e.camera] @ e.T_cam_obj for e in edges])
        free = np.array([e.y_symmetric for e in edges])
        T_world_obj = np.eye(4)
        T_world_obj[:3, :3] = robust_rotation_mean(T[:, :3, :3], free)
        T_world_obj[:3, 3] = geometric_median(T[:, :3, 3])
        out[obj] = (T_world_obj, float(np.median([e.log_scale for e in edges])))
    return out


# ------------------------------------------------------------------ factors


def camera_key(i: int) -> int:
    return symbol("c", i)


def object_key(k: int) -> int:
    return symbol("o", k)


def scale_key(k: int) -> int:
    return symbol("s", k)


def _pose3(T: np.ndarray) -> gtsam.Pose3:
    T = np.asarray(T, dtype=np.float64)
    # re-orthonormalise (nearest rotation): gtsam's Rot3 keeps whatever matrix it is given
    return gtsam.Pose3(gtsam.Rot3.ClosestTo(T[:3, :3]), T[:3, 3])


def object_edge_information(covariance: np.ndarray, y_symmetric: bool,
                            config: PoseGraphConfig) -> np.ndarray:
    """(6, 6) information of an object-camera edge: covariance plus the floors; for a y-symmetric
    view the y-rotation is marginalised out and given 1 / free_rotation_sigma_rad^2."""
    floor = np.array([config.min_object_sigma_rot_rad] * 3 + [config.min_object_sigma_m] * 3) ** 2
    cov = 0.5 * (covariance + covariance.T) + np.diag(floor)
    if not y_symmetric:
        return np.linalg.inv(cov)
    keep = [i for i in range(6) if i != Y_ROTATION_INDEX]
    info = np.zeros((6, 6))
    info[np.ix_(keep, keep)] = np.linalg.inv(cov[np.ix_(keep, keep)])
    info[Y_ROTATION_INDEX, Y_ROTATION_INDEX] = config.free_rotation_sigma_rad ** -2
    return 0.5 * (info + info.T)


def _robust(noise, dim: int, loss: str, config: PoseGraphConfig):
    if loss != "huber":
        return noise
    return gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(config.huber_k(dim)), noise)


def _camera_edge_noise(covariance: np.ndarray | None, config: PoseGraphConfig):
    if covariance is None:
        sig = [config.default_camera_sigma_rot_rad] * 3 + [config.default_camera_sigma_m] * 3
        return gtsam.noiseModel.Diagonal.Sigmas(np.array(sig))
    return gtsam.noiseModel.Gaussian.Covariance(0.5 * (covariance + covariance.T))


def _camera_prior_noise(config: PoseGraphConfig):
    sig = [config.camera_prior_sigma_rot_rad] * 3 + [config.camera_prior_sigma_m] * 3
    return gtsam.noiseModel.Diagonal.Sigmas(np.array(sig))


def canonical_measurement(edge: ObjectEdge, T_world_cam: np.ndarray, T_world_obj: np.ndarray) -> np.ndarray:
    """The edge's T_cam_obj, turned about the object y axis to match the estimate when y is free."""
    Z = np.array(edge.T_cam_obj, dtype=np.float64)
    if edge.y_symmetric:
        R_pred = T_world_cam[:3, :3].T @ T_world_obj[:3, :3]
        Z[:3, :3] = Z[:3, :3] @ rotation_y(y_alignment_angle(R_pred, Z[:3, :3]))
    return Z


def _object_factors(edge: ObjectEdge, T_world_cam: np.ndarray, T_world_obj: np.ndarray,
                    loss: str, config: PoseGraphConfig):
    """(pose factor, scale factor) of one object edge."""
    Z = canonical_measurement(edge, T_world_cam, T_world_obj)
    info = object_edge_information(edge.covariance, edge.y_symmetric, config)
    pose_noise = _robust(gtsam.noiseModel.Gaussian.Information(info), 6, loss, config)
    pose = gtsam.BetweenFactorPose3(camera_key(edge.camera), object_key(edge.obj), _pose3(Z), pose_noise)
    sigma = np.sqrt(max(edge.log_scale_variance, 0.0) + config.min_log_scale_sigma ** 2)
    scale_noise = _robust(gtsam.noiseModel.Isotropic.Sigma(1, sigma), 1, loss, config)
    scale = gtsam.PriorFactorDouble(scale_key(edge.obj), float(edge.log_scale), scale_noise)
    return pose, scale


def _check_problem(problem: PoseGraphProblem) -> None:
    for e in problem.camera_edges:
        if e.i not in problem.T_world_cam or e.j not in problem.T_world_cam:
            raise ValueError(f"camera edge {e.i}->{e.j}: unknown keyframe")
    for e in problem.object_edges:
        if e.camera not in problem.T_world_cam:
            raise ValueError(f"object edge of object {e.obj}: unknown keyframe {e.camera}")
        if not (np.isfinite(e.T_cam_obj).all() and np.isfinite(e.covariance).all()
                and np.isfinite(e.log_scale)):
            raise ValueError(f"object edge of object {e.obj} in keyframe {e.camera}: non-finite values")


@dataclass
class _Graph:
    graph: gtsam.NonlinearFactorGraph
    values: gtsam.Values
    pose_factor: list[int]
    scale_factor: list[int]
    known_inliers: list[int]


def build_graph(problem: PoseGraphProblem, config: PoseGraphConfig, loss: str | None = None) -> _Graph:
    """The factor graph and its initial values (see the module docstring)."""
    _check_problem(problem)
    loss = config.loss if loss is None else loss
    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    known: list[int] = []
    has_edge_in = {e.j for e in problem.camera_edges}
    first = min(problem.T_world_cam) if problem.T_world_cam else None
    for i, T in sorted(problem.T_world_cam.items()):
        values.insert(camera_key(i), _pose3(T))
        if i == first or i not in has_edge_in:
            known.append(graph.size())
            graph.add(gtsam.PriorFactorPose3(camera_key(i), _pose3(T), _camera_prior_noise(config)))
    for e in problem.camera_edges:
        known.append(graph.size())
        graph.add(gtsam.BetweenFactorPose3(camera_key(e.i), camera_key(e.j), _pose3(e.T_i_j),
                                           _camera_edge_noise(e.covariance, config)))
    init = initial_object_poses(problem)
    for obj, (T_world_obj, log_s) in sorted(init.items()):
        values.insert(object_key(obj), _pose3(T_world_obj))
        values.insert(scale_key(obj), float(log_s))
    pose_idx, scale_idx = [], []
    for e in problem.object_edges:
        pose, scale = _object_factors(e, problem.T_world_cam[e.camera], init[e.obj][0], loss, config)
        pose_idx.append(graph.size())
        graph.add(pose)
        scale_idx.append(graph.size())
        graph.add(scale)
    return _Graph(graph, values, pose_idx, scale_idx, known)


def _gaussian_copy(graph: gtsam.NonlinearFactorGraph, keep: np.ndarray | None) -> gtsam.NonlinearFactorGraph:
    """The graph with robust losses removed (and only the factors where ``keep``)."""
    out = gtsam.NonlinearFactorGraph()
    for idx in range(graph.size()):
        if keep is not None and not keep[idx]:
            continue
        f = graph.at(idx)
        noise = f.noiseModel()
        if isinstance(noise, gtsam.noiseModel.Robust):
            f = f.cloneWithNewNoiseModel(noise.noise())
        out.add(f)
    return out


def _extract(values: gtsam.Values, problem: PoseGraphProblem, objects) -> tuple[dict, dict, dict]:
    cams = {i: values.atPose3(camera_key(i)).matrix() for i in problem.T_world_cam}
    objs = {k: values.atPose3(object_key(k)).matrix() for k in objects}
    scales = {k: float(values.atDouble(scale_key(k))) for k in objects}
    return cams, objs, scales


def _covariances(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, objects) -> dict:
    """Marginal (7, 7) covariance per object; None for an object the graph no longer constrains (GNC
    dropped every factor on its pose or its scale: its keys are not in the graph's Bayes tree)."""
    out: dict[int, np.ndarray | None] = {k: None for k in objects}
    in_graph = set(graph.keyVector())
    try:
        marginals = gtsam.Marginals(graph, values)
    except RuntimeError as exc:  # gtsam's IndeterminantLinearSystemException
        logger.warning("pose graph: no marginal covariances (%s)", " ".join(str(exc).split())[:200])
        return out
    for k in objects:
        if object_key(k) not in in_graph or scale_key(k) not in in_graph:
            logger.info("pose graph: object %d has no inlier factor left on its pose or scale: no covariance", k)
            continue
        cov = np.zeros((7, 7))
        cov[:6, :6] = marginals.marginalCovariance(object_key(k))
        cov[6, 6] = marginals.marginalCovariance(scale_key(k))[0, 0]
        out[k] = cov if np.isfinite(cov).all() else None
    return out


def solve_pose_graph(problem: PoseGraphProblem, config: PoseGraphConfig) -> PoseGraphSolution:
    """Batch solve: Levenberg-Marquardt (l2, huber) or GNC-TLS/GM (gnc); see the module docstring."""
    start = time.perf_counter()
    if not problem.T_world_cam:
        return PoseGraphSolution({}, {}, {}, solve_time_s=time.perf_counter() - start)
    g = build_graph(problem, config)
    objects = sorted({e.obj for e in problem.object_edges})
    error_initial = g.graph.error(g.values)
    lm = gtsam.LevenbergMarquardtParams()
    lm.setMaxIterations(config.max_iterations)
    if config.loss == "gnc" and g.pose_factor:
        params = gtsam.GncLMParams(lm)
        params.setLossType(gtsam.GncLossType.TLS if config.gnc_loss == "tls" else gtsam.GncLossType.GM)
        params.setKnownInliers(g.known_inliers)
        optimizer = gtsam.GncLMOptimizer(g.graph, g.values, params)
        optimizer.setInlierCostThresholdsAtProbability(config.gnc_inlier_probability)
        result = optimizer.optimize()
        weights = np.asarray(optimizer.getWeights())
        keep = weights > 0.5
        final_graph = _gaussian_copy(g.graph, keep)
        inlier = keep[g.pose_factor]
    else:
        result = gtsam.LevenbergMarquardtOptimizer(g.graph, g.values, lm).optimize()
        final_graph = g.graph
        if config.loss == "huber":
            k = config.huber_k(6)
            inlier = np.array([np.linalg.norm(g.graph.at(i).whitenedError(result)) <= k for i in g.pose_factor],
                              dtype=bool)
        else:
            inlier = np.ones(len(g.pose_factor), dtype=bool)
    cams, objs, scales = _extract(result, problem, objects)
    cov = _covariances(final_graph, result, objects) if config.compute_covariance else {k: None for k in objects}
    return PoseGraphSolution(cams, objs, scales, cov, inlier, float(error_initial),
                             float(final_graph.error(result)), time.perf_counter() - start)


# ------------------------------------------------------------------ incremental (ISAM2)


class IncrementalPoseGraph:
    """The same graph grown one keyframe at a time and solved by gtsam.ISAM2 (Kaess et al. 2012).

    The loss is the config's, except that gnc (a batch method) becomes huber. A new object starts
    at its first view; a y-symmetric view is turned to the current estimate when it is added.
    """

    def __init__(self, config: PoseGraphConfig):
        self.config = config
        self._loss = "huber" if config.loss == "gnc" else config.loss
        params = gtsam.ISAM2Params()
        params.setRelinearizeThreshold(config.relinearize_threshold)
        params.relinearizeSkip = 1
        self._isam = gtsam.ISAM2(params)
        self._estimate = gtsam.Values()
        self._cameras: list[int] = []
        self._objects: set[int] = set()
        self.update_time_s = 0.0

    @property
    def cameras(self) -> list[int]:
        return list(self._cameras)

    @property
    def objects(self) -> list[int]:
        return sorted(self._objects)

    def add_keyframe(self, camera: int, T_world_cam: np.ndarray, camera_edge: CameraEdge | None,
                     object_edges: Sequence[ObjectEdge] = ()) -> None:
        """Add keyframe ``camera`` (initial pose T_world_cam), its edge from an earlier keyframe
        (None: anchored by a prior at T_world_cam) and its object edges; one ISAM2 update."""
        start = time.perf_counter()
        if camera in self._cameras:
            raise ValueError(f"keyframe {camera} was already added")
        graph = gtsam.NonlinearFactorGraph()
        values = gtsam.Values()
        if camera_edge is None:
            graph.add(gtsam.PriorFactorPose3(camera_key(camera), _pose3(T_world_cam),
                                             _camera_prior_noise(self.config)))
            T_cam = np.asarray(T_world_cam, dtype=np.float64)
        else:
            if camera_edge.j != camera or camera_edge.i not in self._cameras:
                raise ValueError(f"camera edge {camera_edge.i}->{camera_edge.j} does not end at the new "
                                 f"keyframe {camera} from a known one")
            graph.add(gtsam.BetweenFactorPose3(camera_key(camera_edge.i), camera_key(camera),
                                               _pose3(camera_edge.T_i_j),
                                               _camera_edge_noise(camera_edge.covariance, self.config)))
            T_cam = np.asarray(T_world_cam, dtype=np.float64)
        values.insert(camera_key(camera), _pose3(T_cam))
        for e in object_edges:
            if e.camera != camera:
                raise ValueError(f"object edge of keyframe {e.camera} added with keyframe {camera}")
            if e.obj in self._objects:
                T_obj = self._estimate.atPose3(object_key(e.obj)).matrix()
            else:
                T_obj = T_cam @ e.T_cam_obj
                values.insert(object_key(e.obj), _pose3(T_obj))
                values.insert(scale_key(e.obj), float(e.log_scale))
                self._objects.add(e.obj)
            for f in _object_factors(e, T_cam, T_obj, self._loss, self.config):
                graph.add(f)
        self._isam.update(graph, values)
        self._cameras.append(camera)
        self._estimate = self._isam.calculateEstimate()
        self.update_time_s += time.perf_counter() - start

    def refine(self, iterations: int = 1) -> None:
        """Extra ISAM2 iterations without new factors (relinearise, re-solve)."""
        start = time.perf_counter()
        for _ in range(iterations):
            self._isam.update()
        self._estimate = self._isam.calculateEstimate()
        self.update_time_s += time.perf_counter() - start

    def object_pose(self, obj: int) -> tuple[np.ndarray, float] | None:
        """Current (T_world_obj, log s) of an object, or None if it has no views yet."""
        if obj not in self._objects:
            return None
        return (self._estimate.atPose3(object_key(obj)).matrix(),
                float(self._estimate.atDouble(scale_key(obj))))

    def solution(self) -> PoseGraphSolution:
        """The current estimate (no covariances, no inlier flags)."""
        cams = {i: self._estimate.atPose3(camera_key(i)).matrix() for i in self._cameras}
        objs = {k: self._estimate.atPose3(object_key(k)).matrix() for k in self._objects}
        scales = {k: float(self._estimate.atDouble(scale_key(k))) for k in self._objects}
        return PoseGraphSolution(cams, objs, scales, solve_time_s=self.update_time_s)
