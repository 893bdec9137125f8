"""IMU preintegration between two keyframe times with gtsam (Forster et al. 2017, TRO).

Readings are cut at the two times (linear interpolation of the neighbouring samples) and
integrated step by step with the midpoint rule: the mean of the step's end readings, the specific
force turned by half the step's rotation (it acts, on average, at the step's middle attitude).
Second order, so the discretisation error stays far below the noise of real IMUs at 200 Hz.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import gtsam
import numpy as np
from scipy.spatial.transform import Rotation

from mvrope.types import ImuSamples

GRAVITY_M_S2 = 9.81


@dataclass(frozen=True)
class ImuNoise:
    """Continuous-time noise densities (Kalibr / EuRoC imu.yaml convention) and bias priors.

    gyro_noise_density : rad/s/sqrt(Hz); gyro_random_walk : rad/s^2/sqrt(Hz);
    accel_noise_density : m/s^2/sqrt(Hz); accel_random_walk : m/s^3/sqrt(Hz);
    gyro_bias_sigma : rad/s, accel_bias_sigma : m/s^2, std of the turn-on bias (0: the bias
    starts at zero, as a calibrated or simulated IMU states; the random walk still moves it);
    gravity_m_s2 : magnitude of gravity. Defaults: EuRoC MAV's ADIS16448 (imu0/sensor.yaml),
    bias priors of a consumer MEMS IMU's turn-on bias.
    """

    gyro_noise_density: float = 1.6968e-4
    gyro_random_walk: float = 1.9393e-5
    accel_noise_density: float = 2.0e-3
    accel_random_walk: float = 3.0e-3
    gyro_bias_sigma: float = 0.01
    accel_bias_sigma: float = 0.1
    gravity_m_s2: float = GRAVITY_M_S2

    def __post_init__(self):
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            low_ok = value >= 0 if f.name.endswith("bias_sigma") else value > 0
            if not (isinstance(value, (int, float)) and math.isfinite(value) and low_ok):
                raise ValueError(f"ImuNoise.{f.name} must be a finite number {'>=' if 'bias' in f.name else '>'} 0, "
                                 f"got {value}")

    def bias_sigmas(self, t_s: float) -> tuple[float, float]:
        """(accel m/s^2, gyro rad/s) std of the bias at time t_s after the start (at least 1 s):
        the turn-on bias and the random walk since."""
        t = max(float(t_s), 1.0)
        return (math.hypot(self.accel_bias_sigma, self.accel_random_walk * math.sqrt(t)),
                math.hypot(self.gyro_bias_sigma, self.gyro_random_walk * math.sqrt(t)))

    @classmethod
    def from_meta(cls, meta: dict) -> "ImuNoise":
        """The densities a sequence states (sequence.json sensors.imu.params, or EuRoC's imu0
        sensor.yaml as its reader stores it in meta["imu_noise"]); the defaults where none is
        stated or a density is zero (an ideal IMU still needs a finite noise model). A stated
        zero turn-on bias is kept where the densities are stated too (a real noise model)."""
        params = dict(meta.get("imu_noise") or meta.get("sensors", {}).get("imu", {}).get("params") or {})
        scale = float(params.get("noise_scale", 1.0) or 1.0)
        out = {}
        densities_stated = all(isinstance(params.get(f), (int, float)) and params.get(f) > 0 for f in _DENSITIES)
        for f in dataclasses.fields(cls):
            value = params.get(f.name)
            stated = isinstance(value, (int, float)) and math.isfinite(value)
            if stated and (value > 0 or (f.name.endswith("bias_sigma") and densities_stated and value == 0)):
                out[f.name] = float(value) * (scale if f.name != "gravity_m_s2" else 1.0)
        return cls(**out)

    def params(self) -> gtsam.PreintegrationCombinedParams:
        """gtsam parameters, navigation frame z up (gravity (0, 0, -g))."""
        p = gtsam.PreintegrationCombinedParams.MakeSharedU(self.gravity_m_s2)
        p.setAccelerometerCovariance(np.eye(3) * self.accel_noise_density ** 2)
        p.setGyroscopeCovariance(np.eye(3) * self.gyro_noise_density ** 2)
        p.setIntegrationCovariance(np.eye(3) * 1e-12)
        p.setBiasAccCovariance(np.eye(3) * self.accel_random_walk ** 2)
        p.setBiasOmegaCovariance(np.eye(3) * self.gyro_random_walk ** 2)
        return p


_DENSITIES = ("gyro_noise_density", "gyro_random_walk", "accel_noise_density", "accel_random_walk")


END_SLACK_SAMPLES = 2
"""An interval may reach up to two sample periods past the readings (the end reading is held):
a camera frame just after the IMU's last sample (a 200 Hz IMU ends up to 5 ms before the
last 30 Hz frame when both start together)."""


def readings_between(imu: ImuSamples, t0_s: float, t1_s: float):
    """(t (K,), gyro (K, 3), accel (K, 3)) on [t0, t1]: the samples inside plus readings
    interpolated at both ends (held beyond the last). Raises ValueError when the IMU does not
    cover the interval."""
    ts = imu.timestamps_s
    if not (t1_s > t0_s):
        raise ValueError(f"IMU interval must have t1 > t0, got [{t0_s}, {t1_s}]")
    slack = END_SLACK_SAMPLES * float(np.median(np.diff(ts))) if len(ts) > 1 else 0.0
    if t0_s < ts[0] - slack or t1_s > ts[-1] + slack:
        raise ValueError(f"IMU readings cover [{ts[0]:.3f}, {ts[-1]:.3f}] s, not [{t0_s:.3f}, {t1_s:.3f}] s")
    inside = (ts > t0_s) & (ts < t1_s)
    t = np.concatenate([[t0_s], ts[inside], [t1_s]])

    def interp(x):
        return np.stack([np.interp(t, ts, x[:, k]) for k in range(3)], axis=1)

    return t, interp(imu.gyro_rad_s), interp(imu.accel_m_s2)


def preintegrate(imu: ImuSamples, t0_s: float, t1_s: float, noise: ImuNoise,
                 bias: np.ndarray | None = None) -> gtsam.PreintegratedCombinedMeasurements:
    """gtsam's combined preintegration of the readings between t0 and t1 about the bias
    (6,) = (accel m/s^2, gyro rad/s) (zero when None)."""
    b = gtsam.imuBias.ConstantBias(*_split_bias(bias))
    pim = gtsam.PreintegratedCombinedMeasurements(noise.params(), b)
    t, gyro, accel = readings_between(imu, t0_s, t1_s)
    dt = np.diff(t)
    keep = dt > 1e-9
    w = 0.5 * (gyro[1:] + gyro[:-1])
    a = 0.5 * (accel[1:] + accel[:-1])
    half_turn = Rotation.from_rotvec(0.5 * (w - b.gyroscope()) * dt[:, None]).as_matrix()
    a = np.einsum("nij,nj->ni", half_turn, a - b.accelerometer()) + b.accelerometer()
    for k in np.flatnonzero(keep):
        pim.integrateMeasurement(a[k], w[k], float(dt[k]))
    return pim


def _split_bias(bias):
    if bias is None:
        return np.zeros(3), np.zeros(3)
    bias = np.asarray(bias, dtype=np.float64)
    return bias[:3], bias[3:]
