"""Gyroscope bias from a still start, against readings whose bias and motion are known."""

import math

import numpy as np

from mvrope.slam.imu_preintegration import ImuNoise
from mvrope.slam.imu_static import MIN_STILL_S, static_gyro_bias
from mvrope.types import ImuSamples

RATE_HZ = 200.0
NOISE = ImuNoise()  # EuRoC ADIS16448 densities
BIAS = np.array([0.04, -0.03, 0.05])  # rad/s, EuRoC-sized (its biases reach 0.08 rad/s)
GYRO_WHITE = NOISE.gyro_noise_density * math.sqrt(RATE_HZ)
ACCEL_WHITE = NOISE.accel_noise_density * math.sqrt(RATE_HZ)


def readings(duration_s, rng, rate_rad_s=lambda t: np.zeros((len(t), 3))):
    t = np.arange(0.0, duration_s, 1.0 / RATE_HZ)
    gyro = rate_rad_s(t) + BIAS + GYRO_WHITE * rng.standard_normal((len(t), 3))
    accel = np.array([0.0, -9.81, 0.0]) + ACCEL_WHITE * rng.standard_normal((len(t), 3))  # at rest, y down
    return ImuSamples(t, gyro, accel)


def test_the_bias_of_a_still_imu_is_its_mean_reading_within_the_stated_standard_error():
    errors = []
    for seed in range(40):
        est = static_gyro_bias(readings(1.0, np.random.default_rng(seed)), 0.0, 0.99, NOISE)
        errors.append((est.gyro_bias_rad_s - BIAS) / est.sigma_rad_s)
    z = np.concatenate(errors)
    # 120 standard-normal draws if the stated sigma is right: their RMS within 0.8-1.2 (chi-square 99.9 %)
    assert 0.8 < np.sqrt(np.mean(z ** 2)) < 1.2
    assert np.isclose(est.sigma_rad_s, GYRO_WHITE / math.sqrt(198), rtol=0.01)


def test_a_gentle_turn_a_short_interval_or_a_wrong_specific_force_is_not_a_still_start():
    rng = np.random.default_rng(1)
    ramp = readings(1.0, rng, lambda t: np.outer(t / 0.3 * 0.01, [0.0, 1.0, 0.0]))  # 0.01 rad/s within 0.3 s
    assert static_gyro_bias(ramp, 0.0, 0.99, NOISE) is None
    still = readings(1.0, rng)
    assert static_gyro_bias(still, 0.0, 0.9 * MIN_STILL_S, NOISE) is None
    falling = ImuSamples(still.timestamps_s, still.gyro_rad_s, still.accel_m_s2 * 0.5)
    assert static_gyro_bias(falling, 0.0, 0.99, NOISE) is None
    assert static_gyro_bias(still, -1.0, 0.9, NOISE) is None  # readings from 0 s only: not covered
