"""Cramer-Rao lower bound on the metric scale a visual trajectory takes from an IMU.

The visual side gives the keyframes' camera rotations exactly and their camera centres up to one
scale: c_k = s * c_k_true (about the world origin; the IMU terms only see position differences,
so the anchor of the scaling does not change the bound), optionally with isotropic position noise
of std ``visual_sigma_m`` (metric) per keyframe and axis, independent between keyframes. The IMU
position follows from the metric lever arm: p_imu_k = c_k + R_world_cam_k p_cam_imu (the
extrinsic is not scaled).

Unknowns z (the columns of :class:`ScaleSystem`), all zero at the truth:
  ``s``: relative scale error (s / s_true - 1);
  ``tilt_x``, ``tilt_y``: the gravity direction, as the rotation Exp((tilt_x, tilt_y, 0)) (rad)
  of the navigation frame about the world x and y axes (R_nav_world; yaw is a gauge);
  per keyframe k: ``c{k}.*`` the metric camera centre's offset (m, only when visual_sigma_m > 0),
  ``v{k}.*`` the IMU velocity (m/s, navigation frame), ``ba{k}.*`` / ``bg{k}.*`` the
  accelerometer (m/s^2) / gyroscope (rad/s) bias, a random walk between keyframes, with a zero
  mean prior on the first keyframe's (a prior std of 0 makes that bias known: no column).
Measurements: gtsam's CombinedImuFactor between consecutive keyframes (Forster et al. 2017, TRO;
the combined 15x15 covariance carries the bias random walk), linearised at the truth, plus the
bias prior and the visual position rows. gtsam's Pose3 chart is [rot, trans] with the right
perturbation T Exp(xi), so a camera centre offset dc moves the pose by xi_trans = R_world_imu^T dc,
and a tilt theta by Ad(T^-1) [theta; 0] (a left rotation of every pose and velocity).

The bound is the inverse of the Fisher information J^T J of the whitened linear system
(Kay, "Fundamentals of Statistical Signal Processing: Estimation Theory", 1993, eq. 3.31 for the
linear Gaussian model, where it is attained by the least-squares estimate).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import gtsam
import numpy as np
import scipy.sparse
import scipy.sparse.linalg

from mvrope.slam.imu_preintegration import ImuNoise, preintegrate
from mvrope.slam.lie import skew
from mvrope.slam.scale_imu import _B, _V, _X  # gtsam keys of the IMU terms
from mvrope.types import ImuSamples

log = logging.getLogger(__name__)

GLOBAL_COLUMNS = ("s", "tilt_x", "tilt_y")
"""The first three unknowns of every system."""
_TILT = np.eye(3)[:, :2]
"""Tilt (2,) -> rotation vector about the world x and y axes."""
_STATE_FIT_ITERATIONS = 2
"""Gauss-Newton rounds of the velocity / bias fit at the true poses (the IMU terms are linear in
the velocities and, to gtsam's first-order bias correction, in the biases: one round is exact)."""


@dataclass(frozen=True)
class ScaleSystem:
    """The whitened linear system A z = b at the linearisation point (least squares in z).

    A : (M, n) scipy.sparse.csr_matrix, rows whitened (unit variance); b : (M,) minus the whitened
    residual at the linearisation point (zero for exact readings at the truth);
    columns : (n,) names of the unknowns (module docstring); n_keyframes; span_s : last minus first
    keyframe time (s); velocity_world_imu : (K, 3) m/s and bias : (K, 6) (accel, gyro) at which it
    is linearised.
    """

    A: scipy.sparse.csr_matrix
    b: np.ndarray
    columns: tuple[str, ...]
    n_keyframes: int
    span_s: float
    velocity_world_imu: np.ndarray
    bias: np.ndarray

    def index(self, name: str) -> int:
        return self.columns.index(name)


@dataclass(frozen=True)
class ScaleBound:
    """Cramer-Rao bound of the scale and gravity direction.

    sigma_rel : std of s / s_true (dimensionless; 0.01 = 1 %);
    sigma_rel_known_gravity : the same with the gravity direction known;
    sigma_tilt_rad : (2,) std of the gravity tilt about world x and y (rad);
    sigma_bias_first : (6,) std of the first keyframe's bias (accel m/s^2, gyro rad/s; 0 where known);
    covariance_global : (3, 3) covariance of (s, tilt_x, tilt_y), the other unknowns marginalised;
    n_keyframes; span_s : keyframe time span (s); n_unknowns : columns of the system.
    """

    sigma_rel: float
    sigma_rel_known_gravity: float
    sigma_tilt_rad: np.ndarray
    sigma_bias_first: np.ndarray
    covariance_global: np.ndarray
    n_keyframes: int
    span_s: float
    n_unknowns: int


@dataclass(frozen=True)
class ScaleStep:
    """The efficient estimate: one Gauss-Newton step from the linearisation point.

    scale_rel_error : s_hat / s_true - 1; tilt_rad : (2,) estimated tilt about world x, y (rad).
    """

    scale_rel_error: float
    tilt_rad: np.ndarray


def _check_inputs(times, T_world_cam, T_cam_imu, imu, velocity):
    times = np.asarray(times, dtype=np.float64)
    T_world_cam = np.asarray(T_world_cam, dtype=np.float64)
    K = len(times)
    if times.ndim != 1 or K < 3:
        raise ValueError(f"keyframe_times_s must be (K,) with K >= 3, got shape {times.shape}")
    if not np.all(np.diff(times) > 0):
        raise ValueError("keyframe_times_s must increase")
    if T_world_cam.shape != (K, 4, 4):
        raise ValueError(f"T_world_cam must be ({K}, 4, 4), got {T_world_cam.shape}")
    T_cam_imu = np.eye(4) if T_cam_imu is None else np.asarray(T_cam_imu, dtype=np.float64)
    if T_cam_imu.shape != (4, 4):
        raise ValueError(f"T_cam_imu must be (4, 4), got {T_cam_imu.shape}")
    if not isinstance(imu, ImuSamples):
        raise TypeError(f"imu must be ImuSamples, got {type(imu).__name__}")
    if velocity is not None:
        velocity = np.asarray(velocity, dtype=np.float64)
        if velocity.shape != (K, 3):
            raise ValueError(f"velocity_world_imu must be ({K}, 3), got {velocity.shape}")
    return times, T_world_cam, T_cam_imu, velocity


def _prior_sigmas(noise: ImuNoise, span_s: float, bias_prior_sigmas):
    if bias_prior_sigmas is None:
        return noise.bias_sigmas(span_s)
    accel, gyro = (float(x) for x in bias_prior_sigmas)
    if not (accel >= 0 and gyro >= 0 and np.isfinite(accel) and np.isfinite(gyro)):
        raise ValueError(f"bias_prior_sigmas must be two finite numbers >= 0, got {bias_prior_sigmas}")
    return accel, gyro


def _column_names(K: int, with_centres: bool, prior_accel: float, prior_gyro: float):
    """Names of all columns, and the mask of those kept (the first bias's known components dropped)."""
    names = list(GLOBAL_COLUMNS)
    for k in range(K):
        if with_centres:
            names += [f"c{k}.{a}" for a in "xyz"]
        names += [f"v{k}.{a}" for a in "xyz"]
        names += [f"ba{k}.{a}" for a in "xyz"] + [f"bg{k}.{a}" for a in "xyz"]
    keep = np.ones(len(names), dtype=bool)
    m = 12 if with_centres else 9
    first_bias = 3 + m - 6
    if prior_accel == 0:
        keep[first_bias:first_bias + 3] = False
    if prior_gyro == 0:
        keep[first_bias + 3:first_bias + 6] = False
    return names, keep


def scale_system(keyframe_times_s: np.ndarray, T_world_cam: np.ndarray, T_cam_imu: np.ndarray | None,
                 imu: ImuSamples, noise: ImuNoise, *, visual_sigma_m: float = 0.0,
                 velocity_world_imu: np.ndarray | None = None, bias: np.ndarray | None = None,
                 bias_prior_sigmas: tuple[float, float] | None = None,
                 visual_offsets_m: np.ndarray | None = None) -> ScaleSystem:
    """The whitened linear system of the scale problem (module docstring) at the true poses.

    keyframe_times_s : (K,) s, K >= 3; T_world_cam : (K, 4, 4) true camera poses (world z up);
    T_cam_imu : (4, 4) IMU-to-camera extrinsic (None: identity, the poses are the IMU's own and
    the scale acts on the IMU positions); imu : readings (IMU body frame) covering the keyframes;
    noise : densities and bias priors; visual_sigma_m : per-keyframe visual position std (m), 0 =
    the visual shape is exact up to scale; velocity_world_imu : (K, 3) true IMU velocities (m/s,
    world), None: fitted with the biases to the readings at the true poses; bias : (K, 6) bias
    linearisation point (accel, gyro) with given velocities, None: zero; bias_prior_sigmas : (accel m/s^2,
    gyro rad/s) prior std of the first keyframe's bias, None: noise.bias_sigmas(span) as the dense
    BA's prior (turn-on bias plus the random walk over the keyframes' span), 0: known;
    visual_offsets_m : (K, 3) the visual camera centres' error (m) in b (for Monte Carlo), None: 0.
    """
    times, T_world_cam, T_cam_imu, velocity = _check_inputs(keyframe_times_s, T_world_cam, T_cam_imu, imu,
                                                            velocity_world_imu)
    if not (np.isfinite(visual_sigma_m) and visual_sigma_m >= 0):
        raise ValueError(f"visual_sigma_m must be a finite number >= 0, got {visual_sigma_m}")
    K = len(times)
    span_s = float(times[-1] - times[0])
    prior_accel, prior_gyro = _prior_sigmas(noise, span_s, bias_prior_sigmas)
    T_world_imu = T_world_cam @ T_cam_imu
    pims = [preintegrate(imu, times[k], times[k + 1], noise) for k in range(K - 1)]
    if velocity is None:
        velocity, bias = _fit_states(times, T_world_cam, T_world_imu, pims, prior_accel, prior_gyro)
    bias = np.zeros((K, 6)) if bias is None else np.asarray(bias, dtype=np.float64)
    if bias.shape != (K, 6):
        raise ValueError(f"bias must be ({K}, 6), got {bias.shape}")
    return _assemble(times, T_world_cam, T_world_imu, pims, velocity, bias, float(visual_sigma_m),
                     prior_accel, prior_gyro, visual_offsets_m)


def _assemble(times, T_world_cam, T_world_imu, pims, velocity, bias, visual_sigma_m, prior_accel, prior_gyro,
              visual_offsets_m) -> ScaleSystem:
    K = len(times)
    with_centres = visual_sigma_m > 0
    names, keep = _column_names(K, with_centres, prior_accel, prior_gyro)
    m = 12 if with_centres else 9
    c_true = T_world_cam[:, :3, 3]
    values = gtsam.Values()
    for k in range(K):
        values.insert(_X(k), gtsam.Pose3(T_world_imu[k]))
        values.insert(_V(k), velocity[k])
        values.insert(_B(k), gtsam.imuBias.ConstantBias(bias[k, :3], bias[k, 3:]))

    def key_map(key) -> tuple[np.ndarray, np.ndarray]:
        """(columns (c,), d(gtsam tangent of key)/d z[columns] (dim, c)) for one variable."""
        char, k = chr(gtsam.Symbol(key).chr()), gtsam.Symbol(key).index()
        base = 3 + m * k
        off = 3 if with_centres else 0
        if char == "x":
            R_wi = T_world_imu[k, :3, :3]
            tilt = gtsam.Pose3(T_world_imu[k]).inverse().AdjointMap()[:, :3] @ _TILT
            if with_centres:
                block = np.zeros((6, 5))
                block[:, :2] = tilt
                block[3:, 2:] = R_wi.T
                return np.r_[1, 2, base:base + 3], block
            block = np.zeros((6, 3))
            block[3:, 0] = R_wi.T @ c_true[k]
            block[:, 1:] = tilt
            return np.arange(3), block
        if char == "v":
            block = np.hstack([-skew(velocity[k]) @ _TILT, np.eye(3)])
            return np.r_[1, 2, base + off:base + off + 3], block
        return np.arange(base + off + 3, base + off + 9), np.eye(6)

    rows, cols, data, rhs = [], [], [], []
    row = 0
    for k, pim in enumerate(pims):
        factor = gtsam.CombinedImuFactor(_X(k), _V(k), _X(k + 1), _V(k + 1), _B(k), _B(k + 1), pim)
        lin = factor.linearize(values)
        A, b = lin.jacobian()
        at = 0
        for key in lin.keys():
            c, block = key_map(key)
            dim = block.shape[0]
            local = A[:, at:at + dim] @ block
            at += dim
            r, cc = np.indices(local.shape)
            rows.append(row + r.ravel())
            cols.append(c[cc.ravel()])
            data.append(local.ravel())
        rhs.append(b)
        row += A.shape[0]
    # Prior on the first keyframe's bias, zero mean (a known component has no column).
    base = 3 + (3 if with_centres else 0) + 3  # keyframe 0's block: [c (3)], v (3), ba (3), bg (3)
    for axis, sigma in zip(range(6), [prior_accel] * 3 + [prior_gyro] * 3):
        if sigma > 0:
            rows.append(np.array([row]))
            cols.append(np.array([base + axis]))
            data.append(np.array([1.0 / sigma]))
            rhs.append(np.array([-bias[0, axis] / sigma]))
            row += 1
    if with_centres:
        offsets = np.zeros((K, 3)) if visual_offsets_m is None else np.asarray(visual_offsets_m, dtype=np.float64)
        if offsets.shape != (K, 3):
            raise ValueError(f"visual_offsets_m must be ({K}, 3), got {offsets.shape}")
        for k in range(K):
            c0 = 3 + m * k
            for a in range(3):  # residual (c_k - s c_visual_k) / sigma, c_visual = c_true + offset
                rows.append(np.array([row, row]))
                cols.append(np.array([c0 + a, 0]))
                data.append(np.array([1.0, -c_true[k, a]]) / visual_sigma_m)
                rhs.append(np.array([offsets[k, a] / visual_sigma_m]))
                row += 1
    n_all = len(names)
    A = scipy.sparse.coo_matrix((np.concatenate(data), (np.concatenate(rows), np.concatenate(cols))),
                                shape=(row, n_all)).tocsc()[:, np.flatnonzero(keep)].tocsr()
    return ScaleSystem(A=A, b=np.concatenate(rhs), columns=tuple(np.asarray(names)[keep]), n_keyframes=K,
                       span_s=float(times[-1] - times[0]), velocity_world_imu=velocity, bias=bias)


def _fit_states(times, T_world_cam, T_world_imu, pims, prior_accel, prior_gyro):
    """Velocities (K, 3) and biases (K, 6) that best explain the readings at the true poses, scale
    and gravity (least squares over the velocity and bias columns alone)."""
    K = len(times)
    p = T_world_imu[:, :3, 3]
    velocity = np.gradient(p, times, axis=0)
    bias = np.zeros((K, 6))
    for _ in range(_STATE_FIT_ITERATIONS):
        system = _assemble(times, T_world_cam, T_world_imu, pims, velocity, bias, 0.0, prior_accel, prior_gyro, None)
        free = [i for i, name in enumerate(system.columns) if name[0] in "vb"]
        A = system.A[:, free]
        dz = scipy.sparse.linalg.spsolve((A.T @ A).tocsc(), A.T @ system.b)
        step = dict(zip((system.columns[i] for i in free), dz))
        for k in range(K):
            velocity[k] += [step[f"v{k}.{a}"] for a in "xyz"]
            bias[k] += [step.get(f"{kind}{k}.{a}", 0.0) for kind in ("ba", "bg") for a in "xyz"]
    return velocity, bias


def _normal_factor(system: ScaleSystem):
    """Sparse LU of the Fisher information A^T A."""
    try:
        return scipy.sparse.linalg.splu((system.A.T @ system.A).tocsc())
    except RuntimeError as exc:  # exactly singular: some unknown is not observed at all
        raise ValueError(f"scale problem is singular ({exc}): too few keyframes or no motion") from exc


def bound_from_system(system: ScaleSystem) -> ScaleBound:
    """The Cramer-Rao bound of a :class:`ScaleSystem` (inverse Fisher information J^T J)."""
    bias_names = [f"{kind}0.{a}" for kind in ("ba", "bg") for a in "xyz"]
    present = [name for name in bias_names if name in system.columns]
    wanted = [system.index(name) for name in (*GLOBAL_COLUMNS, *present)]
    E = np.zeros((system.A.shape[1], len(wanted)))
    E[wanted, np.arange(len(wanted))] = 1.0
    cov = _normal_factor(system).solve(E)[wanted]
    if not np.all(np.isfinite(cov)) or np.any(np.diag(cov) <= 0):
        raise ValueError("scale problem is singular: too few keyframes or no motion")
    cov_global = 0.5 * (cov[:3, :3] + cov[:3, :3].T)
    known_gravity = cov_global[0, 0] - cov_global[0, 1:] @ np.linalg.solve(cov_global[1:, 1:], cov_global[1:, 0])
    sigma_bias = np.zeros(6)
    diag = np.sqrt(np.diag(cov))
    for i, name in enumerate(present):
        sigma_bias[bias_names.index(name)] = diag[3 + i]
    bound = ScaleBound(sigma_rel=float(diag[0]), sigma_rel_known_gravity=float(np.sqrt(max(known_gravity, 0.0))),
                       sigma_tilt_rad=diag[1:3].copy(), sigma_bias_first=sigma_bias, covariance_global=cov_global,
                       n_keyframes=system.n_keyframes, span_s=system.span_s, n_unknowns=system.A.shape[1])
    log.debug("IMU scale bound: %.3g %% over %d keyframes, %.2f s", 100 * bound.sigma_rel, bound.n_keyframes,
              bound.span_s)
    return bound


def imu_scale_bound(keyframe_times_s: np.ndarray, T_world_cam: np.ndarray, T_cam_imu: np.ndarray | None,
                    imu: ImuSamples, noise: ImuNoise, *, visual_sigma_m: float = 0.0,
                    velocity_world_imu: np.ndarray | None = None,
                    bias_prior_sigmas: tuple[float, float] | None = None) -> ScaleBound:
    """Cramer-Rao lower bound on the relative metric scale from the IMU; arguments as in
    :func:`scale_system` (pass the noise-free readings, or measured ones: the information hardly
    depends on the noise)."""
    return bound_from_system(scale_system(keyframe_times_s, T_world_cam, T_cam_imu, imu, noise,
                                          visual_sigma_m=visual_sigma_m, velocity_world_imu=velocity_world_imu,
                                          bias_prior_sigmas=bias_prior_sigmas))


def linearised_scale_step(system: ScaleSystem) -> ScaleStep:
    """The least-squares step z = (A^T A)^-1 A^T b of a system built from noisy readings at the
    truth: an efficient estimator of the linearised problem (its error covariance is the bound)."""
    z = _normal_factor(system).solve(system.A.T @ system.b)
    return ScaleStep(scale_rel_error=float(z[0]), tilt_rad=np.asarray(z[1:3], dtype=np.float64))


IMU_SCALE_SIGMAS = 3.0
"""Issue 13's IMU scale criterion, first part: a consistent estimate errs by more than 3 of its
standard deviations in 0.3 % of draws, and the Cramer-Rao bound is a floor under that deviation
(vision's errors add to it), so an estimate beyond 3 bounds is worse than the information allows."""
IMU_TIGHT_BOUND_REL = 0.0033
"""Second part: below 1 % where the bound is under 0.33 % (3 x 0.33 % = 0.99 %, so it follows from
the first part; it is checked and stated as the issue words it)."""
IMU_TIGHT_ERROR_REL = 0.01


def imu_scale_criterion(scale_error_rel: float, bound_rel: float) -> tuple[bool, str]:
    """(holds, statement) of the IMU scale criterion for one trajectory: |error| < 3 bounds, and
    |error| < 1 % where the bound is under 0.33 %. Both arguments are relative (0.01 = 1 %); the
    error is the trajectory's Sim(3) scale minus one."""
    err, bound = abs(float(scale_error_rel)), float(bound_rel)
    if not (np.isfinite(err) and np.isfinite(bound) and bound > 0):
        return False, f"scale error {100 * err:.2f} % with no usable bound ({bound!r})"
    within = err < IMU_SCALE_SIGMAS * bound
    statement = (f"|scale error| {100 * err:.2f} % against {IMU_SCALE_SIGMAS:.0f} x bound "
                 f"{100 * IMU_SCALE_SIGMAS * bound:.2f} %")
    if bound < IMU_TIGHT_BOUND_REL:
        statement += f" and {100 * IMU_TIGHT_ERROR_REL:.0f} % (bound {100 * bound:.2f} % < {100 * IMU_TIGHT_BOUND_REL:.2f} %)"
        within = within and err < IMU_TIGHT_ERROR_REL
    return bool(within), statement
