"""The IMU scale factor: preintegrated IMU terms between consecutive keyframes inside the dense BA
(paper Sec. III-A, "IMU"; Forster et al. 2017 preintegration, gtsam's CombinedImuFactor with the
bias random walk).

The terms are linearised by gtsam and mapped into the BA's coordinates: a pose's left
perturbation xi = (v, w) of T_cam_world moves the IMU body T_nav_imu = R_nav_world T_world_cam
T_cam_imu by the right perturbation -Ad(T_imu_cam) xi (gtsam's Pose3 chart, [w, v] order), so
each pose block is a constant 6x6 map. Besides the poses, the terms own per keyframe the IMU
velocity (navigation frame, m/s) and bias (accelerometer m/s^2, gyroscope rad/s), and
optionally the gravity direction: two tilt angles of the navigation frame about its horizontal
axes (R_nav_world <- Exp(theta) R_nav_world; yaw is a gauge), whose Jacobian follows from the
pose and velocity blocks (a left rotation of every navigation-frame pose and velocity).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import gtsam
import numpy as np
from scipy.spatial.transform import Rotation

from mvrope.slam.imu_preintegration import ImuNoise
from mvrope.slam.lie import adjoint, skew

_SWAP = np.block([[np.zeros((3, 3)), np.eye(3)], [np.eye(3), np.zeros((3, 3))]])
"""(v, w) <-> (w, v)."""
STATE_DIM = 9
"""Per keyframe: velocity (3) and bias (6)."""
GRAVITY_DIM = 2


def _X(n):
    return gtsam.symbol("x", n)


def _V(n):
    return gtsam.symbol("v", n)


def _B(n):
    return gtsam.symbol("b", n)


@dataclass(frozen=True)
class ImuTerms:
    """IMU terms over the N keyframes of one BA problem (positions 0..N-1 as in the problem).

    T_cam_imu : (4, 4); R_nav_world : (3, 3); pims : ((i, j, PreintegratedCombinedMeasurements), ...)
    between consecutive members; velocities : (N, 3) m/s, navigation frame; biases : (N, 6)
    (accel, gyro); state_free : (N,) bool, velocity and bias free; gravity_free : the two tilt
    angles are variables; bias_prior_at : position whose bias gets the noise's prior, or None;
    bias_prior_span_s : the time the prior covers (turn-on bias plus the random walk over it);
    gyro_bias_prior : (3,) rad/s mean of the gyroscope part of that prior (None: zero) and
    gyro_bias_prior_sigma : its std (rad/s; None: the noise's), e.g. from a still start.
    """

    T_cam_imu: np.ndarray
    R_nav_world: np.ndarray
    pims: tuple
    velocities: np.ndarray
    biases: np.ndarray
    state_free: np.ndarray
    gravity_free: bool
    noise: ImuNoise
    bias_prior_at: int | None = None
    bias_prior_span_s: float = 1.0
    gyro_bias_prior: np.ndarray | None = None
    gyro_bias_prior_sigma: float | None = None

    @property
    def n_extra(self) -> int:
        return STATE_DIM * int(self.state_free.sum()) + (GRAVITY_DIM if self.gravity_free else 0)

    # ------------------------------------------------------------------ gtsam side
    def _graph(self) -> gtsam.NonlinearFactorGraph:
        graph = gtsam.NonlinearFactorGraph()
        for i, j, pim in self.pims:
            graph.add(gtsam.CombinedImuFactor(_X(i), _V(i), _X(j), _V(j), _B(i), _B(j), pim))
        if self.bias_prior_at is not None:
            n = self.bias_prior_at
            accel_sigma, gyro_sigma = self.noise.bias_sigmas(self.bias_prior_span_s)
            if self.gyro_bias_prior_sigma is not None:
                gyro_sigma = self.gyro_bias_prior_sigma
            sigmas = np.r_[np.full(3, accel_sigma), np.full(3, gyro_sigma)]
            mean = np.zeros(3) if self.gyro_bias_prior is None else np.asarray(self.gyro_bias_prior, dtype=float)
            graph.add(gtsam.PriorFactorConstantBias(_B(n), gtsam.imuBias.ConstantBias(np.zeros(3), mean),
                                                    gtsam.noiseModel.Diagonal.Sigmas(sigmas)))
        return graph

    def T_nav_imu(self, T_cam_world: np.ndarray) -> np.ndarray:
        """(N, 4, 4) IMU body poses in the navigation frame."""
        T_nav_world = np.eye(4)
        T_nav_world[:3, :3] = self.R_nav_world
        return T_nav_world @ np.linalg.inv(T_cam_world) @ self.T_cam_imu

    def _values(self, T_cam_world: np.ndarray) -> gtsam.Values:
        values = gtsam.Values()
        for n, T in enumerate(self.T_nav_imu(T_cam_world)):
            values.insert(_X(n), gtsam.Pose3(T))
            values.insert(_V(n), self.velocities[n])
            values.insert(_B(n), gtsam.imuBias.ConstantBias(self.biases[n, :3], self.biases[n, 3:]))
        return values

    def error(self, T_cam_world: np.ndarray) -> float:
        """0.5 * sum of squared whitened residuals (gtsam's error)."""
        return float(self._graph().error(self._values(T_cam_world)))

    # ------------------------------------------------------------------ BA side
    def linearize(self, T_cam_world: np.ndarray, free_index: np.ndarray):
        """Normal equations over z = (xi of the F free poses (6F), extra (n_extra)):
        (H (6F+X, 6F+X), g (6F+X,), cost); the step solves H dz = g."""
        N = len(T_cam_world)
        F = int((free_index >= 0).sum())
        graph = self._graph()
        values = self._values(T_cam_world)
        ordering = gtsam.Ordering()
        for sym in (_X, _V, _B):
            for n in range(N):
                ordering.push_back(sym(n))
        H_g, eta_g = graph.linearize(values).hessian(ordering)
        J = np.zeros((15 * N, 6 * F + self.n_extra))
        M = -_SWAP @ adjoint(np.linalg.inv(self.T_cam_imu))        # xi (v, w) -> gtsam [w, v]
        for n in range(N):
            if free_index[n] >= 0:
                J[6 * n:6 * n + 6, 6 * free_index[n]:6 * free_index[n] + 6] = M
        col = 6 * F
        for n in np.flatnonzero(self.state_free):
            J[6 * N + 3 * n:6 * N + 3 * n + 3, col:col + 3] = np.eye(3)
            J[9 * N + 6 * n:9 * N + 6 * n + 6, col + 3:col + 9] = np.eye(3 * 2)
            col += STATE_DIM
        if self.gravity_free:
            T_ni = self.T_nav_imu(T_cam_world)
            tilt = np.eye(3)[:, :GRAVITY_DIM]                        # about nav x and y
            for n in range(N):
                J[6 * n:6 * n + 6, col:col + 2] = gtsam.Pose3(T_ni[n]).inverse().AdjointMap()[:, :3] @ tilt
                J[6 * N + 3 * n:6 * N + 3 * n + 3, col:col + 2] = -skew(self.velocities[n]) @ tilt
        H = J.T @ H_g @ J
        g = J.T @ eta_g
        return H, g, float(graph.error(values))

    def retract(self, dz_extra: np.ndarray) -> "ImuTerms":
        """The terms at the extra variables moved by dz_extra (n_extra,)."""
        v, b = self.velocities.copy(), self.biases.copy()
        col = 0
        for n in np.flatnonzero(self.state_free):
            v[n] += dz_extra[col:col + 3]
            b[n] += dz_extra[col + 3:col + 9]
            col += STATE_DIM
        R = self.R_nav_world
        if self.gravity_free:
            turn = Rotation.from_rotvec(np.r_[dz_extra[col:col + 2], 0.0]).as_matrix()
            R = turn @ R
            v = v @ turn.T  # every navigation-frame velocity turns with the frame
        return replace(self, velocities=v, biases=b, R_nav_world=R)


@dataclass(frozen=True)
class GyroTerms:
    """Relative-rotation terms from the gyroscope alone, for the monocular start (before the
    alignment gives scale, gravity and velocities): between consecutive members the IMU's
    preintegrated rotation, whose covariance adds the gyroscope-bias prior's effect
    (gyro_bias_sigma * dt)^2. They hold the rotations, which monocular flow on a narrow field of
    view confuses with translation (the bas-relief ambiguity), and own no variables.

    pairs : ((i, j, R_imu_i_imu_j (3, 3), covariance (3, 3) rad^2), ...)."""

    T_cam_imu: np.ndarray
    pairs: tuple

    n_extra = 0
    _FREE_TRANSLATION_SIGMA_M = 1e4
    """The factors are Pose3 betweens whose translation part is switched off by this sigma."""

    def _graph(self) -> gtsam.NonlinearFactorGraph:
        graph = gtsam.NonlinearFactorGraph()
        for i, j, R_ij, cov in self.pairs:
            full = np.eye(6) * self._FREE_TRANSLATION_SIGMA_M ** 2
            full[:3, :3] = cov
            graph.add(gtsam.BetweenFactorPose3(_X(i), _X(j), gtsam.Pose3(gtsam.Rot3(R_ij), np.zeros(3)),
                                               gtsam.noiseModel.Gaussian.Covariance(full)))
        return graph

    def _values(self, T_cam_world: np.ndarray) -> gtsam.Values:
        values = gtsam.Values()
        for n, T in enumerate(np.linalg.inv(T_cam_world) @ self.T_cam_imu):
            values.insert(_X(n), gtsam.Pose3(T))
        return values

    def error(self, T_cam_world: np.ndarray) -> float:
        return float(self._graph().error(self._values(T_cam_world)))

    def linearize(self, T_cam_world: np.ndarray, free_index: np.ndarray):
        N = len(T_cam_world)
        F = int((free_index >= 0).sum())
        graph, values = self._graph(), self._values(T_cam_world)
        ordering = gtsam.Ordering()
        for n in range(N):
            ordering.push_back(_X(n))
        H_g, eta_g = graph.linearize(values).hessian(ordering)
        J = np.zeros((6 * N, 6 * F))
        M = -_SWAP @ adjoint(np.linalg.inv(self.T_cam_imu))
        for n in range(N):
            if free_index[n] >= 0:
                J[6 * n:6 * n + 6, 6 * free_index[n]:6 * free_index[n] + 6] = M
        return J.T @ H_g @ J, J.T @ eta_g, float(graph.error(values))

    def retract(self, dz_extra: np.ndarray) -> "GyroTerms":
        return self
