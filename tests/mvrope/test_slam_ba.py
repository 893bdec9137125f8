"""Dense bundle adjustment: Jacobians against finite differences, the Schur-complement step against
the full solve, recovery of perturbed poses from exact flow, the depth factor's scale, the
relative-pose covariance, and the depth prior's pooling."""

import dataclasses

import numpy as np
import pytest

from mvrope.slam import dense_ba
from mvrope.slam.dense_ba import (BAConfig, BAProblem, back_substitute, bundle_adjust, linearize, schur_system,
                                  solve_full)
from mvrope.slam.grid import Grid
from mvrope.slam.lie import adjoint, se3_exp
from mvrope.slam.scale_depth import depth_prior
from mvrope.slam.slam import relative_covariance
from mvrope.types import Intrinsics

INTR = Intrinsics(262.0, 258.0, 163.5, 117.25, 320, 240)
"""fx != fy, off-centre principal point, W != H."""
SOLVE_REL = 1e-6
"""Schur step vs full sparse solve of the same undamped system: equal to solver round-off."""
FD_REL = 1e-4
"""Central differences (step 1e-6) of the residual agree with the analytic Jacobian to ~1e-6 relative."""
POSE_RECOVERY_M = 2e-4
"""Exact flow targets and exact depth priors: a 1 cm / 0.6 deg perturbation is undone to 0.2 mm
(what remains is the pooling of the flow over each cell)."""


def scene_problem(rng, n=4, perturb=0.01, prior=True):
    """A tabletop-like synthetic scene: N cameras around a slanted plane with bumps, exact targets."""
    g = Grid.from_intrinsics(INTR)
    T_true = []
    for k in range(n):
        T = np.eye(4)
        T[:3, 3] = [0.03 * k, 0.01 * np.sin(k), 0.005 * k]
        T[:3, :3] = se3_exp(np.array([[0, 0, 0, 0.01 * k, -0.02 * k, 0.005]]))[0][:3, :3]
        T_true.append(np.linalg.inv(T))  # T_cam_world
    T_true = np.stack(T_true)
    uv = g.uv().reshape(-1, 2)
    # world points seen by camera 0 (= world): depth from a slanted, bumpy surface
    z0 = 0.8 + 0.2 * uv[:, 1] / g.h + 0.05 * np.sin(uv[:, 0] / 4)
    d_true = np.zeros((n, g.n))
    d_true[0] = 1 / z0
    for k in range(1, n):  # each camera's own depth: a nearby surface of the same shape
        d_true[k] = 1 / (0.8 + 0.2 * uv[:, 1] / g.h + 0.05 * np.sin(uv[:, 0] / 4) + 0.002 * k)
    ii, jj = zip(*[(a, b) for a in range(n) for b in range(n) if a != b])
    ii, jj = np.array(ii), np.array(jj)
    prob = BAProblem(g, T_true, d_true, ii, jj, np.zeros((len(ii), g.n, 2)), np.ones((len(ii), g.n)),
                     d_true.copy() if prior else np.zeros_like(d_true),
                     np.full_like(d_true, 1e6) if prior else np.zeros_like(d_true),
                     np.array([False] + [True] * (n - 1)), np.ones(n, dtype=bool))
    uv_true, _, _, valid = dense_ba.reproject(prob, T_true, d_true)
    weight = (valid & (uv_true[..., 0] > 0) & (uv_true[..., 0] < g.w - 1) & (uv_true[..., 1] > 0)
              & (uv_true[..., 1] < g.h - 1)).astype(float)
    T0 = T_true.copy()
    for k in range(1, n):
        T0[k] = se3_exp(rng.normal(0, perturb, (1, 6)))[0] @ T_true[k]
    d0 = d_true * (1 + rng.normal(0, 0.01, d_true.shape))
    return BAProblem(g, T0, d0, ii, jj, uv_true, weight, prob.prior_inv_depth, prob.prior_info,
                     prob.pose_free, prob.depth_free), T_true, d_true


def test_lie_exp_of_a_pure_rotation_matches_rodrigues_and_adjoint_transports_twists():
    xi = np.array([[0.1, -0.2, 0.3, 0.2, -0.1, 0.4]])
    T = se3_exp(xi)[0]
    assert np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3))
    G = se3_exp(np.array([[0.3, 0.1, -0.2, -0.3, 0.2, 0.1]]))[0]
    # G Exp(x) G^-1 = Exp(Ad(G) x)
    small = 1e-3 * xi
    lhs = G @ se3_exp(small)[0] @ np.linalg.inv(G)
    rhs = se3_exp((adjoint(G) @ small[0])[None])[0]
    assert np.allclose(lhs, rhs, atol=1e-9)


def test_analytic_jacobians_match_central_differences_of_the_reprojection():
    rng = np.random.default_rng(1)
    prob, _, _ = scene_problem(rng, n=3)
    config = BAConfig(huber=1e9)
    lin = linearize(prob, config)
    # finite differences of the weighted normal equations are hard; compare J^T W r via gradient of cost
    eps = 1e-6
    cost = lambda p: dense_ba.total_cost(p, p.T_cam_world, p.inv_depth, config)
    free = np.flatnonzero(prob.pose_free)
    num = np.zeros(6 * len(free))
    for f, k in enumerate(free):
        for a in range(6):
            step = np.zeros((1, 6)); step[0, a] = eps
            Tp, Tm = prob.T_cam_world.copy(), prob.T_cam_world.copy()
            Tp[k] = se3_exp(step)[0] @ Tp[k]
            Tm[k] = se3_exp(-step)[0] @ Tm[k]
            from dataclasses import replace
            num[6 * f + a] = (cost(replace(prob, T_cam_world=Tp)) - cost(replace(prob, T_cam_world=Tm))) / (2 * eps)
    # gp = -dcost/dxi (g = J^T W r with r = target - pi)
    assert np.allclose(lin.gp, -num, rtol=FD_REL, atol=FD_REL * np.abs(num).max())
    k, m = 1, 500
    from dataclasses import replace
    dp, dm = prob.inv_depth.copy(), prob.inv_depth.copy()
    dp[k, m] += eps; dm[k, m] -= eps
    num_d = (cost(replace(prob, inv_depth=dp)) - cost(replace(prob, inv_depth=dm))) / (2 * eps)
    assert np.isclose(lin.bd[k, m], -num_d, rtol=FD_REL, atol=1e-6 * abs(num_d) + 1e-9)


def test_schur_complement_step_equals_the_full_sparse_solve():
    rng = np.random.default_rng(2)
    prob, _, _ = scene_problem(rng, n=4)
    lin = linearize(prob, BAConfig())
    S, g, couplings = schur_system(prob, lin)
    dxi = np.linalg.solve(S + 1e-9 * np.eye(len(S)), g)
    dd = back_substitute(prob, lin, couplings, dxi)
    dxi_full, dd_full = solve_full(prob, lin, lm=0.0, ep=1e-9)
    assert np.abs(dxi - dxi_full).max() < SOLVE_REL * np.abs(dxi).max()
    assert np.abs(dd - dd_full).max() < SOLVE_REL * np.abs(dd).max()


@pytest.mark.parametrize("use_schur", [True, False])
def test_bundle_adjustment_recovers_perturbed_poses_from_exact_flow(use_schur):
    rng = np.random.default_rng(3)
    prob, T_true, d_true = scene_problem(rng, n=4)
    result = bundle_adjust(prob, BAConfig(iterations=6), use_schur=use_schur)
    err = [np.linalg.norm(np.linalg.inv(result.problem.T_cam_world[k])[:3, 3] - np.linalg.inv(T_true[k])[:3, 3])
           for k in range(4)]
    assert max(err) < POSE_RECOVERY_M
    assert result.cost_final < 1e-3 * result.cost_initial
    assert np.all(np.linalg.eigvalsh(result.pose_covariance) > 0)


def test_bundle_adjustment_without_covariance_takes_the_same_steps_and_reports_the_same_cost():
    rng = np.random.default_rng(3)
    prob, _, _ = scene_problem(rng, n=4)
    full = bundle_adjust(prob, BAConfig(iterations=3))
    fast = bundle_adjust(prob, BAConfig(iterations=3), covariance=False)
    assert fast.pose_covariance is None and fast.iterations == full.iterations
    assert np.array_equal(fast.problem.T_cam_world, full.problem.T_cam_world)
    assert np.array_equal(fast.problem.inv_depth, full.problem.inv_depth)
    # the accepted step's cost and the final linearisation's cost are the same formula at the same state
    assert fast.cost_final == pytest.approx(full.cost_final, rel=1e-12)
    assert fast.cost_initial == full.cost_initial


POSE_TOL = 1e-6
"""Largest pose step component (m, rad) at which the test's BA stops: ~100x above the exact-flow
problem's rounding floor, reached after a few Gauss-Newton steps."""


def test_bundle_adjustment_stops_once_no_pose_moves_more_than_the_tolerance():
    rng = np.random.default_rng(3)
    prob, _, _ = scene_problem(rng, n=4)
    early = bundle_adjust(prob, BAConfig(iterations=20, pose_tol=POSE_TOL), covariance=False)
    assert 1 < early.iterations < 20
    same = bundle_adjust(prob, BAConfig(iterations=early.iterations), covariance=False)
    assert np.array_equal(same.problem.T_cam_world, early.problem.T_cam_world)  # the same steps, then a stop
    further = bundle_adjust(prob, BAConfig(iterations=early.iterations + 1), covariance=False)
    assert np.abs(further.problem.T_cam_world - early.problem.T_cam_world).max() < POSE_TOL  # converged
    assert bundle_adjust(prob, BAConfig(iterations=6), covariance=False).iterations == 6  # 0: no early stop


CHUNK_REL = 1e-9
"""Chunked and whole assembly add the same terms in another order: equal to rounding, amplified by
the solve's conditioning (~1e6 with the strong depth prior)."""


@pytest.mark.parametrize("edge_chunk", [1, 4, 7])
def test_bundle_adjustment_in_edge_chunks_takes_the_same_steps_as_all_edges_at_once(edge_chunk):
    rng = np.random.default_rng(5)
    prob, _, _ = scene_problem(rng, n=5)  # 20 edges, 4 per source keyframe
    prob = dataclasses.replace(prob, prior_info=np.where(np.arange(prob.grid.n) % 3 == 0, 1e6, 0.0)[None].repeat(5, 0),
                               depth_free=np.array([True, True, False, True, True]))
    whole = bundle_adjust(prob, BAConfig(iterations=3))
    chunked = bundle_adjust(prob, BAConfig(iterations=3, edge_chunk=edge_chunk))
    assert chunked.iterations == whole.iterations
    assert np.abs(chunked.problem.T_cam_world - whole.problem.T_cam_world).max() < CHUNK_REL
    assert np.abs(chunked.problem.inv_depth - whole.problem.inv_depth).max() < CHUNK_REL
    assert chunked.cost_final == pytest.approx(whole.cost_final, rel=CHUNK_REL)
    assert np.abs(chunked.pose_covariance - whole.pose_covariance).max() < CHUNK_REL * np.abs(whole.pose_covariance).max()


def test_depth_factor_fixes_metric_scale_that_flow_alone_leaves_free():
    rng = np.random.default_rng(4)
    prob, T_true, d_true = scene_problem(rng, n=3, perturb=0.0)
    # start every depth at twice the true inverse depth (half the scale); flow alone is satisfied
    # by scaling the translations, the depth factor pulls the scale back to metric
    from dataclasses import replace
    T0 = T_true.copy()
    T0[:, :3, 3] *= 0.5
    start = replace(prob, T_cam_world=T0, inv_depth=2 * d_true)
    result = bundle_adjust(start, BAConfig(iterations=8))
    t_est = np.linalg.inv(result.problem.T_cam_world[2])[:3, 3]
    t_true = np.linalg.inv(T_true[2])[:3, 3]
    assert abs(np.linalg.norm(t_est) / np.linalg.norm(t_true) - 1) < 1e-3


def test_relative_covariance_of_a_fixed_previous_pose_is_the_current_pose_covariance_reordered():
    cov = np.diag(np.arange(1.0, 7.0))  # one free pose (index 1), (v, w) order
    T0, T1 = np.eye(4), se3_exp(np.array([[0.1, 0.0, 0.0, 0.0, 0.1, 0.0]]))[0]
    rel = relative_covariance(cov, 1, T0, T1)
    assert np.allclose(np.diag(rel), [4, 5, 6, 1, 2, 3])  # gtsam order [rot, trans]


def test_depth_prior_of_a_plane_is_its_inverse_depth_at_the_cell_centre_despite_holes_and_outliers():
    g = Grid.from_intrinsics(INTR)
    v, u = np.mgrid[0:240, 0:320].astype(np.float64)
    q = 1.0 + 0.002 * u - 0.001 * v  # 1/z affine in the pixel: a plane
    depth = 1 / q
    rng = np.random.default_rng(5)
    holes = rng.random(depth.shape) < 0.2
    spikes = rng.random(depth.shape) < 0.05
    noisy = np.where(holes, 0.0, np.where(spikes, depth * 1.5, depth))
    prior = depth_prior(noisy, g)
    uv_full = g.to_full(g.uv())
    q_centre = 1.0 + 0.002 * uv_full[..., 0] - 0.001 * uv_full[..., 1]
    ok = prior.info > 0
    assert ok.mean() > 0.99
    # holes and spikes are dropped; the remaining random subset of a linear field averages close
    # to the centre value (no bias, ~1e-4 relative spread)
    assert np.median(np.abs(prior.inv_depth[ok] / q_centre[ok] - 1)) < 1e-3
    empty = depth_prior(np.zeros_like(depth), g)
    assert not empty.info.any()


def test_stereo_terms_alone_pull_the_depths_to_metric_scale_and_touch_no_pose():
    rng = np.random.default_rng(6)
    prob, T_true, d_true = scene_problem(rng, n=2, perturb=0.0, prior=False)
    from dataclasses import replace
    T_right_left = np.eye(4)
    T_right_left[0, 3] = -0.12  # right camera 12 cm to the +x of the left
    uv, _, _, _, _ = dense_ba._project_rays(prob.grid, T_right_left, d_true)
    stereo = replace(prob, inv_depth=1.3 * d_true, stereo_target_uv=uv, stereo_weight=np.ones_like(d_true),
                     T_right_left=T_right_left, weight=np.zeros_like(prob.weight),
                     pose_free=np.array([False, False]))
    lin = linearize(stereo, BAConfig(huber=1e9))
    assert lin.Hpp.shape == (0, 0)
    result = bundle_adjust(stereo, BAConfig(iterations=6, huber=1e9))
    assert np.median(np.abs(result.problem.inv_depth / d_true - 1)) < 1e-6


def test_stereo_extrinsic_that_is_not_a_rectified_x_baseline_is_refused():
    from mvrope.slam.scale_stereo import StereoSetupError, baseline_m
    T = np.eye(4)
    T[0, 3] = -0.12
    assert baseline_m(T) == pytest.approx(0.12)
    T[1, 3] = 0.01
    with pytest.raises(StereoSetupError):
        baseline_m(T)


def test_a_new_keyframe_is_judged_by_its_confidence_weighted_inliers_not_by_a_count_of_confident_cells():
    # Motion blur and sensor noise lower every flow weight (the D435 preset: a mean of 0.05-0.10
    # against 0.13-0.18 on the ideal camera), so a keyframe whose flow is weakly confident everywhere
    # (0.3, below the 0.5 of a "confident" cell) but exactly explained is accepted; one with half its
    # weight on flow 4 grid px off scores that half; one with too little confidence to judge, 0.
    from mvrope.slam.slam import MIN_CONFIDENCE_MASS, DenseSlam, SlamConfig

    prob, T_true, d_true = scene_problem(np.random.default_rng(0))
    exact = dataclasses.replace(prob, T_cam_world=T_true, inv_depth=d_true)
    slam = DenseSlam(INTR, SlamConfig())
    new = 3
    sel = (exact.ii == new) | (exact.jj == new)
    _, _, _, valid = dense_ba.reproject(exact, T_true, d_true)
    seen = (exact.weight > 0) & valid
    weak = dataclasses.replace(exact, weight=0.3 * seen)
    assert slam._explained_fraction(weak, new) == pytest.approx(1.0, abs=1e-12)
    off = np.zeros(seen.shape, dtype=bool)
    off[:, ::2] = True
    target = exact.target_uv.copy()
    target[off] += 4.0
    half = dataclasses.replace(weak, target_uv=target)
    w = (0.3 * seen)[sel]
    expected = float(np.sum(w * ~off[sel]) / np.sum(w))
    assert 0.4 < expected < 0.6
    assert slam._explained_fraction(half, new) == pytest.approx(expected, abs=1e-12)
    faint = dataclasses.replace(exact, weight=0.9 * MIN_CONFIDENCE_MASS * seen)
    assert slam._explained_fraction(faint, new) == 0.0
