"""The object-level pose graph: known-truth recovery, robustness, symmetry, ISAM2, covariances."""

import dataclasses

import gtsam
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mvrope.errors import ConfigError
from mvrope.geometry.transforms import invert_transform, look_at
from mvrope.objects.pose_graph import (CameraEdge, IncrementalPoseGraph, ObjectEdge, PoseGraphConfig,
                                       PoseGraphProblem, geometric_median, robust_rotation_mean, rotation_y,
                                       solve_pose_graph, y_alignment_angle)

N_CAMERAS = 24
VIEW_SIGMA_ROT_RAD = np.radians(0.5)
"""Per-view noise of the synthetic object edges: a typical single-view NOCS pose (0.5 deg, 2 mm)."""
VIEW_SIGMA_M = 2e-3
LOG_SCALE_SIGMA = 0.01
EXACT_ROT_RAD = 1e-6
"""Noise-free edges: the optimum is the truth; LM stops at a relative error decrease of 1e-5,
which leaves ~1e-7 of a 1e-2 rad start."""
EXACT_M = 1e-6
ROBUST_ROT_DEG = 2.0
"""Issue 5: with 30 % gross outlier edges the fused pose stays within 2 deg and 1 cm."""
ROBUST_M = 0.01
ISAM_VS_BATCH_ROT_RAD = 1e-5
"""ISAM2 after a few extra relinearisation steps and batch LM reach the same optimum up to the
convergence tolerances (LM relative decrease 1e-5, ISAM2 relinearisation threshold 1e-4 rad
on a ~1e-3 rad correction), ~1e-6; 1e-5 leaves a margin."""
ISAM_VS_BATCH_M = 1e-5
COVARIANCE_RTOL = 1e-4
"""Closed-form marginal vs gtsam's: the camera prior (1e-6) perturbs the object's marginal by
~1e-12 / 1e-5 = 1e-7 relative."""
MEAN_EXACT = 1e-9
"""Weiszfeld on exact inliers stops at a data point, to round-off."""


def random_rotation(rng):
    return Rotation.random(random_state=rng.integers(2**31)).as_matrix()


def pose(R, t):
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def perturbation(rng, sigma_rot, sigma_m):
    return pose(Rotation.from_rotvec(rng.normal(size=3) * sigma_rot).as_matrix(), rng.normal(size=3) * sigma_m)


def rotation_error_deg(R_est, R_true, y_symmetric=False):
    if y_symmetric:
        return float(np.degrees(np.arccos(np.clip(R_est[:, 1] @ R_true[:, 1], -1, 1))))
    return float(np.degrees(Rotation.from_matrix(R_est.T @ R_true).magnitude()))


@dataclasses.dataclass
class Scene:
    T_world_cam: dict
    T_world_obj: dict
    log_scale: dict
    y_symmetric: dict


def make_scene(rng) -> Scene:
    """Cameras on a 120 deg arc around a tabletop, looking at it; three objects, one symmetric."""
    azimuth = np.radians(np.linspace(0, 120, N_CAMERAS))
    cams = {i: look_at([0.6 * np.cos(a), 0.6 * np.sin(a), 0.45], [0.0, 0.0, 0.05]) for i, a in enumerate(azimuth)}
    objs = {0: pose(random_rotation(rng), [0.05, -0.1, 0.05]), 1: pose(random_rotation(rng), [-0.1, 0.1, 0.08]),
            2: pose(np.eye(3), [0.12, 0.08, 0.1])}
    return Scene(cams, objs, {0: np.log(0.25), 1: np.log(0.18), 2: np.log(0.3)}, {0: False, 1: False, 2: True})


def edges_of(scene: Scene, rng, noise=True, spin_symmetric=False):
    cov = np.diag([VIEW_SIGMA_ROT_RAD ** 2] * 3 + [VIEW_SIGMA_M ** 2] * 3)
    out = []
    for i, T_wc in scene.T_world_cam.items():
        for k, T_wo in scene.T_world_obj.items():
            Z = invert_transform(T_wc) @ T_wo
            if noise:
                Z = Z @ perturbation(rng, VIEW_SIGMA_ROT_RAD, VIEW_SIGMA_M)
            if spin_symmetric and scene.y_symmetric[k]:
                Z[:3, :3] = Z[:3, :3] @ rotation_y(rng.uniform(-np.pi, np.pi))
            log_s = scene.log_scale[k] + (rng.normal() * LOG_SCALE_SIGMA if noise else 0.0)
            out.append(ObjectEdge(i, k, Z, cov, log_s, LOG_SCALE_SIGMA ** 2, scene.y_symmetric[k]))
    return out


def camera_edges(T_world_cam):
    ids = sorted(T_world_cam)
    return tuple(CameraEdge(a, b, invert_transform(T_world_cam[a]) @ T_world_cam[b], np.eye(6) * 1e-12)
                 for a, b in zip(ids[:-1], ids[1:]))


def with_gross_outliers(edges, fraction, rng):
    """``fraction`` of each object's edges replaced: a random rotation, the centre moved 10 cm."""
    edges = list(edges)
    for obj in sorted({e.obj for e in edges}):
        idx = [i for i, e in enumerate(edges) if e.obj == obj]
        for i in rng.choice(idx, size=int(round(fraction * len(idx))), replace=False):
            T = edges[i].T_cam_obj.copy()
            T[:3, :3] = random_rotation(rng)
            d = rng.normal(size=3)
            T[:3, 3] += 0.1 * d / np.linalg.norm(d)
            edges[i] = dataclasses.replace(edges[i], T_cam_obj=T)
    return edges


def errors(solution, scene):
    return {k: (rotation_error_deg(solution.T_world_obj[k][:3, :3], T[:3, :3], scene.y_symmetric[k]),
                float(np.linalg.norm(solution.T_world_obj[k][:3, 3] - T[:3, 3])))
            for k, T in scene.T_world_obj.items()}


@pytest.mark.parametrize("loss", ["l2", "huber", "gnc"])
def test_noise_free_edges_recover_the_truth_from_perturbed_cameras(loss):
    rng = np.random.default_rng(0)
    scene = make_scene(rng)
    start = {i: T if i == 0 else T @ perturbation(rng, 0.01, 0.01) for i, T in scene.T_world_cam.items()}
    problem = PoseGraphProblem(start, camera_edges(scene.T_world_cam), tuple(edges_of(scene, rng, noise=False)))
    sol = solve_pose_graph(problem, PoseGraphConfig(loss=loss))
    for k, (rot_deg, trans_m) in errors(sol, scene).items():
        assert np.radians(rot_deg) < EXACT_ROT_RAD and trans_m < EXACT_M, (k, rot_deg, trans_m)
        assert abs(sol.log_scale[k] - scene.log_scale[k]) < EXACT_M
    for i, T in scene.T_world_cam.items():
        assert np.allclose(sol.T_world_cam[i], T, atol=EXACT_M)
    assert sol.edge_inlier.all()


def test_fused_pose_is_more_accurate_than_the_median_single_view():
    rng = np.random.default_rng(1)
    scene = make_scene(rng)
    edges = edges_of(scene, rng)
    sol = solve_pose_graph(PoseGraphProblem(scene.T_world_cam, camera_edges(scene.T_world_cam), tuple(edges)),
                           PoseGraphConfig())
    fused = errors(sol, scene)
    for k, T in scene.T_world_obj.items():
        single = [(rotation_error_deg((scene.T_world_cam[e.camera] @ e.T_cam_obj)[:3, :3], T[:3, :3],
                                      scene.y_symmetric[k]),
                   np.linalg.norm((scene.T_world_cam[e.camera] @ e.T_cam_obj)[:3, 3] - T[:3, 3]))
                  for e in edges if e.obj == k]
        med_rot, med_m = np.median(single, axis=0)
        print(f"object {k}: fused {fused[k][0]:.3f} deg {fused[k][1] * 1e3:.2f} mm, "
              f"median single view {med_rot:.3f} deg {med_m * 1e3:.2f} mm")
        assert fused[k][0] < med_rot and fused[k][1] < med_m


def test_gnc_stays_within_2deg_1cm_with_30_percent_gross_outliers_and_least_squares_does_not():
    rng = np.random.default_rng(2)
    scene = make_scene(rng)
    edges = with_gross_outliers(edges_of(scene, rng), 0.3, rng)
    problem = PoseGraphProblem(scene.T_world_cam, camera_edges(scene.T_world_cam), tuple(edges))
    result = {loss: errors(solve_pose_graph(problem, PoseGraphConfig(loss=loss)), scene)
              for loss in ("gnc", "huber", "l2")}
    for loss, errs in result.items():
        print(loss, {k: (round(r, 3), round(m * 1e3, 2)) for k, (r, m) in errs.items()}, "(deg, mm)")
    assert all(r < ROBUST_ROT_DEG and m < ROBUST_M for r, m in result["gnc"].values())
    assert any(r > ROBUST_ROT_DEG or m > ROBUST_M for r, m in result["l2"].values())


def test_gnc_flags_the_replaced_edges_as_outliers():
    rng = np.random.default_rng(3)
    scene = make_scene(rng)
    clean = edges_of(scene, rng)
    edges = with_gross_outliers(clean, 0.3, rng)
    replaced = np.array([not np.array_equal(a.T_cam_obj, b.T_cam_obj) for a, b in zip(clean, edges)])
    sol = solve_pose_graph(PoseGraphProblem(scene.T_world_cam, camera_edges(scene.T_world_cam), tuple(edges)),
                           PoseGraphConfig(loss="gnc"))
    assert np.array_equal(sol.edge_inlier, ~replaced)


def test_symmetric_views_leave_rotation_about_y_free():
    """Views of a y-symmetric object, each turned about its y axis at random, are consistent:
    the graph error at the optimum is ~0 and the y axis and centre are exact."""
    rng = np.random.default_rng(4)
    scene = make_scene(rng)
    problem = PoseGraphProblem(scene.T_world_cam, camera_edges(scene.T_world_cam),
                               tuple(edges_of(scene, rng, noise=False, spin_symmetric=True)))
    sol = solve_pose_graph(problem, PoseGraphConfig(loss="l2"))
    rot_deg, trans_m = errors(sol, scene)[2]
    assert np.radians(rot_deg) < EXACT_ROT_RAD and trans_m < EXACT_M
    assert sol.error_final < 1e-8
    # the same spun views treated as non-symmetric contradict each other
    rigid = tuple(dataclasses.replace(e, y_symmetric=False) for e in problem.object_edges)
    assert solve_pose_graph(dataclasses.replace(problem, object_edges=rigid),
                            PoseGraphConfig(loss="l2")).error_final > 1e3


def test_incremental_isam2_reaches_the_batch_solution():
    rng = np.random.default_rng(5)
    scene = make_scene(rng)
    edges = edges_of(scene, rng)
    cam_edges = camera_edges(scene.T_world_cam)
    config = PoseGraphConfig(loss="huber")
    batch = solve_pose_graph(PoseGraphProblem(scene.T_world_cam, cam_edges, tuple(edges)), config)
    inc = IncrementalPoseGraph(config)
    for i, T in sorted(scene.T_world_cam.items()):
        inc.add_keyframe(i, T, None if i == 0 else cam_edges[i - 1], [e for e in edges if e.camera == i])
    inc.refine(5)
    incremental = inc.solution()
    for k in scene.T_world_obj:
        R_a, R_b = batch.T_world_obj[k][:3, :3], incremental.T_world_obj[k][:3, :3]
        if scene.y_symmetric[k]:  # compare what is observable: the y axis
            assert np.arccos(np.clip(R_a[:, 1] @ R_b[:, 1], -1, 1)) < ISAM_VS_BATCH_ROT_RAD
        else:
            assert Rotation.from_matrix(R_a.T @ R_b).magnitude() < ISAM_VS_BATCH_ROT_RAD
        assert np.linalg.norm(batch.T_world_obj[k][:3, 3] - incremental.T_world_obj[k][:3, 3]) < ISAM_VS_BATCH_M


def test_marginal_covariance_of_one_view_is_its_edge_covariance_and_halves_with_two():
    rng = np.random.default_rng(6)
    A = rng.normal(size=(6, 6)) * 1e-3
    cov = A @ A.T + np.eye(6) * 1e-6
    T_world_cam = {0: look_at([0.5, 0.2, 0.4], [0, 0, 0])}
    edge = ObjectEdge(0, 0, pose(random_rotation(rng), [0.02, -0.01, 0.6]), cov, np.log(0.2), 1e-4)
    config = PoseGraphConfig(loss="l2")
    floor = np.diag([config.min_object_sigma_rot_rad ** 2] * 3 + [config.min_object_sigma_m ** 2] * 3)
    one = solve_pose_graph(PoseGraphProblem(T_world_cam, (), (edge,)), config).covariance[0]
    assert np.allclose(one[:6, :6], cov + floor, rtol=COVARIANCE_RTOL, atol=0)
    assert np.isclose(one[6, 6], 1e-4 + config.min_log_scale_sigma ** 2, rtol=COVARIANCE_RTOL)
    two = solve_pose_graph(PoseGraphProblem(T_world_cam, (), (edge, edge)), config).covariance[0]
    assert np.allclose(two[:6, :6], (cov + floor) / 2, rtol=COVARIANCE_RTOL, atol=0)


def test_fused_log_scale_is_the_inverse_variance_weighted_mean():
    rng = np.random.default_rng(7)
    T_world_cam = {0: np.eye(4)}
    log_s = rng.normal(size=5) * 0.05 + np.log(0.2)
    var = rng.uniform(1e-5, 1e-3, size=5)
    edges = tuple(ObjectEdge(0, 0, pose(np.eye(3), [0, 0, 0.6]), np.eye(6) * 1e-6, float(a), float(v))
                  for a, v in zip(log_s, var))
    config = PoseGraphConfig(loss="l2")
    w = 1 / (var + config.min_log_scale_sigma ** 2)
    sol = solve_pose_graph(PoseGraphProblem(T_world_cam, (), edges), config)
    assert abs(sol.log_scale[0] - np.sum(w * log_s) / np.sum(w)) < MEAN_EXACT


def test_robust_rotation_mean_ignores_40_percent_outliers():
    rng = np.random.default_rng(8)
    R_true = random_rotation(rng)
    R = np.stack([R_true] * 18 + [random_rotation(rng) for _ in range(12)])
    rng.shuffle(R)
    assert Rotation.from_matrix(robust_rotation_mean(R).T @ R_true).magnitude() < MEAN_EXACT


def test_robust_rotation_mean_of_y_free_samples_finds_the_y_axis():
    rng = np.random.default_rng(9)
    R_true = random_rotation(rng)
    R = np.stack([R_true @ rotation_y(a) for a in rng.uniform(-np.pi, np.pi, 20)]
                 + [random_rotation(rng) for _ in range(8)])
    est = robust_rotation_mean(R, np.ones(len(R), dtype=bool))
    assert np.arccos(np.clip(est[:, 1] @ R_true[:, 1], -1, 1)) < MEAN_EXACT


def test_y_alignment_angle_recovers_a_known_turn():
    rng = np.random.default_rng(10)
    R = random_rotation(rng)
    assert abs(y_alignment_angle(R @ rotation_y(0.7), R) - 0.7) < MEAN_EXACT


def test_geometric_median_ignores_a_minority_of_far_points():
    rng = np.random.default_rng(11)
    p = np.concatenate([np.tile([0.1, -0.2, 0.3], (7, 1)), rng.normal(size=(5, 3))])
    assert np.linalg.norm(geometric_median(p) - [0.1, -0.2, 0.3]) < MEAN_EXACT


def test_empty_problem_and_cameras_without_objects_solve_without_error():
    empty = solve_pose_graph(PoseGraphProblem({}), PoseGraphConfig())
    assert empty.T_world_obj == {} and empty.T_world_cam == {}
    T = {0: np.eye(4), 1: pose(np.eye(3), [0.1, 0, 0])}
    sol = solve_pose_graph(PoseGraphProblem(T, camera_edges(T)), PoseGraphConfig())
    assert sol.T_world_obj == {} and np.allclose(sol.T_world_cam[1], T[1])


def test_non_finite_edge_is_rejected():
    T = {0: np.eye(4)}
    bad = ObjectEdge(0, 0, pose(np.eye(3), [np.nan, 0, 1]), np.eye(6) * 1e-6, 0.0, 1e-4)
    with pytest.raises(ValueError, match="non-finite"):
        solve_pose_graph(PoseGraphProblem(T, (), (bad,)), PoseGraphConfig())


@pytest.mark.parametrize("kwargs", [{"loss": "cauchy"}, {"gnc_loss": "l1"}, {"huber_probability": 1.0},
                                    {"free_rotation_sigma_rad": 0.0}, {"max_iterations": 0}])
def test_bad_pose_graph_config_is_a_config_error(kwargs):
    with pytest.raises(ConfigError):
        PoseGraphConfig(**kwargs)


def test_gtsam_between_error_is_in_the_measured_object_frame():
    """The convention the symmetric y-freeing relies on: for T_obj = T_cam Z Ry(a), gtsam's
    BetweenFactorPose3 error is exactly (0, a, 0, 0, 0, 0)."""
    rng = np.random.default_rng(12)
    T_cam = pose(random_rotation(rng), [0.1, 0.2, 0.3])
    Z = pose(random_rotation(rng), [0.0, 0.05, 0.6])
    T_obj = T_cam @ Z @ pose(rotation_y(0.4), np.zeros(3))
    values = gtsam.Values()
    values.insert(0, gtsam.Pose3(T_cam))
    values.insert(1, gtsam.Pose3(T_obj))
    f = gtsam.BetweenFactorPose3(0, 1, gtsam.Pose3(Z), gtsam.noiseModel.Unit.Create(6))
    assert np.allclose(f.unwhitenedError(values), [0, 0.4, 0, 0, 0, 0], atol=1e-12)


def test_an_object_whose_factors_were_all_dropped_gets_no_covariance_instead_of_an_error():
    """GNC can drop every factor on an object's pose or scale; the final graph then lacks its keys
    and gtsam's marginals would raise. The other objects keep their covariances."""
    from mvrope.objects.pose_graph import _covariances, build_graph, object_key, scale_key

    rng = np.random.default_rng(8)
    T_world_cam = {0: look_at([0.5, 0.2, 0.4], [0, 0, 0])}
    edges = tuple(ObjectEdge(0, k, pose(random_rotation(rng), [0.1 * k, 0.0, 0.6]), np.eye(6) * 1e-6,
                             np.log(0.2), 1e-4) for k in (0, 1))
    g = build_graph(PoseGraphProblem(T_world_cam, (), edges), PoseGraphConfig(loss="l2"))
    kept = gtsam.NonlinearFactorGraph()
    for i in range(g.graph.size()):
        factor = g.graph.at(i)
        if not {object_key(1), scale_key(1)} & set(factor.keys()):
            kept.add(factor)
    cov = _covariances(kept, g.values, [0, 1])
    assert cov[1] is None
    assert cov[0] is not None and np.isfinite(cov[0]).all() and np.all(np.linalg.eigvalsh(cov[0]) > 0)
