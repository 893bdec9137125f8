"""The dense SLAM with the depth scale factor on a short generated sequence (small tabletop preset,
orbit, structure-like depth): trajectory, scale and depth against ground truth, tracking loss, and
`mvrope run --scale depth`."""

import dataclasses
import json
import tomllib

import numpy as np
import pytest

from mvrope.cli import main as mvrope_main
from mvrope.errors import ConfigError
from mvrope.eval.trajectory_metrics import trajectory_metrics
from mvrope.io.readers import read_sequence
from mvrope.io.tum import read_tum
from mvrope.pipeline import RunConfig, check_stages_available
from mvrope.slam.scale_depth import depth_prior
from mvrope.slam.slam import LOST_TEXTURE, ImuInitializationError, SlamConfig, run_slam
from mvrope.slam.imu_preintegration import ImuNoise
from mvrope.slam.imu_scale_bound import imu_scale_bound, imu_scale_criterion
from mvrope.types import ImuSamples
from sim.config import PRESET_DIR, scene_config_from_dict
from sim.generator import generate_sequence

ATE_M = 0.01
"""Issue 6: ATE RMSE after SE(3) alignment below 1 cm with structure depth (measured ~0.5 mm here,
~1 mm over the 300-frame orbit)."""
SCALE_REL = 0.01
"""Issue 6: scale error below 1 % (Sim(3) Umeyama scale of the estimate onto the truth)."""
DEPTH_M = 0.01
"""Issue 6: median absolute keyframe depth error on objects below 1 cm (measured 1 mm, the PNG's
millimetre step)."""
MIN_OBJECT_COVERAGE = 0.8
"""The output depth covers at least 80 % of the object pixels (the rest: sensor edges and shadows
the BA depth does not fill across a depth discontinuity)."""
FRAMES = 48
SWEEP_DEG = 120.0 * FRAMES / 300
"""The small preset's 120 deg orbit at the issue's 300-frame rate (0.4 deg per frame)."""


SENSORS = {"depth": {"depth": "structure"}, "stereo": {"depth": "ideal", "stereo": True},
           "imu": {"depth": "ideal", "imu": "euroc"}}
"""The sensors each scale factor reads: structure-like depth, a 12 cm stereo pair, an EuRoC IMU."""


def small_scene(frames=FRAMES, sweep=SWEEP_DEG, seed=0, trajectory="orbit", scale="depth", **camera):
    """The small preset at 320x240; sweep (deg) for the orbit, None keeps the preset's; the
    hand-held path keeps its own radius, height and sweep; ``camera``: more [camera] keys."""
    d = tomllib.loads((PRESET_DIR / "small.toml").read_text())
    d["frames"], d["seed"] = frames, seed
    d["camera"].update(width=320, height=240, trajectory=trajectory, **camera)
    if sweep is not None:
        d["camera"]["sweep_deg"] = sweep
    if trajectory != "orbit":
        for key in ("radius_m", "height_m", "sweep_deg"):
            d["camera"].pop(key)
    d["sensors"] = SENSORS[scale]
    return scene_config_from_dict(d)


def trajectory_errors(sequence, result):
    """(SE(3)-aligned, Sim(3)-aligned) trajectory metrics of a SLAM result's keyframes."""
    idx = [k.frame_index for k in result.keyframes]
    est = np.stack([k.T_world_cam for k in result.keyframes])
    return trajectory_metrics(sequence.T_world_cam[idx], est, "se3"), trajectory_metrics(sequence.T_world_cam[idx], est, "sim3")


@pytest.fixture(scope="module")
def sequence_path(tmp_path_factory):
    out = tmp_path_factory.mktemp("slamseq") / "seq"
    generate_sequence(small_scene(), out)
    return out


@pytest.fixture(scope="module")
def sequence(sequence_path):
    return read_sequence(sequence_path)


@pytest.fixture(scope="module")
def result(sequence):
    return run_slam(sequence)


def test_slam_with_depth_factor_meets_the_issue_targets_for_trajectory_scale_and_object_depth(sequence, result):
    kfs = result.keyframes
    assert result.scale_sigma_rel is None  # the IMU's scale bound: only with the IMU
    idx = [k.frame_index for k in kfs]
    est = np.stack([k.T_world_cam for k in kfs])
    gt = sequence.T_world_cam[idx]
    se3 = trajectory_metrics(gt, est, "se3")
    sim3 = trajectory_metrics(gt, est, "sim3")
    depth_err, coverage, grid_err = [], [], []
    grid = SlamConfig().grid_for(sequence.intrinsics)
    for k in kfs:
        f = sequence.frame(k.frame_index)
        obj = (f.mask != 255) & (f.depth_gt_m > 0)
        ok = obj & (k.depth_m > 0)
        depth_err.append(np.abs(k.depth_m[ok] - f.depth_gt_m[ok]))
        coverage.append(ok.sum() / obj.sum())
        # the BA's own 1/8 map on cells wholly on objects, against the true depth pooled the same way
        true = depth_prior(f.depth_gt_m, grid)
        on_obj = (grid.blocks(f.mask) != 255).all(axis=2) & (true.info > 0)
        grid_err.append(np.abs(1 / k.inv_depth_grid[on_obj] - 1 / true.inv_depth[on_obj]))
    depth_err, grid_err = np.concatenate(depth_err), np.concatenate(grid_err)
    print(f"{len(kfs)} keyframes of {len(sequence)} frames: ATE {1000 * se3.ate_rmse_m:.2f} mm (SE(3)), "
          f"scale error {100 * abs(sim3.scale - 1):.3f} %, object depth median error {1000 * np.median(depth_err):.2f} mm, "
          f"coverage {np.mean(coverage):.2f}; BA grid depth on objects: median {1000 * np.median(grid_err):.2f} mm, "
          f"90th percentile {1000 * np.percentile(grid_err, 90):.2f} mm; timings {result.timings_s}")
    assert len(kfs) >= 4 and idx[0] == 0 and not result.events
    assert np.allclose(kfs[0].T_world_cam, np.eye(4))  # world = the first keyframe's camera
    assert se3.ate_rmse_m < ATE_M
    assert abs(sim3.scale - 1) < SCALE_REL
    assert np.median(depth_err) < DEPTH_M
    assert np.median(grid_err) < DEPTH_M
    assert min(coverage) > MIN_OBJECT_COVERAGE


def test_the_fast_profile_also_meets_the_issue_targets_for_trajectory_and_scale(sequence):
    from mvrope.slam.slam import SlamConfig

    result = run_slam(sequence, SlamConfig.fast())
    idx = [k.frame_index for k in result.keyframes]
    se3, sim3 = trajectory_errors(sequence, result)
    print(f"fast profile: {len(idx)} keyframes, ATE {1000 * se3.ate_rmse_m:.2f} mm, "
          f"scale error {100 * abs(sim3.scale - 1):.3f} %")
    assert se3.ate_rmse_m < ATE_M and abs(sim3.scale - 1) < SCALE_REL


LOOP_ATE_M = 0.003
"""A full circle (the small preset's orbit swept 360 deg in 300 frames, 0.5 s ease) with the depth
factor: the global BA's loop edges join the last keyframes to the first. Measured 2.1 mm ATE with
them and 6.0 mm without (the window's drift over the circle), so this bound fails without them."""


def test_global_ba_closes_a_full_circle_with_loop_edges(tmp_path):
    generate_sequence(small_scene(frames=300, sweep=360.0, ease_s=0.5), tmp_path / "seq")
    seq = read_sequence(tmp_path / "seq")
    result = run_slam(seq)
    se3, _ = trajectory_errors(seq, result)
    closing = [(a, b) for a, b in result.loop_edges if a - b > 250]  # ~300 deg apart: across the start
    print(f"full circle: {len(result.keyframes)} keyframes, {len(result.loop_edges)} loop edges ({len(closing)} across the "
          f"start), ATE {1000 * se3.ate_rmse_m:.2f} mm")
    assert closing and not result.events
    assert se3.ate_rmse_m < LOOP_ATE_M


def test_keyframe_relative_covariances_are_symmetric_positive_definite_except_the_first(result):
    covs = [k.covariance_rel for k in result.keyframes]
    assert covs[0] is None
    for c in covs[1:]:
        assert np.allclose(c, c.T) and np.all(np.linalg.eigvalsh(c) > 0)


NEES_RANGE = (6 / 3, 6 * 3)
"""A consistent 6-dof covariance has mean NEES 6; the calibrated inflation (COVARIANCE_INFLATION,
from 120-frame sequences) must keep this shorter, slower one within a factor 3 of it. Without
the inflation it is ~15x over-confident."""


def test_keyframe_covariances_are_consistent_with_the_true_relative_pose_errors(sequence, result):
    import gtsam

    nees = []
    for a, b in zip(result.keyframes, result.keyframes[1:]):
        est = np.linalg.inv(a.T_world_cam) @ b.T_world_cam
        gt = np.linalg.inv(sequence.T_world_cam[a.frame_index]) @ sequence.T_world_cam[b.frame_index]
        e = gtsam.Pose3.Logmap(gtsam.Pose3(np.linalg.inv(gt) @ est))  # [rot, trans], as covariance_rel
        nees.append(e @ np.linalg.solve(b.covariance_rel, e))
    print(f"relative pose NEES: mean {np.mean(nees):.1f} over {len(nees)} keyframe pairs")
    assert NEES_RANGE[0] < np.mean(nees) < NEES_RANGE[1]


def test_frames_fed_one_at_a_time_give_keyframes_as_they_come_and_the_global_ba_keeps_them(sequence):
    from mvrope.slam.slam import DenseSlam

    slam = DenseSlam(sequence.intrinsics)
    counts = []
    for i in range(24):
        f = sequence.frame(i)
        assert slam.add_frame(f.index, f.timestamp_s, f.color_rgb, f.depth_m) is None
        counts.append(len(slam.current_poses()))
    assert counts[0] == 1 and counts[-1] >= 3 and all(b - a in (0, 1) for a, b in zip(counts, counts[1:]))
    local = dict(slam.current_poses())
    final = slam.finish()
    for k in final.keyframes:  # the global BA refines the local estimates by well under a millimetre
        assert np.linalg.norm(k.T_world_cam[:3, 3] - local[k.frame_index][:3, 3]) < ATE_M / 10
        gt = np.linalg.inv(sequence.T_world_cam[0]) @ sequence.T_world_cam[k.frame_index]
        assert np.linalg.norm(k.T_world_cam[:3, 3] - gt[:3, 3]) < ATE_M  # world = first keyframe


class _Tampered:
    """A sequence whose frames ``blank`` are a uniform grey image and ``jump`` are upside down."""

    def __init__(self, sequence, blank, jump):
        self.sequence, self.blank, self.jump = sequence, blank, jump

    def load(self, index, parts=None):
        f = self.sequence.frame(index, parts)
        if index in self.blank:
            return dataclasses.replace(f, color_rgb=np.full_like(f.color_rgb, 128))
        if index in self.jump:
            return dataclasses.replace(f, color_rgb=np.ascontiguousarray(f.color_rgb[::-1, ::-1]),
                                       depth_m=np.ascontiguousarray(f.depth_m[::-1, ::-1]))
        return f


def test_textureless_and_jumped_frames_are_reported_and_left_out_of_the_trajectory(sequence):
    blank, jump = {20, 21}, {33}
    tampered = dataclasses.replace(sequence, load_frame=_Tampered(sequence, blank, jump).load)
    result = run_slam(tampered)
    reasons = {e.frame_index: e.reason for e in result.events}
    print("tracking events:", result.events)
    assert {i: reasons.get(i) for i in blank} == {i: LOST_TEXTURE for i in blank}
    assert reasons.get(33) is not None and set(reasons) == blank | jump
    idx = [k.frame_index for k in result.keyframes]
    assert not (set(idx) & (blank | jump))
    se3 = trajectory_metrics(sequence.T_world_cam[idx], np.stack([k.T_world_cam for k in result.keyframes]), "se3")
    assert se3.ate_rmse_m < ATE_M


def test_every_scale_factor_is_available_with_and_without_the_nocs_oracle():
    for scale in ("depth", "stereo", "imu"):
        check_stages_available(RunConfig(oracle_nocs=True, scale=scale))
        check_stages_available(RunConfig(scale=scale))
    with pytest.raises(ConfigError, match="slam_profile must be one of accurate, fast, reference, got 'quick'"):
        RunConfig(slam_profile="quick")


def test_mvrope_run_with_depth_scale_writes_the_slam_keyframe_trajectory(sequence_path, sequence, result, tmp_path):
    out = tmp_path / "out"
    assert mvrope_main(["run", str(sequence_path), "--out", str(out), "--scale", "depth", "--oracle", "nocs",
                        "--no-progress"]) == 0
    traj = read_tum(out / "trajectory.txt")
    assert len(traj.T_world_body) >= 4
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["trajectory"]["align"] == "se3" and metrics["trajectory"]["ate_rmse_m"] < ATE_M
    assert metrics["config"]["scale"] == "depth" and not metrics["config"]["oracle_poses"]
    assert metrics["config"]["slam_profile"] == "accurate"
    assert metrics["objects_summary"]["n_matched"] >= 1
    # the output depth's object error, as metrics.json reports it, against the same SLAM's keyframes
    # scored here (the run is deterministic: the same numbers by two paths)
    errors = np.concatenate([np.abs(k.depth_m - f.depth_gt_m)[(f.mask != 255) & (f.depth_gt_m > 0) & (k.depth_m > 0)]
                             for k in result.keyframes for f in [sequence.frame(k.frame_index)]])
    reported = metrics["slam"]["object_depth_error"]
    assert reported["median_m"] == pytest.approx(np.median(errors), abs=1e-9)
    assert reported["p90_m"] == pytest.approx(np.percentile(errors, 90), abs=1e-9) and reported["p90_m"] > 0
    assert abs(metrics["trajectory"]["scale_error_rel"]) < MAP_SCALE_REL  # issue 6's 1 % metric scale


STEREO_ATE_M = 0.02
"""Issue 6: ATE RMSE after SE(3) alignment below 2 cm with stereo (measured ~1 mm here, ~2.5 mm
over the 300-frame orbit)."""
MAP_SCALE_REL = 0.01
"""The stereo map's metric scale: median ratio of BA depth to true depth within 1 % (measured
~0.2 %). On a 48-frame arc the trajectory's Sim(3) scale is dominated by millimetre pose noise
over ~10 cm of travel (measured 1.5 %), so the issue's 1 % trajectory-scale target is checked
on the 300-frame sequence (heavy test below; measured 0.6 %)."""


def map_scale_ratio(sequence, result):
    grid = SlamConfig().grid_for(sequence.intrinsics)
    ratios = []
    for k in result.keyframes:
        true = depth_prior(sequence.frame(k.frame_index).depth_gt_m, grid)
        ok = true.info > 0
        ratios.append(true.inv_depth[ok] / k.inv_depth_grid[ok])  # estimated depth / true depth
    return float(np.median(np.concatenate(ratios)))


@pytest.fixture(scope="module")
def stereo_sequence(tmp_path_factory):
    out = tmp_path_factory.mktemp("slamstereo") / "seq"
    generate_sequence(small_scene(scale="stereo"), out)
    return read_sequence(out)


def object_depth_error(sequence, result, scale: float = 1.0):
    """(median absolute error (m), mean coverage) of the keyframes' output depth on object pixels,
    the depth multiplied by ``scale`` first (the Sim(3) scale onto the truth, to divide a
    trajectory's scale error out)."""
    errors, coverage = [], []
    for k in result.keyframes:
        f = sequence.frame(k.frame_index)
        obj = (f.mask != 255) & (f.depth_gt_m > 0)
        ok = obj & (k.depth_m > 0)
        errors.append(np.abs(scale * k.depth_m[ok] - f.depth_gt_m[ok]))
        coverage.append(ok.sum() / obj.sum())
    return float(np.median(np.concatenate(errors))), float(np.mean(coverage))


STEREO_MIN_OBJECT_COVERAGE = 0.5
"""Stereo depth leaves unmatched object pixels invalid (specular spots, unpinned faces): 0.72-0.77
of them get depth on the 300-frame sequences."""


def metric_errors(name, sequence, result):
    """(SE(3) metrics, Sim(3) metrics, map scale ratio) of a SLAM result, printed."""
    idx = [k.frame_index for k in result.keyframes]
    se3, sim3 = trajectory_errors(sequence, result)
    ratio = map_scale_ratio(sequence, result)
    print(f"{name}: {len(idx)} keyframes, ATE {1000 * se3.ate_rmse_m:.2f} mm, map scale error "
          f"{100 * abs(ratio - 1):.3f} %, trajectory Sim(3) scale error {100 * abs(sim3.scale - 1):.3f} %; "
          f"timings {result.timings_s}")
    return se3, sim3, ratio


def test_slam_with_stereo_factor_is_metric_from_the_fixed_baseline_alone(stereo_sequence):
    result = run_slam(stereo_sequence, scale="stereo")
    kfs = result.keyframes
    se3, sim3, ratio = metric_errors("stereo", stereo_sequence, result)
    depth_err, coverage = object_depth_error(stereo_sequence, result)
    print(f"stereo object depth: median error {1000 * depth_err:.2f} mm, coverage {coverage:.2f}")
    assert len(kfs) >= 4 and not result.events
    assert se3.ate_rmse_m < STEREO_ATE_M
    assert abs(ratio - 1) < MAP_SCALE_REL
    assert depth_err < DEPTH_M and coverage > STEREO_MIN_OBJECT_COVERAGE


def heavy_scene(trajectory: str, scale: str):
    """300 frames of the small preset; ``circle``: its orbit swept 360 deg with a 0.5 s ease."""
    if trajectory == "circle":
        return small_scene(frames=300, sweep=360.0, scale=scale, ease_s=0.5)
    return small_scene(frames=300, sweep=None, trajectory=trajectory, scale=scale)


@pytest.mark.heavy
@pytest.mark.parametrize("trajectory, scale", [
    ("orbit", "depth"), ("handheld", "depth"), ("orbit", "stereo"), ("handheld", "stereo"),
    ("orbit", "imu"), ("handheld", "imu"), ("circle", "imu")])
def test_slam_meets_the_issue_targets_on_300_frame_sequences(tmp_path, trajectory, scale):
    """Depth and stereo: ATE, 1 % scale and 1 cm object depth (issue 6). The IMU: its ATE, and
    the scale criterion of issue 13 on every trajectory (within 3 Cramer-Rao bounds, and below 1 %
    where the bound is under 0.33 %; the preset's constant-speed orbit has a bound of 1.44 %, so
    1 % is out of reach there and the run warns); its object depth is checked once the
    trajectory's scale is divided out (the scale has its own criterion)."""
    generate_sequence(heavy_scene(trajectory, scale), tmp_path / "seq")
    seq = read_sequence(tmp_path / "seq")
    result = run_slam(seq, scale=scale)
    idx = [k.frame_index for k in result.keyframes]
    se3, sim3 = trajectory_errors(seq, result)
    depth_scale = sim3.scale if scale == "imu" else 1.0
    depth_err, coverage = object_depth_error(seq, result, depth_scale)
    print(f"{scale}, {trajectory}: {len(idx)} keyframes, ATE {1000 * se3.ate_rmse_m:.2f} mm, "
          f"scale error {100 * (sim3.scale - 1):+.3f} %, object depth {1000 * depth_err:.2f} mm "
          f"(coverage {coverage:.2f}), events {len(result.events)}, loop edges {len(result.loop_edges)}"
          + (f", scale bound {100 * result.scale_sigma_rel:.2f} %" if scale == "imu" else ""))
    assert se3.ate_rmse_m < {"depth": ATE_M, "stereo": STEREO_ATE_M, "imu": IMU_ATE_M}[scale]
    if scale == "imu":
        holds, statement = imu_scale_criterion(sim3.scale - 1, result.scale_sigma_rel)
        print("imu scale criterion:", statement)
        assert holds, statement
    else:
        assert abs(sim3.scale - 1) < SCALE_REL
    assert depth_err < DEPTH_M


IMU_ATE_M = 0.03
"""Issue 6: ATE RMSE after SE(3) alignment below 3 cm with the IMU."""
IMU_FRAMES = 90
"""3 s: the monocular start needs 1.5 s of motion before the visual-inertial alignment."""
SCALE_BOUND_AGREEMENT = 0.1
"""The scale bound the SLAM reports (on its estimated trajectory) and the one on the true
trajectory agree within 10 %: the estimate is millimetres off over decimetres of motion (measured
0.95 % against 0.94 % here, 1.45 % against 1.44 % on the 300-frame orbit)."""
IMU_SHORT_SCALE_REL = 0.05
"""On this 3 s arc the IMU sees the scale only through the ease-in and ease-out accelerations
(~0.1 m/s^2 for 1 s each; a constant-speed orbit's centripetal acceleration is constant in the
body frame, like an accelerometer bias): map and trajectory scale measured 2.9 / 2.2 % off against a
bound of 0.94 %. The issue's 1 % target is for the 300-frame sequences (the heavy tests)."""


@pytest.fixture(scope="module")
def imu_sequence_path(tmp_path_factory):
    out = tmp_path_factory.mktemp("slamimu") / "seq"
    generate_sequence(small_scene(frames=IMU_FRAMES, sweep=120.0 * IMU_FRAMES / 300, scale="imu"), out)
    return out


@pytest.fixture(scope="module")
def imu_sequence(imu_sequence_path):
    return read_sequence(imu_sequence_path)


def test_slam_with_imu_factor_is_metric_from_monocular_colour_and_the_imu(imu_sequence):
    result = run_slam(imu_sequence, scale="imu")
    kfs = result.keyframes
    idx = [k.frame_index for k in kfs]
    true_bound = imu_scale_bound(imu_sequence.timestamps_s[idx], imu_sequence.T_world_cam[idx], imu_sequence.T_cam_imu,
                                 imu_sequence.imu, ImuNoise.from_meta(imu_sequence.meta)).sigma_rel
    print(f"imu scale bound: {100 * result.scale_sigma_rel:.2f} % on the estimate, {100 * true_bound:.2f} % on the truth")
    assert abs(result.scale_sigma_rel / true_bound - 1) < SCALE_BOUND_AGREEMENT
    se3, sim3, ratio = metric_errors("imu", imu_sequence, result)
    depth_err, coverage = object_depth_error(imu_sequence, result)
    # not checked against the 1 cm target here: the 3 % scale error of this short arc alone moves
    # objects 0.7 m away by 2 cm (the 300-frame heavy test checks it)
    print(f"imu object depth (two-view keyframe stereo): median error {1000 * depth_err:.2f} mm, "
          f"coverage {coverage:.2f}")
    assert coverage > STEREO_MIN_OBJECT_COVERAGE
    assert len(kfs) >= 10 and not result.events
    assert np.allclose(kfs[0].T_world_cam, np.eye(4))
    assert se3.ate_rmse_m < IMU_ATE_M
    assert abs(ratio - 1) < IMU_SHORT_SCALE_REL
    assert abs(sim3.scale - 1) < IMU_SHORT_SCALE_REL


CLOCK_OFFSET_S = 0.015
"""The phone preset's camera-IMU clock offset."""
CLOCK_OFFSET_TOL_S = 0.003
"""The SLAM's estimate of it from its visual keyframe rotations at the alignment: 10 keyframes
over ~1.5 s of this short 320x240 arc, the ease-in among them, give 13.7 +- 2.6 ms; the bound
is the estimator's own gate on its standard error (imu_time_offset.MAX_OFFSET_SIGMA_S)."""


def test_the_imu_slam_measures_a_camera_clock_offset_and_reads_the_imu_on_the_cameras_clock(imu_sequence):
    """The same recording with its IMU stamped 15 ms early (a camera clock 15 ms ahead): the SLAM
    finds the offset at the alignment and applies it; the trajectory stays within the IMU's ATE
    bar, and on the recording without an offset nothing significant is found."""
    from mvrope.slam.slam import ImuSlamConfig

    config = SlamConfig(imu=ImuSlamConfig(estimate_time_offset=True))
    imu = imu_sequence.imu
    late = dataclasses.replace(imu_sequence, imu=ImuSamples(imu.timestamps_s - CLOCK_OFFSET_S, imu.gyro_rad_s,
                                                            imu.accel_m_s2))
    frames = range(len(late) - 3)  # the last frames' IMU readings were shifted away with the clock
    result = run_slam(late, config, frames=frames, scale="imu")
    est = result.imu_time_offset
    print(f"camera clock offset {1000 * est.offset_s:.2f} ms +- {1000 * est.sigma_s:.2f}")
    assert est.significant and abs(est.offset_s - CLOCK_OFFSET_S) < CLOCK_OFFSET_TOL_S
    se3, _ = trajectory_errors(late, result)
    assert se3.ate_rmse_m < IMU_ATE_M
    plain = run_slam(imu_sequence, config, frames=frames, scale="imu").imu_time_offset
    assert abs(plain.offset_s) < CLOCK_OFFSET_TOL_S and not plain.significant


def test_imu_that_contradicts_the_images_is_a_one_line_error_not_a_wrong_scale(imu_sequence):
    imu = imu_sequence.imu
    at_rest = ImuSamples(imu.timestamps_s, np.zeros_like(imu.gyro_rad_s),
                         np.tile(imu.accel_m_s2[:1], (len(imu.timestamps_s), 1)))  # the first reading, held
    with pytest.raises(ImuInitializationError, match="never aligned") as info:
        run_slam(dataclasses.replace(imu_sequence, imu=at_rest), scale="imu")
    assert "\n" not in str(info.value)


def test_mvrope_run_with_imu_scale_writes_a_metric_trajectory(imu_sequence_path, tmp_path):
    out = tmp_path / "out"
    assert mvrope_main(["run", str(imu_sequence_path), "--out", str(out), "--scale", "imu", "--oracle", "nocs",
                        "--no-progress"]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["config"]["scale"] == "imu" and metrics["trajectory"]["ate_rmse_m"] < IMU_ATE_M


STILL_S = 1.0
"""Still start prepended to the IMU sequence (EuRoC's recordings begin at rest for seconds)."""
STILL_GYRO_BIAS = np.array([0.04, -0.03, 0.05])
"""rad/s added to every gyroscope reading: EuRoC-sized, five times the 0.01 rad/s prior."""


def with_still_start(sequence, rng, gyro_bias=STILL_GYRO_BIAS):
    """The sequence behind STILL_S of rest (the first frame repeated, IMU readings at rest with
    the simulator's noise) and with ``gyro_bias`` (rad/s) on the gyroscope throughout."""
    fps = 1.0 / float(np.median(np.diff(sequence.timestamps_s)))
    n_still = int(round(STILL_S * fps))
    times = np.concatenate([np.arange(n_still) / fps, sequence.timestamps_s + STILL_S])
    poses = np.concatenate([np.repeat(sequence.T_world_cam[:1], n_still, 0), sequence.T_world_cam])

    def load(index, parts=None):
        f = sequence.frame(max(index - n_still, 0), parts)
        return dataclasses.replace(f, index=index, timestamp_s=float(times[index]))

    imu, noise = sequence.imu, ImuNoise.from_meta(sequence.meta)
    dt = float(np.median(np.diff(imu.timestamps_s)))
    t_still = np.arange(0.0, STILL_S, dt)
    white = lambda density: density / np.sqrt(dt) * rng.standard_normal((len(t_still), 3))
    at_rest = sequence.meta["imu_gt"].accel_m_s2[0]  # the trajectory starts at rest
    moved = imu.timestamps_s + STILL_S
    later = moved > t_still[-1]
    biased = ImuSamples(np.concatenate([t_still, moved[later]]),
                        np.concatenate([white(noise.gyro_noise_density), imu.gyro_rad_s[later]]) + gyro_bias,
                        np.concatenate([at_rest + white(noise.accel_noise_density), imu.accel_m_s2[later]]))
    return dataclasses.replace(sequence, timestamps_s=times, T_world_cam=poses, load_frame=load, imu=biased)


STILL_BIAS_INVARIANCE_REL = 0.002
"""With the bias taken from the still start, the run with a gyroscope five times off the prior
and the run with an unbiased one see the same bias-corrected readings up to the two estimates'
errors (~2e-4 rad/s): their map scales agree within 0.2 % (measured: to 0.001 %). Without the
still start the biased run does not align at all; with the estimate but the bias prior left at
zero its scale came out 45 % off."""


def _slam_with_imu(seq):
    from mvrope.slam.slam import DenseSlam

    slam = DenseSlam(seq.intrinsics, imu=seq.imu, T_cam_imu=seq.T_cam_imu, imu_noise=ImuNoise.from_meta(seq.meta))
    for i in range(len(seq)):
        f = seq.frame(i, set())
        slam.add_frame(f.index, f.timestamp_s, f.color_rgb)
    return slam, slam.finish()


def test_a_still_start_gives_the_gyroscope_bias_that_keeps_the_monocular_start_metric(imu_sequence):
    seq = with_still_start(imu_sequence, np.random.default_rng(0))
    slam, result = _slam_with_imu(seq)
    still = slam.static_gyro_bias
    print(f"still start {still.t0_s:.2f}-{still.t1_s:.2f} s: bias error "
          f"{np.round(still.gyro_bias_rad_s - STILL_GYRO_BIAS, 5)} rad/s (sigma {still.sigma_rad_s:.1e})")
    assert np.all(np.abs(still.gyro_bias_rad_s - STILL_GYRO_BIAS) < 3 * still.sigma_rad_s)
    assert still.t1_s >= STILL_S - 1e-9  # the motion's first frames are cut by the gyroscope, not more
    se3, _, ratio = metric_errors("imu after a still start, biased gyroscope", seq, result)
    _, unbiased = _slam_with_imu(with_still_start(imu_sequence, np.random.default_rng(0), np.zeros(3)))
    _, _, ratio_unbiased = metric_errors("imu after a still start, unbiased", seq, unbiased)
    assert se3.ate_rmse_m < IMU_ATE_M
    assert abs(ratio - ratio_unbiased) < STILL_BIAS_INVARIANCE_REL


DEMO_TRACKED_FRAMES = 36
"""The demo's recording (small preset at 640x480, 1 deg per frame, every sensor) for 36 frames:
with stereo scale and the last keyframe's pose as the motion-only BA's start, the SLAM lost
frame 13 here (and frames 31-59 of the demo's 60), because the BA settled centimetres off and the
new edges' flow, measured around that prediction, failed; the constant-velocity start
(mvrope.slam.motion_model) tracks every frame."""


def test_the_demo_recording_is_tracked_through_every_frame_with_stereo_scale(tmp_path):
    from mvrope.demo import demo_scene

    generate_sequence(demo_scene(DEMO_TRACKED_FRAMES), tmp_path / "seq")
    sequence = read_sequence(tmp_path / "seq")
    result = run_slam(sequence, scale="stereo")
    se3, _, ratio = metric_errors("demo stereo", sequence, result)
    assert [e.frame_index for e in result.events] == []
    assert se3.ate_rmse_m < STEREO_ATE_M and abs(ratio - 1) < MAP_SCALE_REL
