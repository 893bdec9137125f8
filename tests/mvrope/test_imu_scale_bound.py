"""Cramer-Rao bound of the IMU scale against known truth: a closed-form 1-D case, a reference
generalised-least-squares model, finite differences of gtsam's factors, and Monte Carlo with the
project's IMU simulator."""

import dataclasses
import math

import gtsam
import numpy as np
import pytest
import scipy.stats
from scipy.spatial.transform import Rotation

from mvrope.slam.imu_preintegration import GRAVITY_M_S2, ImuNoise, preintegrate
from mvrope.slam.imu_scale_bound import (imu_scale_bound, imu_scale_criterion, linearised_scale_step, scale_system)
from mvrope.types import ImuSamples
from sim.sensors.imu_model import IMU_PRESETS, T_CAM_IMU_DEFAULT, imu_kinematics, simulate_imu
from sim.trajectory import SampledOnce, TrajectoryConfig, make_trajectory

ACCEL_DENSITY = 2.0e-3
"""EuRoC ADIS16448 accelerometer white noise (m/s^2/sqrt(Hz))."""
TINY_WALK = 1e-7
"""Bias random walk (m/s^3/sqrt(Hz), rad/s^2/sqrt(Hz)) standing in for "no bias drift" (ImuNoise
needs > 0): over 2 s it adds 1e-14 of velocity variance to 8e-6, far below the tolerance."""
CLOSED_FORM_REL_TOL = 1e-4
"""gtsam propagates the covariance with 1 kHz steps: Var(dp) = q^2 dt^3 (N^3/3 - N/12), off the
continuous q^2 T^3 / 3 by 1/(4 N^2) = 2.5e-7; the integration covariance (1e-12 m^2/s) adds ~1e-6."""
FD_STEP = 1e-6
FD_REL_TOL = 1e-5
"""Central differences: truncation h^2 |f'''| and rounding eps |f| / h, both < 1e-6 of the largest
whitened Jacobian entry here; 1e-5 leaves room while a wrong sign, axis or lever arm is O(1)."""


def _vertical_motion(times_s, accel_m_s2: float, v0_m_s: float, rate_hz: float = 1000.0):
    """Camera = IMU frame = world axes, moving along world z with constant acceleration from z = 0:
    exact readings at rate_hz, poses at times_s."""
    t = np.arange(0.0, times_s[-1] + 0.5 / rate_hz, 1.0 / rate_hz)
    accel = np.tile([0.0, 0.0, accel_m_s2 + GRAVITY_M_S2], (len(t), 1))
    imu = ImuSamples(t, np.zeros((len(t), 3)), accel)
    z = v0_m_s * times_s + 0.5 * accel_m_s2 * times_s ** 2
    T = np.tile(np.eye(4), (len(times_s), 1, 1))
    T[:, 2, 3] = z
    v = np.zeros((len(times_s), 3))
    v[:, 2] = v0_m_s + accel_m_s2 * times_s
    return imu, T, v, z


_WHITE_ACCEL_ONLY = ImuNoise(accel_noise_density=ACCEL_DENSITY, accel_random_walk=TINY_WALK,
                             gyro_random_walk=TINY_WALK, accel_bias_sigma=0.0, gyro_bias_sigma=0.0)


def test_bound_of_constant_acceleration_with_three_keyframes_is_the_closed_form():
    """Keyframes at 0, T, 2T: A_k = double integral of the readings to t_k = s y_k - v_0 t_k + N_k,
    so s_hat = (A_2 - 2 A_1) / (a T^2) and Var(N_2 - 2 N_1) = (2/3) q^2 T^3:
    sigma_rel = (q / a) sqrt(2 / (3 T))."""
    T, a = 1.0, 0.5
    times = np.array([0.0, T, 2 * T])
    imu, T_world_cam, v, _ = _vertical_motion(times, a, v0_m_s=0.1)
    bound = imu_scale_bound(times, T_world_cam, None, imu, _WHITE_ACCEL_ONLY, velocity_world_imu=v,
                            bias_prior_sigmas=(0.0, 0.0))
    expected = ACCEL_DENSITY / a * math.sqrt(2.0 / (3.0 * T))
    assert bound.sigma_rel == pytest.approx(expected, rel=CLOSED_FORM_REL_TOL)


def test_bound_of_vertical_motion_matches_the_generalised_least_squares_reference():
    """Seven unevenly spaced keyframes: the reference is the two-unknown GLS of the cumulative
    model A_k = s y_k - v_0 t_k + N_k, Cov(N_k, N_l) = q^2 (t_k^2 t_l / 2 - t_k^3 / 6), t_k <= t_l."""
    times = np.array([0.0, 0.2, 0.5, 0.6, 1.0, 1.4, 2.0])
    a = 0.3
    imu, T_world_cam, v, z = _vertical_motion(times, a, v0_m_s=-0.05)
    bound = imu_scale_bound(times, T_world_cam, None, imu, _WHITE_ACCEL_ONLY, velocity_world_imu=v,
                            bias_prior_sigmas=(0.0, 0.0))
    tk = times[1:]
    lo, hi = np.minimum.outer(tk, tk), np.maximum.outer(tk, tk)
    C = ACCEL_DENSITY ** 2 * (lo ** 2 * hi / 2 - lo ** 3 / 6)
    Phi = np.stack([z[1:] - z[0], -tk], axis=1)
    cov = np.linalg.inv(Phi.T @ np.linalg.solve(C, Phi))
    assert bound.sigma_rel == pytest.approx(math.sqrt(cov[0, 0]), rel=CLOSED_FORM_REL_TOL)


def _handheld(duration_s: float, seed: int):
    cfg = TrajectoryConfig(kind="handheld", duration_s=duration_s, radius_m=0.65, ease_s=0.8)
    return make_trajectory(cfg, np.random.default_rng(seed))


def _whitened_errors(times, T_world_cam, pims, v, bias, z, columns, prior_sigmas, visual_sigma_m):
    """The nonlinear model of imu_scale_bound's docstring, written out: scale the camera centres
    about the origin (or offset them), keep the metric lever arm, rotate the navigation frame by
    the tilt; gtsam's whitened factor errors, the bias prior and the visual rows."""
    zz = dict(zip(columns, z))
    K = len(times)
    s = 1.0 + zz["s"]
    R_nw = Rotation.from_rotvec([zz["tilt_x"], zz["tilt_y"], 0.0]).as_matrix()
    get = lambda name, k: np.array([zz.get(f"{name}{k}.{a}", 0.0) for a in "xyz"])  # noqa: E731
    values = gtsam.Values()
    for k in range(K):
        T = T_world_cam[k].copy()
        T[:3, 3] = s * T[:3, 3] if visual_sigma_m == 0 else T[:3, 3] + get("c", k)
        T_nav_imu = T @ T_CAM_IMU_DEFAULT
        T_nav_imu[:3, :] = R_nw @ T_nav_imu[:3, :]
        values.insert(gtsam.symbol("x", k), gtsam.Pose3(T_nav_imu))
        values.insert(gtsam.symbol("v", k), R_nw @ (v[k] + get("v", k)))
        values.insert(gtsam.symbol("b", k), gtsam.imuBias.ConstantBias(bias[k, :3] + get("ba", k),
                                                                       bias[k, 3:] + get("bg", k)))
    out = []
    for k, pim in enumerate(pims):
        f = gtsam.CombinedImuFactor(gtsam.symbol("x", k), gtsam.symbol("v", k), gtsam.symbol("x", k + 1),
                                    gtsam.symbol("v", k + 1), gtsam.symbol("b", k), gtsam.symbol("b", k + 1), pim)
        out.append(f.whitenedError(values))
    sig = np.r_[np.full(3, prior_sigmas[0]), np.full(3, prior_sigmas[1])]
    b0 = bias[0] + np.r_[get("ba", 0), get("bg", 0)]
    known = sig == 0
    out.append(b0[~known] / sig[~known])
    if visual_sigma_m > 0:
        for k in range(K):
            c = T_world_cam[k, :3, 3]
            out.append((c + get("c", k) - s * c) / visual_sigma_m)
    return np.concatenate(out)


@pytest.mark.parametrize("visual_sigma_m", [0.0, 1.5e-3])
def test_system_jacobian_matches_finite_differences_of_the_factors(visual_sigma_m):
    traj = _handheld(1.2, seed=4)
    sim = simulate_imu(traj, T_CAM_IMU_DEFAULT, IMU_PRESETS["euroc"], 1.2, np.random.default_rng(5))
    times = np.array([0.0, 0.3, 0.65, 1.0, 1.2])
    T_world_cam = traj.T_world_cam(times)
    _, v, _, _ = imu_kinematics(traj, T_CAM_IMU_DEFAULT, times)
    bias = np.random.default_rng(6).normal(0.0, [0.02] * 3 + [2e-3] * 3, size=(len(times), 6))
    noise = ImuNoise()
    prior = (0.05, 0.0)  # gyro bias of the first keyframe known: its columns must be gone
    system = scale_system(times, T_world_cam, T_CAM_IMU_DEFAULT, sim.measured, noise, visual_sigma_m=visual_sigma_m,
                          velocity_world_imu=v, bias=bias, bias_prior_sigmas=prior)
    assert "bg0.x" not in system.columns and "ba0.x" in system.columns
    pims = [preintegrate(sim.measured, times[k], times[k + 1], noise) for k in range(len(times) - 1)]
    n = len(system.columns)
    e0 = _whitened_errors(times, T_world_cam, pims, v, bias, np.zeros(n), system.columns, prior, visual_sigma_m)
    J = np.zeros((len(e0), n))
    for i in range(n):
        dz = np.zeros(n)
        dz[i] = FD_STEP
        ep = _whitened_errors(times, T_world_cam, pims, v, bias, dz, system.columns, prior, visual_sigma_m)
        em = _whitened_errors(times, T_world_cam, pims, v, bias, -dz, system.columns, prior, visual_sigma_m)
        J[:, i] = (ep - em) / (2 * FD_STEP)
    A = system.A.toarray()
    assert A.shape == J.shape
    np.testing.assert_allclose(A, J, atol=FD_REL_TOL * np.abs(J).max())
    np.testing.assert_allclose(system.b, -e0, atol=FD_REL_TOL * np.abs(e0).max())


def test_bound_grows_continuously_with_visual_noise():
    """sigma -> 0 gives the exact-shape bound; more visual noise never helps."""
    traj = _handheld(2.0, seed=1)
    times = np.arange(0.0, 2.0 + 1e-9, 0.2)
    sim = simulate_imu(traj, T_CAM_IMU_DEFAULT, IMU_PRESETS["ideal"], 2.0, np.random.default_rng(0))
    T_world_cam = traj.T_world_cam(times)
    noise = ImuNoise(accel_bias_sigma=0.0, gyro_bias_sigma=0.0)
    sigmas = [imu_scale_bound(times, T_world_cam, T_CAM_IMU_DEFAULT, sim.truth, noise, visual_sigma_m=s).sigma_rel
              for s in (0.0, 1e-7, 1e-3, 3e-3)]
    assert sigmas[1] == pytest.approx(sigmas[0], rel=1e-4)
    assert sigmas[0] < sigmas[2] < sigmas[3]


MC_DRAWS = 400
MC_DURATION_S = 3.0
MC_KEYFRAME_DT_S = 0.25
"""On the IMU's 5 ms grid: no interpolated reading shared by two intervals."""
MC_TURN_ON = (0.01, 1e-3)
"""Turn-on bias std (accel m/s^2, gyro rad/s), simulated and given to the bound as the prior
(the first keyframe at t = 0 carries exactly the turn-on bias)."""
MC_P_TWO_SIDED = 1e-3
"""The linearised least-squares error is Gaussian with the bound's covariance when the bound is
right: N mean(e^2) / sigma^2 ~ chi^2_N, accepted inside its central 99.9 % (for N = 300 a
ratio of stds within about [0.89, 1.11]); a bound off by a factor (missing sqrt 2, wrong density
units, a dropped random-walk term) falls outside."""


@pytest.mark.parametrize("visual_sigma_m", [0.0, 3e-4])
def test_monte_carlo_scale_error_of_the_efficient_estimator_matches_the_bound(visual_sigma_m):
    traj = SampledOnce(_handheld(MC_DURATION_S, seed=2))
    times = np.arange(0.0, MC_DURATION_S + 1e-9, MC_KEYFRAME_DT_S)
    T_world_cam = traj.trajectory.T_world_cam(times)
    _, v, _, _ = imu_kinematics(traj.trajectory, T_CAM_IMU_DEFAULT, times)
    params = dataclasses.replace(IMU_PRESETS["euroc"], accel_bias_sigma=MC_TURN_ON[0], gyro_bias_sigma=MC_TURN_ON[1])
    noise = ImuNoise(accel_bias_sigma=MC_TURN_ON[0], gyro_bias_sigma=MC_TURN_ON[1])
    truth = simulate_imu(traj, T_CAM_IMU_DEFAULT, params, MC_DURATION_S, np.random.default_rng(0)).truth
    bound = imu_scale_bound(times, T_world_cam, T_CAM_IMU_DEFAULT, truth, noise, velocity_world_imu=v,
                            bias_prior_sigmas=MC_TURN_ON, visual_sigma_m=visual_sigma_m)
    errors = np.empty((MC_DRAWS, 3))
    for n in range(MC_DRAWS):
        sim = simulate_imu(traj, T_CAM_IMU_DEFAULT, params, MC_DURATION_S, np.random.default_rng(1000 + n))
        offsets = np.random.default_rng(5000 + n).normal(0.0, visual_sigma_m, size=(len(times), 3))
        system = scale_system(times, T_world_cam, T_CAM_IMU_DEFAULT, sim.measured, noise, velocity_world_imu=v,
                              bias_prior_sigmas=MC_TURN_ON, visual_sigma_m=visual_sigma_m, visual_offsets_m=offsets)
        step = linearised_scale_step(system)
        errors[n] = [step.scale_rel_error, *step.tilt_rad]
    lo, hi = scipy.stats.chi2.ppf([MC_P_TWO_SIDED / 2, 1 - MC_P_TWO_SIDED / 2], MC_DRAWS)
    assert lo < np.sum(errors[:, 0] ** 2) / bound.sigma_rel ** 2 < hi
    # Jointly with the two tilt angles: sum of e^T C^-1 e ~ chi^2 with 3 N degrees of freedom.
    lo3, hi3 = scipy.stats.chi2.ppf([MC_P_TWO_SIDED / 2, 1 - MC_P_TWO_SIDED / 2], 3 * MC_DRAWS)
    mahalanobis = np.einsum("ni,ij,nj->", errors, np.linalg.inv(bound.covariance_global), errors)
    assert lo3 < mahalanobis < hi3


def test_fitted_velocities_give_the_bound_of_the_true_ones():
    traj = _handheld(2.0, seed=3)
    times = np.arange(0.0, 2.0 + 1e-9, 0.25)
    T_world_cam = traj.T_world_cam(times)
    _, v, _, _ = imu_kinematics(traj, T_CAM_IMU_DEFAULT, times)
    truth = simulate_imu(traj, T_CAM_IMU_DEFAULT, IMU_PRESETS["ideal"], 2.0, np.random.default_rng(0)).truth
    noise = ImuNoise()
    given = imu_scale_bound(times, T_world_cam, T_CAM_IMU_DEFAULT, truth, noise, velocity_world_imu=v)
    fitted = imu_scale_bound(times, T_world_cam, T_CAM_IMU_DEFAULT, truth, noise)
    assert fitted.sigma_rel == pytest.approx(given.sigma_rel, rel=1e-6)
    np.testing.assert_allclose(fitted.covariance_global, given.covariance_global, rtol=1e-5)


@pytest.mark.parametrize("error, bound, holds", [
    (0.017, 0.0144, True),     # the orbit: 1.7 % off against a 1.44 % bound (3 bounds: 4.3 %)
    (0.045, 0.0144, False),    # beyond 3 bounds
    (-0.030, 0.0144, True),    # the sign does not matter
    (0.009, 0.0032, True),     # tight bound: under 3 bounds (0.96 %) and under 1 %
    (0.0097, 0.0032, False),   # tight bound: under 1 % but beyond 3 bounds (0.96 %)
    (0.0099, 0.0034, True),    # the bound is not tight: 3 bounds = 1.02 %
    (0.012, 0.0050, True),     # over 1 % is allowed where the bound is 0.5 %
    (0.001, float("nan"), False),
    (0.001, 0.0, False),
])
def test_imu_scale_criterion_closed_form_cases(error, bound, holds):
    """3 x 0.33 % = 0.99 %: under a tight bound the 1 % target follows from the 3-bound part, and
    the statement names both."""
    got, statement = imu_scale_criterion(error, bound)
    assert got is holds, statement
    assert "scale error" in statement

