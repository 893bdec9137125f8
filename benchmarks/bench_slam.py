"""Dense SLAM with each scale factor on generated sequences (issue 6).

Generates the small tabletop preset (320x240, --frames, orbit and hand-held) once per scale
factor (--scales: structure-like depth; a 12 cm stereo pair; monocular colour with a 200 Hz
EuRoC-noise IMU), then prints per sequence:
  * flow end-point error (all / confidence-weighted / confident pixels) of DIS against the exact
    flow from depth_gt and the ground-truth poses, for adjacent frames and for keyframe pairs
    measured around the prediction (what the SLAM does);
  * ATE RMSE after SE(3) alignment, scale error (Sim(3) scale), median object depth error;
  * with the IMU, the Cramer-Rao bound of the scale on the SLAM's keyframes (exact visual shape,
    and with white visual noise) and the IMU-only efficient estimate's error from the true poses;
  * with the depth factor, the same for the fast profile (SlamConfig.fast(): fewer flow edges)
    and without the global BA's loop edges (frame_graph.loop_edges);
  * throughput in keyframes/s and frames/s, next to the baseline: the same SLAM whose BA solves
    the full system without the Schur complement (--no-baseline to skip it);
  * Open3D on the same colour, sensor depth and intrinsics, when open3d is importable: its RGB-D
    odometry (hybrid term) frame to frame and to a keyframe, and its dense SLAM example (frame to
    TSDF model): ATE and scale error over all frames, ATE over the SLAM's keyframe frames, and
    frames/s (a benchmark-only extra, not a project dependency: bash scripts/setup.sh --bench).

    PYTHONPATH=. python benchmarks/bench_slam.py [--frames 300] [--trajectories orbit handheld circle]
        [--scales depth stereo imu] [--no-baseline]
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # the BA's blocks are small: threads only contend
import argparse
import platform
import tempfile
import time
import tomllib
from pathlib import Path

import numpy as np

from mvrope.eval.trajectory_metrics import trajectory_metrics
from mvrope.io.readers import read_sequence
from mvrope.io.flow_png import read_flow_png
from mvrope.io.sequence_folder import frame_stem
from mvrope.slam.flow import DisFlowEstimator, endpoint_errors, induced_flow
from mvrope.slam.frame_graph import FrameGraphConfig
from mvrope.slam.imu_preintegration import ImuNoise
from mvrope.slam.imu_scale_bound import bound_from_system, imu_scale_bound, linearised_scale_step, scale_system
from mvrope.slam.scale_depth import depth_prior
from mvrope.slam.slam import SlamConfig, run_slam
from sim.config import PRESET_DIR, scene_config_from_dict
from sim.generator import generate_sequence
from sim.optical_flow import FlowCamera, optical_flow
from sim.sensors import StructuredLightParams

CONFIDENT = 0.5


CIRCLE = {"trajectory": "orbit", "sweep_deg": 360.0, "ease_s": 0.5}
"""--trajectories circle: the preset's orbit swept a full turn, so its end sees its start (a loop)."""


def scene_config(frames: int, trajectory: str, seed: int, scale: str = "depth"):
    """The small preset at 320x240 with the sensors of one scale factor; trajectory orbit,
    handheld or circle (CIRCLE)."""
    d = tomllib.loads((PRESET_DIR / "small.toml").read_text())
    d["frames"], d["seed"] = frames, seed
    d["camera"].update(width=320, height=240, **(CIRCLE if trajectory == "circle" else {"trajectory": trajectory}))
    trajectory = d["camera"]["trajectory"]
    if trajectory != "orbit":
        for key in ("radius_m", "height_m", "sweep_deg"):
            d["camera"].pop(key)
    d["sensors"] = {"depth": {"depth": "structure"}, "stereo": {"depth": "ideal", "stereo": True},
                    "imu": {"depth": "ideal", "imu": "euroc"}}[scale]
    d.setdefault("render", {})["ground_truth"] = ["flow"]  # the flow report's adjacent-frame truth
    return scene_config_from_dict(d)


def make_sequence(out: Path, frames: int, trajectory: str, seed: int, scale: str = "depth"):
    generate_sequence(scene_config(frames, trajectory, seed, scale), out)
    return read_sequence(out)


def flow_report(seq, gap: int, predicted: bool, n_pairs: int = 5):
    est = DisFlowEstimator()
    K = seq.intrinsics.K
    rows = []
    for i in np.linspace(0, len(seq) - 1 - gap, n_pairs).astype(int):
        fi, fj = seq.frame(int(i)), seq.frame(int(i) + gap)
        init = (None, None)
        if predicted:  # prediction from the sensor depth and the true poses (the SLAM's is its estimate)
            q = [np.where(f.depth_m > 0, 1 / np.maximum(f.depth_m, 1e-6), 0.3) for f in (fi, fj)]
            Ti, Tj = np.linalg.inv(fi.T_world_cam), np.linalg.inv(fj.T_world_cam)
            init = (induced_flow(K, q[0], Ti, Tj), induced_flow(K, q[1], Tj, Ti))
        f, _, c, _ = est.full_resolution(fi.color_rgb, fj.color_rgb, *init)
        if gap == 1:  # the generator's ground truth, as written (mvrope generate --gt flow)
            true, valid = read_flow_png(Path(seq.name) / f"{frame_stem(int(i))}_flow_fwd.png")
        else:
            h, w = fi.depth_gt_m.shape
            exact = optical_flow(fi.depth_gt_m, fj.depth_gt_m, fi.T_world_cam, fj.T_world_cam, FlowCamera(K, w, h))
            true, valid = exact.flow_px, exact.valid
        e, w = endpoint_errors(f, true, valid), c[valid]
        rows.append((e.mean(), (e * w).sum() / w.sum(), e[w > CONFIDENT].mean(), np.mean(w > CONFIDENT)))
    m = np.mean(rows, axis=0)
    what = "around the prediction" if predicted else "plain DIS"
    print(f"  flow gap {gap:2d} ({what}): EPE all {m[0]:.3f} px, confidence-weighted {m[1]:.3f} px, "
          f"confident {m[2]:.3f} px on {100 * m[3]:.0f} % of pixels")


def keyframe_metrics(seq, result):
    """(keyframe frame indices, SE(3)-aligned, Sim(3)-aligned trajectory metrics) of a SLAM result
    against the sequence's ground truth."""
    idx = [k.frame_index for k in result.keyframes]
    est = np.stack([k.T_world_cam for k in result.keyframes])
    gt = seq.T_world_cam[idx]
    return idx, trajectory_metrics(gt, est, "se3"), trajectory_metrics(gt, est, "sim3")


def slam_report(seq, name: str, config: SlamConfig, scale: str = "depth"):
    t = time.perf_counter()
    result = run_slam(seq, config, scale=scale)
    wall = time.perf_counter() - t
    kfs = result.keyframes
    idx, se3, sim3 = keyframe_metrics(seq, result)
    errs, grid_errs = [], []
    grid = SlamConfig().grid_for(seq.intrinsics)
    for k in kfs:
        f = seq.frame(k.frame_index)
        ok = (f.mask != 255) & (f.depth_gt_m > 0) & (k.depth_m > 0)
        errs.append(np.abs(k.depth_m[ok] - f.depth_gt_m[ok]))
        true = depth_prior(f.depth_gt_m, grid)
        on_obj = (grid.blocks(f.mask) != 255).all(axis=2) & (true.info > 0)
        grid_errs.append(np.abs(1 / k.inv_depth_grid[on_obj] - 1 / true.inv_depth[on_obj]))
    errs, grid_errs = np.concatenate(errs), np.concatenate(grid_errs)
    tm = {key: round(v, 1) for key, v in result.timings_s.items()}
    print(f"  {name}: {len(kfs)} keyframes of {len(seq)} frames, ATE {1000 * se3.ate_rmse_m:.2f} mm (SE(3)), "
          f"scale error {100 * abs(sim3.scale - 1):.3f} %, object depth median {1000 * np.median(errs):.2f} mm "
          f"(full-res output), {1000 * np.median(grid_errs):.2f} mm (BA 1/8 map); "
          f"{len(kfs) / wall:.2f} keyframes/s, {len(seq) / wall:.1f} frames/s ({wall:.1f} s; {tm}); "
          f"tracking events {len(result.events)}, loop edges {len(result.loop_edges)}")
    return idx, wall


IMU_BOUND_VISUAL_SIGMA_M = 0.0015
"""Visual position noise (m, white, per keyframe) of the second bound: about the SLAM's ATE."""


def imu_bound_report(seq, kf_frames):
    """What the IMU can tell about the scale on these keyframes (mvrope.slam.imu_scale_bound):
    the Cramer-Rao bound with the visual shape exact and with white visual noise, and the error
    of the efficient IMU-only estimate from the true poses with this sequence's IMU readings."""
    idx = np.asarray(kf_frames)
    args = (seq.timestamps_s[idx], seq.T_world_cam[idx], seq.T_cam_imu, seq.imu, ImuNoise.from_meta(seq.meta))
    exact = scale_system(*args)
    noisy = imu_scale_bound(*args, visual_sigma_m=IMU_BOUND_VISUAL_SIGMA_M)
    print(f"  IMU scale Cramer-Rao bound on these keyframes: {100 * bound_from_system(exact).sigma_rel:.2f} % "
          f"(1 sigma, exact visual shape), {100 * noisy.sigma_rel:.2f} % (white visual noise "
          f"{1000 * IMU_BOUND_VISUAL_SIGMA_M:.1f} mm); IMU-only estimate from the true poses errs by "
          f"{100 * abs(linearised_scale_step(exact).scale_rel_error):.2f} %")


# Open3D's RGB-D odometry (Steinbruecker et al. 2011 photometric term + Park et al. 2017 hybrid
# depth term, open3d.pipelines.odometry), run as its users would: library-default options, the
# sensor's own range for depth_min/depth_max, identity initialisation between adjacent frames.
O3D_KEYFRAME_TRANS_M = 0.10  # keyframe variant: new keyframe after 10 cm ...
O3D_KEYFRAME_ROT_DEG = 10.0  # ... or 10 deg from the current one (assumed: a usual RGB-D choice)


def open3d_odometry(o3d, seq, keyframes: bool):
    """Open3D hybrid-term RGB-D odometry over all frames of ``seq``, on the colour and the sensor
    depth the SLAM sees (metres, float32, 0 = no reading) with the sequence's intrinsics.

    Frame to frame (keyframes=False): each frame against the previous one, identity init. Keyframe
    (keyframes=True): each frame against the last keyframe, initialised with the previous frame's
    pose relative to it; a new keyframe starts past O3D_KEYFRAME_TRANS_M / O3D_KEYFRAME_ROT_DEG or
    when tracking fails. compute_rgbd_odometry(source, target) returns T_target_source (maps
    source-camera points into the target camera). Returns T_world_cam (N, 4, 4), world = frame 0's
    camera, the wall time (s, frame reading included, as in the SLAM rows) and the failures (a
    failed frame keeps the previous frame's pose).
    """
    intr = seq.intrinsics
    pin = o3d.camera.PinholeCameraIntrinsic(intr.width, intr.height, intr.fx, intr.fy, intr.cx, intr.cy)
    sensor = StructuredLightParams()  # make_sequence's "structure" depth uses the defaults
    option = o3d.pipelines.odometry.OdometryOption(depth_min=sensor.min_range_m, depth_max=sensor.max_range_m)
    jacobian = o3d.pipelines.odometry.RGBDOdometryJacobianFromHybridTerm()

    def rgbd(frame):
        return o3d.geometry.RGBDImage.create_from_color_and_depth(
            o3d.geometry.Image(np.ascontiguousarray(frame.color_rgb)),
            o3d.geometry.Image(np.ascontiguousarray(frame.depth_m, dtype=np.float32)),
            depth_scale=1.0, depth_trunc=sensor.max_range_m, convert_rgb_to_intensity=True)

    t = time.perf_counter()
    T_world_cam = [np.eye(4)]
    ref, T_world_ref, T_ref_prev = rgbd(seq.frame(0)), np.eye(4), np.eye(4)
    failures = 0
    for i in range(1, len(seq)):
        cur = rgbd(seq.frame(i))
        ok, T_ref_cur, _ = o3d.pipelines.odometry.compute_rgbd_odometry(
            cur, ref, pin, T_ref_prev if keyframes else np.eye(4), jacobian, option)
        if not ok:
            failures += 1
            T_ref_cur = T_ref_prev
        T_world_cam.append(T_world_ref @ T_ref_cur)
        angle_deg = np.degrees(np.arccos(np.clip((np.trace(T_ref_cur[:3, :3]) - 1) / 2, -1, 1)))
        if (not keyframes or not ok or np.linalg.norm(T_ref_cur[:3, 3]) > O3D_KEYFRAME_TRANS_M
                or angle_deg > O3D_KEYFRAME_ROT_DEG):
            ref, T_world_ref, T_ref_prev = cur, T_world_cam[-1], np.eye(4)
        else:
            T_ref_prev = T_ref_cur
    return np.stack(T_world_cam), time.perf_counter() - t, failures


# Frame to model: Open3D's dense SLAM example (examples/python/t_reconstruction_system/
# dense_slam.py, default_config.yml), on the CPU; the sensor's range replaces its depth_min/max.
O3D_VOXEL_M = 3.0 / 512  # default_config.yml voxel_size
O3D_BLOCK_COUNT = 40000  # default_config.yml block_count
O3D_ODOMETRY_DISTANCE_THR_M = 0.07  # default_config.yml odometry_distance_thr
O3D_TRUNC_VOXEL_MULTIPLIER = 8.0  # default_config.yml trunc_voxel_multiplier


def open3d_frame_to_model(o3d, seq):
    """Open3D's t.pipelines.slam: each frame tracked (point-to-plane ICP, the example's default)
    against the TSDF model ray-cast at the previous pose, then fused. Returns T_world_cam (N, 4, 4),
    world = frame 0's camera, and the wall time (s, frame reading included)."""
    o3c = o3d.core
    device = o3c.Device("CPU:0")
    sensor = StructuredLightParams()
    K = o3c.Tensor(seq.intrinsics.K, o3c.Dtype.Float64)
    h, w = seq.intrinsics.height, seq.intrinsics.width
    t = time.perf_counter()
    T_world_cur = o3c.Tensor(np.eye(4))
    model = o3d.t.pipelines.slam.Model(O3D_VOXEL_M, 16, O3D_BLOCK_COUNT, T_world_cur, device)
    frame, raycast = o3d.t.pipelines.slam.Frame(h, w, K, device), o3d.t.pipelines.slam.Frame(h, w, K, device)
    T_world_cam = []
    for i in range(len(seq)):
        f = seq.frame(i)
        depth_m = np.ascontiguousarray(f.depth_m, dtype=np.float32)
        # float depth needs float colour in [0, 1] (VoxelBlockGrid.integrate takes float/float or uint16/uint8)
        rgb = f.color_rgb.astype(np.float32) / 255
        frame.set_data_from_image("depth", o3d.t.geometry.Image(o3c.Tensor(depth_m)))
        frame.set_data_from_image("color", o3d.t.geometry.Image(o3c.Tensor(rgb)))
        if i > 0:
            result = model.track_frame_to_model(frame, raycast, 1.0, sensor.max_range_m, O3D_ODOMETRY_DISTANCE_THR_M)
            T_world_cur = T_world_cur @ result.transformation
        T_world_cam.append(T_world_cur.cpu().numpy())
        model.update_frame_pose(i, T_world_cur)
        model.integrate(frame, 1.0, sensor.max_range_m, O3D_TRUNC_VOXEL_MULTIPLIER)
        model.synthesize_model_frame(raycast, 1.0, sensor.min_range_m, sensor.max_range_m,
                                     O3D_TRUNC_VOXEL_MULTIPLIER, False)
    return np.stack(T_world_cam), time.perf_counter() - t


def open3d_report(seq, slam_frames: list[int]):
    """Rows for Open3D's odometry: ATE (SE(3)) and scale error over all frames, and ATE over the
    SLAM's keyframe frames (``slam_frames``), the poses the SLAM rows are scored on."""
    try:
        import open3d as o3d
    except ImportError:
        print("  open3d: not installed (benchmark-only extra: bash scripts/setup.sh --bench); skipped")
        return
    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)  # its per-frame warnings
    runs = (("frame to frame, hybrid term", lambda: open3d_odometry(o3d, seq, False)),
            ("to keyframe, hybrid term", lambda: open3d_odometry(o3d, seq, True)),
            ("frame to TSDF model, point-to-plane ICP: its dense_slam example",
             lambda: (*open3d_frame_to_model(o3d, seq), None)))
    for name, run in runs:
        T_world_cam, wall, failures = run()
        se3 = trajectory_metrics(seq.T_world_cam, T_world_cam, "se3")
        sim3 = trajectory_metrics(seq.T_world_cam, T_world_cam, "sim3")
        on_kf = trajectory_metrics(seq.T_world_cam[slam_frames], T_world_cam[slam_frames], "se3")
        failed = "" if failures is None else f"; failed frames {failures}"
        print(f"  open3d {o3d.__version__} ({name}): ATE {1000 * se3.ate_rmse_m:.2f} mm (SE(3), all {len(seq)} "
              f"frames), {1000 * on_kf.ate_rmse_m:.2f} mm on the SLAM's {len(slam_frames)} keyframe frames, "
              f"scale error {100 * abs(sim3.scale - 1):.3f} %; {len(seq) / wall:.1f} frames/s ({wall:.1f} s){failed}")


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--frames", type=int, default=300)
    p.add_argument("--trajectories", nargs="+", default=["orbit", "handheld"], choices=["orbit", "handheld", "circle"],
                   help="circle: the orbit swept 360 deg (0.5 s ease), a loop")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--scales", nargs="+", default=["depth", "stereo", "imu"], help="scale factors to run")
    p.add_argument("--no-baseline", action="store_true", help="skip the SLAM without the Schur complement")
    args = p.parse_args()
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores; "
          f"320x240, BA grid 40x30, structure-like depth")
    with tempfile.TemporaryDirectory() as tmp:
        for traj in args.trajectories:
            if "depth" in args.scales:
                seq = make_sequence(Path(tmp) / traj, args.frames, traj, args.seed)
                print(f"{traj}, {args.frames} frames, structure depth:")
                flow_report(seq, 1, False)
                flow_report(seq, 6, False)
                flow_report(seq, 6, True)
                kf_frames, wall = slam_report(seq, "SLAM, depth factor (Schur complement)", SlamConfig())
                slam_report(seq, "SLAM, depth factor, fast profile (SlamConfig.fast())", SlamConfig.fast())
                slam_report(seq, "SLAM, depth factor, no loop edges (FrameGraphConfig(loop_thresh=None))",
                            SlamConfig(graph=FrameGraphConfig(loop_thresh=None)))
                if not args.no_baseline:
                    # the same work on both sides: 4 global steps each (the default stops at its pose
                    # tolerance, 4 steps here; the full solve damps the depths too, so its steps differ)
                    fixed = dict(final_iterations=4, final_pose_tol=0.0)
                    _, wall = slam_report(seq, "SLAM, depth factor, 4 global BA steps", SlamConfig(**fixed))
                    _, wall_full = slam_report(seq, "baseline (full sparse solve, no Schur, 4 global BA steps)",
                                               SlamConfig(use_schur=False, **fixed))
                    print(f"  speed-up of the Schur complement: {wall_full / wall:.2f}x end to end")
                open3d_report(seq, kf_frames)
            if "stereo" in args.scales:
                seq = make_sequence(Path(tmp) / f"{traj}-stereo", args.frames, traj, args.seed, "stereo")
                print(f"{traj}, {args.frames} frames, stereo (baseline 12 cm):")
                slam_report(seq, "SLAM, stereo factor", SlamConfig(), "stereo")
            if "imu" in args.scales:
                seq = make_sequence(Path(tmp) / f"{traj}-imu", args.frames, traj, args.seed, "imu")
                print(f"{traj}, {args.frames} frames, monocular colour + IMU (EuRoC ADIS16448 noise, 200 Hz):")
                kf_frames, _ = slam_report(seq, "SLAM, IMU factor", SlamConfig(), "imu")
                imu_bound_report(seq, kf_frames)


if __name__ == "__main__":
    main()
