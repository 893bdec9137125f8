"""The camera clock's offset against the IMU's, from the gyroscope and the visual rotations.

A camera that stamps its frames on another clock than its IMU (a phone: 10-30 ms are usual)
reports t'_k = t_k + d for a frame taken at IMU time t_k. Preintegrating the IMU between the
reported times then pairs each keyframe with readings d too early or too late, which biases the
metric scale (15 ms gave 4.25 % on the phone preset's orbit). Rotation does not depend on the
unknown scale, so d is measured before the visual-inertial alignment: with the keyframes' visual
rotations R_world_imu(t'_k) and the gyroscope integrated over [t'_k - d, t'_{k+1} - d] about a
bias b_g, the residuals

    r_k(d, b_g) = Log( dR_gyro(t'_k - d, t'_{k+1} - d; b_g)^T R_world_imu_k^T R_world_imu_{k+1} )

are minimised over (d, b_g) by least squares (dR_gyro: the rotation of
:func:`mvrope.slam.imu_preintegration.preintegrate`; scipy's bounded trust-region solver, |d| <=
MAX_OFFSET_S, numeric Jacobian: the residuals are smooth in d because the readings are
interpolated at the interval ends). d is
observable only where the angular velocity changes between keyframes (dr/dd ~ w(t_{k+1}) -
w(t_k)): its standard error comes from the fit's covariance, and the SLAM applies the offset only
when it is significant (OFFSET_SIGNIFICANCE standard errors), well determined and large enough
to matter (MIN_APPLIED_OFFSET_S). The SLAM gives it the keyframes' rotations from the images
alone (a BA without the gyroscope's rotation terms, which were read on the wrong clock).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.optimize
from scipy.spatial.transform import Rotation

from mvrope.slam.imu_preintegration import ImuNoise, preintegrate
from mvrope.types import ImuSamples

MAX_OFFSET_S = 0.1
"""The offsets searched lie within +-100 ms (a frame and more at 15-30 frames/s)."""
OFFSET_SIGNIFICANCE = 3.0
"""An offset is applied only when it exceeds this many of its standard errors,"""
MAX_OFFSET_SIGMA_S = 0.003
"""its standard error is below 3 ms (else the motion does not pin it: a camera turning at a
constant rate, for one),"""
MIN_APPLIED_OFFSET_S = 0.003
"""and it is at least 3 ms. On the SLAM's own keyframe rotations the estimate carries a
systematic error the standard error does not show: on a 150-frame 640x480 orbit (EuRoC IMU) it
found -1.56 +- 0.34 ms where there was none and 13.6 +- 0.3 ms for 15 ms (a hand-held path:
-0.14 +- 0.16 and 15.16 +- 0.17 ms). Offsets below 3 ms did not move the IMU's ATE measurably
(2 ms: 0.73 against 0.77 mm, benchmarks/bench_camera.py), so they are left alone."""


@dataclass(frozen=True)
class TimeOffsetEstimate:
    """offset_s : camera clock minus IMU clock (s): a frame reported at t' was taken at IMU time
    t' - offset_s; sigma_s : its standard error (s); gyro_bias : (3,) rad/s estimated with it;
    significant : whether the SLAM applies it (the three conditions of the module docstring)."""

    offset_s: float
    sigma_s: float
    gyro_bias: np.ndarray
    significant: bool


def shifted_imu(imu: ImuSamples, offset_s: float) -> ImuSamples:
    """The readings stamped on the camera's clock: each timestamp plus ``offset_s``."""
    return ImuSamples(imu.timestamps_s + offset_s, imu.gyro_rad_s, imu.accel_m_s2)


def estimate_time_offset(times_s: np.ndarray, R_world_imu: np.ndarray, imu: ImuSamples,
                         gyro_bias: np.ndarray | None = None) -> TimeOffsetEstimate:
    """The camera-IMU clock offset from K >= 4 keyframes: reported times (K,) s and visual
    rotations R_world_imu (K, 3, 3) of the IMU body. gyro_bias : a start for the bias (3,) rad/s
    (a still start's estimate), zero when None. Raises ValueError with fewer keyframes."""
    times_s = np.asarray(times_s, dtype=np.float64)
    R_world_imu = np.asarray(R_world_imu, dtype=np.float64)
    K = len(times_s)
    if K < 4:
        raise ValueError(f"the camera-IMU time offset needs at least 4 keyframes, got {K}")
    b0 = np.zeros(3) if gyro_bias is None else np.asarray(gyro_bias, dtype=np.float64)
    # only keyframe pairs whose interval stays inside the readings at every offset searched
    inside = ((times_s[:-1] - MAX_OFFSET_S >= imu.timestamps_s[0])
              & (times_s[1:] + MAX_OFFSET_S <= imu.timestamps_s[-1]))
    pairs = np.flatnonzero(inside)
    if len(pairs) < 3:
        raise ValueError(f"the camera-IMU time offset needs 3 keyframe pairs inside the IMU readings "
                         f"+-{MAX_OFFSET_S * 1000:.0f} ms, got {len(pairs)}")
    t0, t1 = times_s[pairs], times_s[pairs + 1]
    R_rel = np.einsum("kji,kjl->kil", R_world_imu[pairs], R_world_imu[pairs + 1])   # R_k^T R_k+1

    noise = ImuNoise()  # the rotation does not depend on it

    def residuals(x):
        bias = np.r_[np.zeros(3), x[1:]]
        out = np.empty((len(pairs), 3))
        for n in range(len(pairs)):
            dR_gyro = preintegrate(imu, t0[n] - x[0], t1[n] - x[0], noise, bias).deltaRij().matrix()
            out[n] = Rotation.from_matrix(dR_gyro.T @ R_rel[n]).as_rotvec()
        return out.ravel()

    bound = np.r_[MAX_OFFSET_S, np.inf, np.inf, np.inf]
    fit = scipy.optimize.least_squares(residuals, np.r_[0.0, b0], method="trf", diff_step=1e-4,
                                       bounds=(-bound, bound), x_scale=0.01)
    r = fit.fun
    dof = max(r.size - 4, 1)
    s2 = float(r @ r) / dof
    JtJ = fit.jac.T @ fit.jac
    try:
        sigma = float(np.sqrt(s2 * np.linalg.inv(JtJ)[0, 0]))
    except np.linalg.LinAlgError:
        sigma = np.inf
    offset = float(fit.x[0])
    significant = bool(np.isfinite(sigma) and sigma < MAX_OFFSET_SIGMA_S and abs(offset) > OFFSET_SIGNIFICANCE * sigma
                       and abs(offset) >= MIN_APPLIED_OFFSET_S)
    return TimeOffsetEstimate(offset, sigma, fit.x[1:].copy(), significant)
