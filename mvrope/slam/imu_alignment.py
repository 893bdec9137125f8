"""Visual-inertial alignment: metric scale, gravity, velocities and gyroscope bias from an
up-to-scale visual trajectory and the IMU (VINS-Mono, Qin et al. 2018, TRO, Sec. V-B).

1. Gyroscope bias: the keyframes' visual relative rotations against the preintegrated ones,
   least squares over b_g (3 unknowns; gtsam's first-order bias correction, then one
   re-preintegration at the estimate).
2. Scale, gravity, velocities: with IMU positions p_k = s p_wc_k + R_wc_k p_ci and the
   preintegrated dP, dV (readings re-integrated at b_g), for consecutive keyframes
       s (p_wc_j - p_wc_i) - v_i dt - g dt^2 / 2 = R_wi dP - (R_wc_j - R_wc_i) p_ci
       v_j - v_i - g dt                          = R_wi dV
   is linear in x = (v_0..v_K-1, g, s) (world = the visual frame). The position rows carry
   the visual trajectory's error, unknown but far above the IMU's (millimetres against
   0.1 mm): each kind of row is weighted by the inverse of its residual variance, estimated
   from the previous solve (variance-component estimation, three rounds from equal weights).
3. Gravity refinement: g constrained to |g| = 9.81 by solving for two tangent coordinates about
   the current direction, four times (VINS-Mono's RefineGravity).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import gtsam
import numpy as np
import scipy.optimize
from scipy.spatial.transform import Rotation

from mvrope.slam.imu_preintegration import ImuNoise, preintegrate
from mvrope.types import ImuSamples

logger = logging.getLogger(__name__)

MAX_GRAVITY_REL_ERROR = 0.1
"""The unconstrained gravity may differ from 9.81 by 10 % (VINS-Mono's 1 m/s^2): more means the
motion did not excite the scale or the visual trajectory is wrong."""
MAX_POSITION_MISFIT = 0.2
"""After alignment the position equations' residual (RMS, m) must stay below 20 % of the RMS
metric keyframe displacement: a scale near zero can otherwise 'explain' any trajectory by
leaving the IMU's own motion unexplained."""
GRAVITY_REFINE_ITERATIONS = 4
VARIANCE_ROUNDS = 3


@dataclass(frozen=True)
class ImuAlignment:
    """scale : metric / visual (metric translation = scale * visual); gravity_world : (3,) m/s^2 in
    the visual world frame, |g| = 9.81; velocities_world : (K, 3) m/s of the IMU body per keyframe
    (metric, world frame); gyro_bias : (3,) rad/s; gravity_norm_free : |g| before refinement
    (m/s^2); ok : the checks passed; reason : why not."""

    scale: float
    gravity_world: np.ndarray
    velocities_world: np.ndarray
    gyro_bias: np.ndarray
    gravity_norm_free: float
    ok: bool
    reason: str

    def R_nav_world(self) -> np.ndarray:
        """(3, 3) rotation taking the visual world frame to a navigation frame whose z is up
        (gravity along -z), turned about the horizontal axis only (yaw kept)."""
        down = self.gravity_world / np.linalg.norm(self.gravity_world)
        target = np.array([0.0, 0.0, -1.0])
        axis = np.cross(down, target)
        s, c = np.linalg.norm(axis), float(down @ target)
        if s < 1e-12:
            return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
        return Rotation.from_rotvec(axis / s * np.arctan2(s, c)).as_matrix()


def estimate_gyro_bias(times_s: np.ndarray, R_world_imu: np.ndarray, imu: ImuSamples, noise: ImuNoise) -> np.ndarray:
    """(3,) rad/s: the gyroscope bias that best explains the keyframes' relative rotations."""
    pims = [preintegrate(imu, times_s[k], times_s[k + 1], noise) for k in range(len(times_s) - 1)]
    zero_pose = [gtsam.NavState(gtsam.Rot3(R), np.zeros(3), np.zeros(3)) for R in R_world_imu[:-1]]

    def residuals(bg):
        bias = gtsam.imuBias.ConstantBias(np.zeros(3), bg)
        out = []
        for k, pim in enumerate(pims):
            R_pred = pim.predict(zero_pose[k], bias).attitude().matrix()
            out.append(Rotation.from_matrix(R_world_imu[k + 1].T @ R_pred).as_rotvec())
        return np.concatenate(out)

    return scipy.optimize.least_squares(residuals, np.zeros(3), method="lm").x


def align_visual_inertial(times_s: np.ndarray, T_world_cam: np.ndarray, T_cam_imu: np.ndarray, imu: ImuSamples,
                          noise: ImuNoise, gyro_bias: np.ndarray | None = None) -> ImuAlignment:
    """Align K >= 3 keyframes (times (K,) s, visual poses (K, 4, 4), translation up to scale).
    gyro_bias : (3,) rad/s known better than step 1 would estimate it (a still start's), or None."""
    K = len(times_s)
    if K < 3:
        raise ValueError(f"visual-inertial alignment needs at least 3 keyframes, got {K}")
    R_wc, p_wc = T_world_cam[:, :3, :3], T_world_cam[:, :3, 3]
    R_ci, p_ci = T_cam_imu[:3, :3], T_cam_imu[:3, 3]
    R_wi = R_wc @ R_ci
    bg = estimate_gyro_bias(times_s, R_wi, imu, noise) if gyro_bias is None else np.asarray(gyro_bias, dtype=float)
    bias = np.concatenate([np.zeros(3), bg])
    rows_A, rows_b, floor_p, floor_v = [], [], [], []
    n = 3 * K + 4
    for k in range(K - 1):
        pim = preintegrate(imu, times_s[k], times_s[k + 1], noise, bias)
        dt = pim.deltaTij()
        dP, dV = R_wi[k] @ pim.deltaPij(), R_wi[k] @ pim.deltaVij()
        cov = pim.preintMeasCov()  # order (rot, pos, vel, ...) in frame i
        floor_p.append(np.trace(cov[3:6, 3:6]) / 3)
        floor_v.append(np.trace(cov[6:9, 6:9]) / 3)
        A = np.zeros((6, n))
        A[0:3, 3 * k:3 * k + 3] = -dt * np.eye(3)
        A[0:3, 3 * K:3 * K + 3] = -0.5 * dt * dt * np.eye(3)
        A[0:3, 3 * K + 3] = p_wc[k + 1] - p_wc[k]
        A[3:6, 3 * k:3 * k + 3] = -np.eye(3)
        A[3:6, 3 * (k + 1):3 * (k + 1) + 3] = np.eye(3)
        A[3:6, 3 * K:3 * K + 3] = -dt * np.eye(3)
        b = np.concatenate([dP - (R_wc[k + 1] - R_wc[k]) @ p_ci, dV])
        rows_A.append(A)
        rows_b.append(b)
    A_raw, b_raw = np.vstack(rows_A), np.concatenate(rows_b)
    is_pos = np.tile(np.r_[np.ones(3, bool), np.zeros(3, bool)], K - 1)
    var_floor = np.repeat(np.stack([floor_p, floor_v], 1), 3, axis=1).ravel()
    w = np.ones(len(b_raw))
    for _ in range(VARIANCE_ROUNDS):
        A, b = A_raw * w[:, None], b_raw * w
        x = np.linalg.lstsq(A, b, rcond=None)[0]
        r = A_raw @ x - b_raw
        var = np.where(is_pos, np.mean(r[is_pos] ** 2), np.mean(r[~is_pos] ** 2))
        w = 1.0 / np.sqrt(np.maximum(var, var_floor))
    A, b = A_raw * w[:, None], b_raw * w
    x = np.linalg.lstsq(A, b, rcond=None)[0]
    g_free = x[3 * K:3 * K + 3]
    g_norm_free = float(np.linalg.norm(g_free))
    G = noise.gravity_m_s2
    direction = g_free / max(g_norm_free, 1e-12)
    for _ in range(GRAVITY_REFINE_ITERATIONS):
        g0 = G * direction
        B = _tangent_basis(direction)
        # g = g0 + B w: columns of g replaced by B, the g0 part moved to the right-hand side
        Ag = A[:, 3 * K:3 * K + 3]
        A2 = np.hstack([A[:, :3 * K], Ag @ B, A[:, 3 * K + 3:]])
        x2 = np.linalg.lstsq(A2, b - Ag @ g0, rcond=None)[0]
        g = g0 + B @ x2[3 * K:3 * K + 2]
        direction = g / np.linalg.norm(g)
        x = np.concatenate([x2[:3 * K], G * direction, x2[3 * K + 2:]])
    scale = float(x[-1])
    misfit = _position_misfit(A_raw[is_pos], b_raw[is_pos], x, p_wc, scale)
    ok, reason = True, ""
    if not scale > 0:
        ok, reason = False, f"scale {scale:.3g} not positive"
    elif abs(g_norm_free - G) > MAX_GRAVITY_REL_ERROR * G:
        ok, reason = False, f"free gravity {g_norm_free:.2f} m/s^2, expected {G:.2f}"
    elif misfit > MAX_POSITION_MISFIT:
        ok, reason = False, f"position misfit {misfit:.2f} of the motion"
    logger.info("VI alignment over %d keyframes: scale %.4f, |g| free %.3f, misfit %.3f, gyro bias %s%s", K, scale,
                g_norm_free, misfit, np.round(bg, 5), "" if ok else f" rejected: {reason}")
    return ImuAlignment(scale, G * direction, x[:3 * K].reshape(K, 3), bg, g_norm_free, ok, reason)


def _position_misfit(A_pos: np.ndarray, b_pos: np.ndarray, x: np.ndarray, p_wc: np.ndarray, scale: float) -> float:
    """RMS residual of the (unwhitened) position equations over the RMS metric displacement."""
    r = A_pos @ x - b_pos
    motion = scale * np.diff(p_wc, axis=0)
    return float(np.sqrt(np.mean(r ** 2)) / max(np.sqrt(np.mean(motion ** 2)), 1e-12))


def _tangent_basis(direction: np.ndarray) -> np.ndarray:
    """(3, 2) orthonormal basis of the plane perpendicular to a unit vector."""
    helper = np.array([1.0, 0.0, 0.0]) if abs(direction[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    b1 = np.cross(direction, helper)
    b1 /= np.linalg.norm(b1)
    return np.stack([b1, np.cross(direction, b1)], axis=1)


INERTIAL_ONLY_ITERATIONS = 6


def refine_inertial_only(terms, T_cam_world: np.ndarray, iterations: int = INERTIAL_ONLY_ITERATIONS):
    """Inertial-only optimisation (ORB-SLAM3, Campos et al. 2021, TRO, Sec. V-B): the visual map
    held fixed up to one scale, its log-scale, the gravity tilt, velocities and biases are
    refined against the IMU terms alone (the visual terms do not see a global scale). ``terms``
    : :class:`mvrope.slam.scale_imu.ImuTerms` over all K keyframes (every state free, gravity
    free); T_cam_world : (K, 4, 4), world = the first keyframe's camera. Returns (scale factor
    to apply to the map, terms at the solution). Damped Gauss-Newton: a step is kept only where
    the IMU cost drops."""
    K = len(T_cam_world)
    free_index = np.arange(K)
    log_s = 0.0
    lm = 1e-6

    def scaled(ls):
        T = T_cam_world.copy()
        T[:, :3, 3] *= np.exp(ls)
        return T

    for _ in range(iterations):
        T = scaled(log_s)
        H, g, cost = terms.linearize(T, free_index)
        n_x = terms.n_extra
        chain = np.zeros((6 * K + n_x, 1 + n_x))
        chain[0:6 * K:6, 0] = T[:, 0, 3]  # xi_k = (t_k dlog_s, 0): the world scaled about the first camera
        chain[1:6 * K:6, 0] = T[:, 1, 3]
        chain[2:6 * K:6, 0] = T[:, 2, 3]
        chain[6 * K:, 1:] = np.eye(n_x)
        Hr, gr = chain.T @ H @ chain, chain.T @ g
        for _try in range(6):
            step = np.linalg.solve(Hr + lm * np.diag(np.diag(Hr)) + 1e-12 * np.eye(len(gr)), gr)
            candidate = terms.retract(step[1:])
            if candidate.error(scaled(log_s + step[0])) <= cost:
                terms, log_s, lm = candidate, log_s + step[0], max(lm / 10, 1e-9)
                break
            lm *= 10
        else:
            break
    return float(np.exp(log_s)), terms
