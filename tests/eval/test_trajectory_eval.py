"""TUM files, evo-style association, ATE/RPE: known truth, and agreement with evo itself."""

import copy
import importlib.util

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mvrope.errors import InputFileError
from mvrope.eval.trajectory_metrics import pairs_by_path, trajectory_metrics
from mvrope.io.tum import TumTrajectory, associate_timestamps, read_tum, write_tum

EXACT_TOL = 1e-9
"""Metres/degrees. Noiseless recovery through Umeyama and 4x4 inverses on O(1) data: ~1e-14."""
EVO_TOL = 1e-6
"""The issue's requirement for agreement with evo (in practice the gap is ~1e-15)."""
ROUND_TRIP_TOL = 1e-12
"""repr() round-trips float64 exactly; the quaternion <-> matrix conversion adds ~1e-16."""


def smooth_trajectory(rng, n=200, rate_hz=30.0):
    """Handheld-like camera path (m, s): a slow loop with wobble, as TumTrajectory."""
    t = 1000.0 + np.arange(n) / rate_hz
    s = np.linspace(0, 2 * np.pi, n)
    p = np.c_[1.5 * np.cos(s), 1.0 * np.sin(s), 0.3 * np.sin(3 * s)] + 0.01 * rng.normal(size=(n, 3))
    rotvec = np.c_[0.2 * np.sin(2 * s), s, 0.1 * np.cos(s)]
    return TumTrajectory(t, p, Rotation.from_rotvec(rotvec).as_quat())


def transformed(traj, T_new_old, scale=1.0):
    """Same motion seen in another world frame (and with positions scaled by ``scale``)."""
    T = traj.T_world_body.copy()
    T[:, :3, 3] *= scale
    return TumTrajectory.from_poses(traj.timestamps_s, T_new_old @ T)


def noisy(traj, rng, sigma_m=0.02, sigma_rad=0.01, dt_s=0.003):
    T = traj.T_world_body.copy()
    T[:, :3, 3] += sigma_m * rng.normal(size=(len(traj), 3))
    T[:, :3, :3] = Rotation.from_rotvec(sigma_rad * rng.normal(size=(len(traj), 3))).as_matrix() @ T[:, :3, :3]
    return TumTrajectory.from_poses(traj.timestamps_s + rng.uniform(-dt_s, dt_s, len(traj)), T)


def random_T(rng):
    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=rng).as_matrix()
    T[:3, 3] = rng.normal(size=3)
    return T


def test_tum_write_then_read_round_trips(tmp_path):
    traj = smooth_trajectory(np.random.default_rng(0), n=20)
    write_tum(tmp_path / "t.txt", traj)
    back = read_tum(tmp_path / "t.txt")
    np.testing.assert_array_equal(back.timestamps_s, traj.timestamps_s)
    np.testing.assert_allclose(back.T_world_body, traj.T_world_body, atol=ROUND_TRIP_TOL)


def test_tum_reader_skips_comments_and_names_file_and_line_of_bad_input(tmp_path):
    path = tmp_path / "bad.txt"
    path.write_text("# t x y z qx qy qz qw\n\n1.0 0 0 0 0 0 0 1\n2.0 0 0 0 0 0 1\n")
    with pytest.raises(InputFileError) as exc_info:
        read_tum(path)
    assert str(path) in str(exc_info.value) and "line 4" in str(exc_info.value)
    path.write_text("1.0 0 0 0 0 0 0 0\n")
    with pytest.raises(InputFileError, match="zero quaternion"):
        read_tum(path)
    path.write_text("# only a comment\n")
    with pytest.raises(InputFileError, match="no poses"):
        read_tum(path)


def test_association_takes_the_nearest_stamp_within_max_diff_from_the_shorter_list():
    ref = np.array([0.0, 0.1, 0.2, 0.3, 0.4])
    est = np.array([0.004, 0.205, 0.35, 0.396])
    i_est, i_ref = associate_timestamps(est, ref, 0.01)
    assert i_est.tolist() == [0, 1, 3] and i_ref.tolist() == [0, 2, 4]
    assert associate_timestamps(est + 10.0, ref, 0.01)[0].size == 0


def test_alignment_recovers_a_rigid_world_change_exactly():
    rng = np.random.default_rng(1)
    ref = smooth_trajectory(rng)
    est = transformed(ref, random_T(rng))
    m = trajectory_metrics(ref.T_world_body, est.T_world_body, "se3")
    assert m.ate_rmse_m < EXACT_TOL and m.rpe_trans_m < EXACT_TOL and m.rpe_rot_deg < EXACT_TOL
    assert m.scale == 1.0 and m.n_poses == len(ref)


def test_sim3_alignment_recovers_an_unknown_scale():
    rng = np.random.default_rng(2)
    ref = smooth_trajectory(rng)
    est = transformed(ref, random_T(rng), scale=0.37)
    m = trajectory_metrics(ref.T_world_body, est.T_world_body, "sim3")
    assert m.scale == pytest.approx(1 / 0.37, rel=EXACT_TOL)
    assert m.ate_rmse_m < EXACT_TOL and m.rpe_trans_m_per_m < EXACT_TOL
    assert trajectory_metrics(ref.T_world_body, est.T_world_body, "se3").ate_rmse_m > 0.1


def test_path_pairs_end_after_each_metre_of_travel():
    x = np.array([0.0, 0.4, 0.8, 1.2, 1.6, 2.0, 2.4, 2.6])
    pairs = pairs_by_path(np.c_[x, np.zeros((8, 2))], 1.0)
    assert pairs.tolist() == [[0, 3], [3, 6]]


requires_evo = pytest.mark.skipif(importlib.util.find_spec("evo") is None,
                                  reason="evo (test extra) not installed")


@requires_evo
@pytest.mark.parametrize("align", ["se3", "sim3"])
def test_ate_and_rpe_agree_with_evo_on_the_same_files(tmp_path, align):
    from evo.core import metrics, sync
    from evo.tools import file_interface

    from mvrope.eval.trajectory_files import evaluate_tum_files

    rng = np.random.default_rng(3)
    ref = smooth_trajectory(rng, n=300)
    est = noisy(transformed(ref, random_T(rng), scale=0.8 if align == "sim3" else 1.0), rng)
    keep = np.sort(rng.choice(len(est), 250, replace=False))  # dropped frames on one side
    write_tum(tmp_path / "gt.txt", ref)
    write_tum(tmp_path / "est.txt", est.subset(keep))
    ours = evaluate_tum_files(tmp_path / "est.txt", tmp_path / "gt.txt", align)

    traj_ref = file_interface.read_tum_trajectory_file(str(tmp_path / "gt.txt"))
    traj_est = file_interface.read_tum_trajectory_file(str(tmp_path / "est.txt"))
    traj_ref, traj_est = sync.associate_trajectories(traj_ref, traj_est, max_diff=0.01)
    traj_est = copy.deepcopy(traj_est)
    traj_est.align(traj_ref, correct_scale=align == "sim3")

    def stat(metric):
        metric.process_data((traj_ref, traj_est))
        return metric.get_statistic(metrics.StatisticsType.rmse)

    PR, U = metrics.PoseRelation, metrics.Unit
    assert ours.n_poses == traj_ref.num_poses
    assert ours.ate_rmse_m == pytest.approx(stat(metrics.APE(PR.translation_part)), abs=EVO_TOL)
    assert ours.rpe_trans_m == pytest.approx(stat(metrics.RPE(PR.translation_part, 1, U.frames)), abs=EVO_TOL)
    assert ours.rpe_rot_deg == pytest.approx(stat(metrics.RPE(PR.rotation_angle_deg, 1, U.frames)), abs=EVO_TOL)
    assert ours.rpe_trans_m_per_m == pytest.approx(
        stat(metrics.RPE(PR.translation_part, 1.0, U.meters)), abs=EVO_TOL)
    assert ours.rpe_rot_deg_per_m == pytest.approx(
        stat(metrics.RPE(PR.rotation_angle_deg, 1.0, U.meters)), abs=EVO_TOL)
    assert ours.ate_rmse_m > 0.01  # the noise is really there


@requires_evo
def test_association_matches_evo_on_jittered_and_unsorted_stamps():
    from evo.core.sync import matching_time_indices

    rng = np.random.default_rng(4)
    long_ = np.sort(rng.uniform(0, 10, 400))
    short = long_[rng.choice(400, 150, replace=False)] + rng.uniform(-0.012, 0.012, 150)
    for longer in (long_, rng.permutation(long_)):
        i_short, i_long = associate_timestamps(longer, short, 0.01)[::-1]
        ref_short, ref_long = matching_time_indices(short, longer, 0.01)
        assert i_short.tolist() == ref_short and i_long.tolist() == ref_long


def test_rigid_pose_alignment_recovers_a_known_transform_even_from_one_pose():
    from scipy.spatial.transform import Rotation

    from mvrope.eval.trajectory_metrics import rigid_pose_alignment

    rng = np.random.default_rng(7)
    T_true = np.eye(4)
    T_true[:3, :3] = Rotation.from_rotvec([0.3, -1.2, 0.7]).as_matrix()
    T_true[:3, 3] = [1.0, -2.0, 0.5]
    T_est = np.tile(np.eye(4), (5, 1, 1))
    T_est[:, :3, :3] = Rotation.random(5, random_state=3).as_matrix()
    T_est[:, :3, 3] = rng.normal(size=(5, 3))
    T_ref = T_true @ T_est
    assert np.allclose(rigid_pose_alignment(T_est, T_ref), T_true, atol=1e-12)
    assert np.allclose(rigid_pose_alignment(T_est[:1], T_ref[:1]), T_true, atol=1e-12)  # positions alone cannot
    with pytest.raises(ValueError):
        rigid_pose_alignment(T_est[:0], T_ref[:0])
