"""IMU scale factor pieces against the simulator's exact kinematics: preintegration, visual-inertial
alignment (VINS-Mono), and the BA's IMU terms (finite differences, one solve back to the truth)."""

import dataclasses

import gtsam
import numpy as np
import pytest

from mvrope.slam.dense_ba import BAConfig, BAProblem, bundle_adjust
from mvrope.slam.grid import Grid
from mvrope.slam.imu_alignment import align_visual_inertial, refine_inertial_only
from mvrope.slam.imu_preintegration import ImuNoise, preintegrate
from mvrope.slam.lie import se3_exp
from mvrope.slam.scale_imu import ImuTerms
from mvrope.types import Intrinsics
from sim.sensors.imu_model import IMU_PRESETS, T_CAM_IMU_DEFAULT, simulate_imu
from sim.trajectory import TrajectoryConfig, make_trajectory

KEYFRAME_DT_S = 0.2
DURATION_S = 4.0


def _simulation(preset: str, kind: str = "handheld", seed: int = 3):
    trajectory = make_trajectory(TrajectoryConfig(kind=kind, duration_s=DURATION_S), np.random.default_rng(seed))
    sim = simulate_imu(trajectory, T_CAM_IMU_DEFAULT, IMU_PRESETS[preset], DURATION_S, np.random.default_rng(seed))
    times = np.arange(0.0, DURATION_S + 1e-9, KEYFRAME_DT_S)
    T_world_cam = trajectory.sample(times).T_world_cam
    k = np.searchsorted(sim.truth.timestamps_s, times - 1e-9)
    return sim, times, T_world_cam, sim.velocity_world_imu[k], k


@pytest.fixture(scope="module")
def ideal():
    return _simulation("ideal")


@pytest.fixture(scope="module")
def euroc():
    return _simulation("euroc")


PREINT_POS_TOL_M = 5e-6
"""The midpoint rule is second order: over T = 0.2 s at dt = 5 ms the position error is about
T dt^2 |jerk| = 5e-6 m for a jerk of 1 m/s^3 (hand-held jitter); 2.0e-6 m is measured. Far below
a real IMU's noise over the same time (EuRoC: 2e-3 * 0.2^1.5 = 1.8e-4 m)."""
PREINT_ROT_TOL_DEG = 1e-3
"""Same order for the attitude (2.3e-4 deg measured); EuRoC's gyro noise over 0.2 s: 4e-3 deg."""


def test_preintegration_of_exact_readings_predicts_the_next_keyframe(ideal):
    sim, times, _, v, k = ideal
    noise = ImuNoise()
    worst_p, worst_r = 0.0, 0.0
    for a in range(len(times) - 1):
        pim = preintegrate(sim.measured, times[a], times[a + 1], noise)
        state = gtsam.NavState(gtsam.Pose3(sim.T_world_imu[k[a]]), v[a])
        pred = pim.predict(state, gtsam.imuBias.ConstantBias())
        T_true = sim.T_world_imu[k[a + 1]]
        worst_p = max(worst_p, np.linalg.norm(pred.position() - T_true[:3, 3]))
        dR = pred.attitude().matrix().T @ T_true[:3, :3]
        worst_r = max(worst_r, np.arccos(np.clip((np.trace(dR) - 1) / 2, -1, 1)))
    assert worst_p < PREINT_POS_TOL_M
    assert np.degrees(worst_r) < PREINT_ROT_TOL_DEG


def _visual_frame(T_world_cam, scale):
    """What monocular SLAM sees: poses in the first camera's frame, translations / scale."""
    T = np.linalg.inv(T_world_cam[0]) @ T_world_cam
    T[:, :3, 3] /= scale
    return T


@pytest.mark.parametrize("preset, scale_tol", [("ideal", 1e-4), ("euroc", 0.01)])
def test_alignment_recovers_scale_gravity_and_velocity(request, preset, scale_tol):
    # ideal: only the midpoint rule's error remains; euroc: white noise and bias walk over 4 s
    sim, times, T_world_cam, v_true, _ = request.getfixturevalue(preset)
    true_scale = 2.5
    Tv = _visual_frame(T_world_cam, true_scale)
    a = align_visual_inertial(times, Tv, T_CAM_IMU_DEFAULT, sim.measured, ImuNoise())
    assert a.ok, a.reason
    assert a.scale / true_scale == pytest.approx(1.0, abs=scale_tol)
    R_c0_world = np.linalg.inv(T_world_cam[0])[:3, :3]
    g_true = R_c0_world @ np.array([0.0, 0.0, -9.81])
    angle_deg = np.degrees(np.arccos(np.clip(a.gravity_world @ g_true / 9.81 ** 2, -1, 1)))
    assert angle_deg < (0.01 if preset == "ideal" else 0.1)
    v_c0 = v_true @ R_c0_world.T
    assert np.max(np.linalg.norm(a.velocities_world - v_c0, axis=1)) < (1e-4 if preset == "ideal" else 5e-3)
    # the navigation frame it defines has gravity straight down
    assert np.allclose(a.R_nav_world() @ a.gravity_world, [0, 0, -9.81], atol=1e-9)


def test_alignment_rejects_a_trajectory_that_does_not_fit_the_imu(ideal):
    sim, times, T_world_cam, _, _ = ideal
    Tv = _visual_frame(T_world_cam, 1.0)
    Tv[:, :3, 3] = Tv[::-1, :3, 3]  # positions played backwards: no scale and gravity explain it
    a = align_visual_inertial(times, Tv, T_CAM_IMU_DEFAULT, sim.measured, ImuNoise())
    assert not a.ok and a.reason


def _terms(sim, times, T_world_cam, v_true, *, gravity_free, perturb_rng=None, first_state_free=True):
    """IMU terms over the keyframes in the true navigation frame (= world)."""
    N = len(times)
    pims = tuple((n, n + 1, preintegrate(sim.measured, times[n], times[n + 1], ImuNoise())) for n in range(N - 1))
    v = v_true.copy()
    b = np.zeros((N, 6))
    R_nav_world = np.eye(3)
    if perturb_rng is not None:
        v = v + 0.02 * perturb_rng.standard_normal(v.shape)
        b = b + 0.01 * perturb_rng.standard_normal(b.shape)
        R_nav_world = gtsam.Rot3.Expmap(np.r_[0.01, -0.02, 0.0]).matrix()
    state_free = np.ones(N, dtype=bool)
    state_free[0] = first_state_free
    return ImuTerms(T_CAM_IMU_DEFAULT, R_nav_world, pims, v, b, state_free, gravity_free, ImuNoise(),
                    bias_prior_at=0)


FD_STEP = 1e-6
FD_REL_TOL = 1e-4
"""Central differences of a smooth cost at step 1e-6: relative error ~1e-8, kept 100x looser."""


def test_imu_terms_gradient_matches_finite_differences(euroc):
    sim, times, T_world_cam, v_true, _ = euroc
    rng = np.random.default_rng(0)
    T_cw = np.linalg.inv(T_world_cam[:6]) @ np.stack([se3_exp(0.01 * rng.standard_normal(6))[0] for _ in range(6)])
    terms = _terms(sim, times[:6], T_world_cam[:6], v_true[:6], gravity_free=True, perturb_rng=rng)
    free_index = np.array([-1, 0, 1, 2, 3, 4])
    H, g, cost = terms.linearize(T_cw, free_index)
    assert cost == pytest.approx(terms.error(T_cw))

    def cost_at(z):
        T = T_cw.copy()
        T[1:] = se3_exp(z[:30].reshape(5, 6)) @ T_cw[1:]
        return terms.retract(z[30:]).error(T)

    n = H.shape[0]
    grad = np.zeros(n)
    for c in range(n):
        e = np.zeros(n)
        e[c] = FD_STEP
        grad[c] = (cost_at(e) - cost_at(-e)) / (2 * FD_STEP)
    # the step solves H dz = g with g = -gradient (Gauss-Newton)
    assert np.allclose(g, -grad, rtol=FD_REL_TOL, atol=FD_REL_TOL * np.abs(grad).max())


def test_imu_terms_alone_pull_perturbed_poses_back_to_the_truth(ideal):
    # Without visual edges, exact IMU terms pin every pose once the first pose and velocity are
    # fixed: one BA call with the IMU as its only terms must return the true trajectory.
    sim, times, T_world_cam, v_true, _ = ideal
    N = 8
    rng = np.random.default_rng(1)
    T_true = np.linalg.inv(T_world_cam[:N])
    T_start = T_true.copy()
    T_start[1:] = np.stack([se3_exp(np.r_[0.01 * rng.standard_normal(3), 0.005 * rng.standard_normal(3)])[0]
                            for _ in range(N - 1)]) @ T_true[1:]
    terms = _terms(sim, times[:N], T_world_cam[:N], v_true[:N], gravity_free=False,
                   first_state_free=False)
    grid = Grid.from_intrinsics(Intrinsics(100.0, 100.0, 40.0, 30.0, 80, 60))
    M = grid.n
    problem = BAProblem(grid, T_start, np.ones((N, M)), np.zeros(0, int), np.zeros(0, int), np.zeros((0, M, 2)),
                        np.zeros((0, M)), np.ones((N, M)), np.ones((N, M)), np.r_[False, np.ones(N - 1, bool)],
                        np.zeros(N, bool))
    result = bundle_adjust(problem, BAConfig(iterations=6, lm_init=1e-8), covariance=False, extra=terms)
    err = np.linalg.norm(np.linalg.inv(result.problem.T_cam_world)[:, :3, 3] - T_world_cam[:N, :3, 3], axis=1)
    assert err.max() < 1e-5


@pytest.mark.parametrize("preset, scale_tol", [("ideal", 5e-4), ("euroc", 0.01)])
def test_inertial_only_refinement_corrects_a_wrong_map_scale(request, preset, scale_tol):
    # The map (world = first camera) 10 % too small and the velocities 10 % too slow: the
    # refinement must return the factor that makes it metric again. ideal: the midpoint rule's
    # 2e-6 m per 0.2 s against ~3 cm of motion per interval leaves ~1e-4 (1.6e-4 measured).
    sim, times, T_world_cam, v_true, _ = request.getfixturevalue(preset)
    T_cw = np.linalg.inv(_visual_frame(T_world_cam, 1.0 / 0.9))
    R_c0_world = np.linalg.inv(T_world_cam[0])[:3, :3]
    terms = _terms(sim, times, T_world_cam, v_true, gravity_free=True)
    terms = dataclasses.replace(terms, R_nav_world=R_c0_world.T, velocities=0.9 * v_true)
    factor, refined = refine_inertial_only(terms, T_cw)
    assert factor * 0.9 == pytest.approx(1.0, abs=scale_tol)
    assert np.allclose(refined.R_nav_world, R_c0_world.T, atol=2e-3)
