"""Gyroscope bias from a still start (OpenVINS' static initialisation, Geneva et al. 2020, ICRA).

Real recordings often begin at rest (EuRoC's MAV on the ground for seconds). Over a still
interval the gyroscope reads its bias plus white noise, so the mean reading is the bias with the
standard error density * sqrt(rate) / sqrt(n). The monocular start needs that bias: its
gyroscope-only rotation terms hold the narrow view's rotations, and a consumer IMU's bias
(EuRoC's reach 0.08 rad/s, against the 0.01 rad/s prior the terms otherwise assume) would turn
the map by several degrees per second. An interval counts as still when the images say so (the
caller: no flow against the first frame) and the IMU agrees: every axis of both sensors scatters
no more than STILL_NOISE_FACTOR times its white noise, and the specific force matches gravity.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mvrope.slam.imu_preintegration import ImuNoise, readings_between
from mvrope.types import ImuSamples

MIN_STILL_S = 0.5
"""Shortest still interval used (s): 100 readings at 200 Hz, a standard error of ~0.2 mrad/s."""
STILL_NOISE_FACTOR = 2.0
"""Per-axis sample std of the readings over the interval at most this many times the white noise
std (density * sqrt(rate)): a gentle start of motion (0.01 rad/s within 0.3 s) exceeds it."""
ONSET_WINDOW_S = 0.1
"""The end of the still interval is found in windows of this length (s) ..."""
ONSET_REFERENCE_S = 0.25
"""... whose mean gyroscope reading must stay within ONSET_SIGMAS standard errors of the mean
over the interval's first ONSET_REFERENCE_S (s): the gyroscope notices a turn starting long
before the flow does (an eased start turns 10^-3 rad/s while the flow is still under 0.3 px)."""
ONSET_SIGMAS = 4.0
GRAVITY_TOLERANCE_SIGMAS = 5.0
"""|mean specific force| within this many standard errors (plus the accelerometer bias prior)
of |g|."""


@dataclass(frozen=True)
class StaticGyroBias:
    """gyro_bias_rad_s : (3,) mean gyroscope reading over the still interval; sigma_rad_s : its
    standard error per axis; t0_s, t1_s : the interval (s)."""

    gyro_bias_rad_s: np.ndarray
    sigma_rad_s: float
    t0_s: float
    t1_s: float

    def sigma_after(self, elapsed_s: float, gyro_random_walk: float) -> float:
        """Std (rad/s) of the bias ``elapsed_s`` after the estimate: its error and the random walk
        (rad/s^2/sqrt(Hz)) since."""
        return math.hypot(self.sigma_rad_s, gyro_random_walk * math.sqrt(max(elapsed_s, 0.0)))


def static_gyro_bias(imu: ImuSamples, t0_s: float, t1_s: float, noise: ImuNoise) -> StaticGyroBias | None:
    """The gyroscope bias over the still part of [t0_s, t1_s] (module docstring): the interval
    is cut where the gyroscope shows the motion starting; None when what is left is shorter than
    MIN_STILL_S or the readings show motion."""
    if t1_s - t0_s < MIN_STILL_S:
        return None
    try:
        t, gyro, accel = readings_between(imu, t0_s, t1_s)
    except ValueError:  # the IMU does not cover the interval: no still start to use
        return None
    t, gyro, accel = t[1:-1], gyro[1:-1], accel[1:-1]  # the samples themselves, not the interpolated ends
    if len(gyro) < 10:
        return None
    rate_hz = (len(t) - 1) / float(t[-1] - t[0])
    gyro_white = noise.gyro_noise_density * math.sqrt(rate_hz)
    accel_white = noise.accel_noise_density * math.sqrt(rate_hz)
    end = _still_end(t, gyro, gyro_white)
    t, gyro, accel = t[:end], gyro[:end], accel[:end]
    n = len(gyro)
    if n < 10 or t[-1] - t0_s < MIN_STILL_S:
        return None
    if np.any(gyro.std(axis=0) > STILL_NOISE_FACTOR * gyro_white):
        return None
    if np.any(accel.std(axis=0) > STILL_NOISE_FACTOR * accel_white):
        return None
    accel_sigma, _ = noise.bias_sigmas(t1_s - t0_s)
    tolerance = GRAVITY_TOLERANCE_SIGMAS * accel_white / math.sqrt(n) + math.sqrt(3.0) * accel_sigma
    if abs(float(np.linalg.norm(accel.mean(axis=0))) - noise.gravity_m_s2) > tolerance:
        return None
    return StaticGyroBias(gyro.mean(axis=0), gyro_white / math.sqrt(n), float(t0_s), float(t[-1]))


def _still_end(t: np.ndarray, gyro: np.ndarray, gyro_white: float) -> int:
    """Number of leading samples before the first ONSET_WINDOW_S window whose mean leaves the
    reference mean (ONSET_REFERENCE_S, ONSET_SIGMAS; both means' errors combined)."""
    reference = t < t[0] + ONSET_REFERENCE_S
    ref_mean, n_ref = gyro[reference].mean(axis=0), int(reference.sum())
    window = np.floor((t - t[0]) / ONSET_WINDOW_S).astype(int)
    for k in range(int(window.max()) + 1):
        inside = window == k
        n_w = int(inside.sum())
        if n_w == 0:
            continue
        sigma = gyro_white * math.sqrt(1.0 / n_w + 1.0 / n_ref)
        if np.any(np.abs(gyro[inside].mean(axis=0) - ref_mean) > ONSET_SIGMAS * sigma):
            return int(np.flatnonzero(inside)[0])
    return len(t)
