"""Cramer-Rao bound on the IMU's metric scale for the generated orbit and hand-held sequences.

The same scenes as benchmarks/bench_slam.py --scales imu (small preset, 300 frames at 30 fps,
EuRoC ADIS16448 noise at 200 Hz, EuRoC cam0 extrinsic), trajectory and IMU only (no images):
  * the bound (std of s / s_true) for keyframes every ~8.5 frames (the SLAM keeps ~35 of 300)
    and for every frame, with the visual shape exact (0 mm) and with 1.5 mm of independent
    position noise per keyframe; the bias prior as the dense BA states it (turn-on bias plus the
    random walk over the keyframes' span) and, for comparison, the simulator's truth (a zero
    turn-on bias: the first keyframe's bias is known);
  * a Monte Carlo check: the linearised least-squares estimate from the truth over 100 IMU noise
    draws (sensor seeds 0..99, the generator's own random streams: seeds 0 and 1 are the
    sequences bench_slam.py measures), its RMS scale error next to the bound;
  * orbit variants made with TrajectoryConfig keys (ease_s, sweep_deg, ...) and their bounds.

    PYTHONPATH=. python benchmarks/bench_imu_scale_bound.py [--draws 100]
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np
import scipy.stats

from mvrope.slam.imu_preintegration import ImuNoise
from mvrope.slam.imu_scale_bound import imu_scale_bound, linearised_scale_step, scale_system
from bench_slam import scene_config
from sim.generator import camera_trajectory
from sim.sensors import SensorRig
from sim.sensors.imu_model import imu_kinematics
from sim.trajectory import SampledOnce, frame_times, make_trajectory

FRAMES = 300
KEYFRAMES = 36
"""~8.5 frames apart, as the dense SLAM picks them on these sequences (~35 of 300)."""
VISUAL_SIGMAS_M = (0.0, 1.5e-3)
ORBIT_VARIANTS = (
    ("as generated (ease 1 s, sweep 120 deg)", {}),
    ("no ease: constant speed", {"ease": False}),
    ("ease_s 2", {"ease_s": 2.0}),
    ("ease_s 0.5", {"ease_s": 0.5}),
    ("sweep_deg 240", {"sweep_deg": 240.0}),
    ("sweep_deg 360", {"sweep_deg": 360.0}),
    ("sweep_deg 240, ease_s 0.5", {"sweep_deg": 240.0, "ease_s": 0.5}),
    ("sweep_deg 360, ease_s 0.5", {"sweep_deg": 360.0, "ease_s": 0.5}),
    ("handheld jitter on the orbit (kind handheld, radius 0.65)", {"kind": "handheld"}),
)


@dataclasses.dataclass(frozen=True)
class Setup:
    trajectory: object
    rig: SensorRig
    noise: ImuNoise
    times_s: np.ndarray


def make_setup(kind: str, seed: int) -> Setup:
    """The scene config of bench_slam.py's IMU sequences (without rendering anything)."""
    config = scene_config(FRAMES, kind, seed, "imu")
    rig = SensorRig.from_config(config.sensors, config.camera.fps)
    # The noise model the SLAM reads back from sequence.json (ImuNoise.from_meta).
    noise = ImuNoise.from_meta({"sensors": {"imu": {"params": dataclasses.asdict(rig.imu)}}})
    return Setup(camera_trajectory(config, seed), rig, noise, frame_times(config.frames, config.camera.fps))


def keyframe_indices(n_frames: int, n_keyframes: int | None) -> np.ndarray:
    if n_keyframes is None:
        return np.arange(n_frames)
    return np.unique(np.round(np.linspace(0, n_frames - 1, n_keyframes)).astype(int))


def truth_at(setup: Setup, trajectory, idx):
    times = setup.times_s[idx]
    _, v, _, _ = imu_kinematics(trajectory, setup.rig.T_cam_imu, times)
    truth = setup.rig.simulate_imu(trajectory, float(setup.times_s[-1]), 0).truth
    return times, trajectory.T_world_cam(times), v, truth


def bound(setup: Setup, idx, visual_sigma_m=0.0, prior=None, trajectory=None):
    trajectory = setup.trajectory if trajectory is None else trajectory
    times, T_world_cam, v, truth = truth_at(setup, trajectory, idx)
    return imu_scale_bound(times, T_world_cam, setup.rig.T_cam_imu, truth, setup.noise, visual_sigma_m=visual_sigma_m,
                           velocity_world_imu=v, bias_prior_sigmas=prior)


def monte_carlo(setup: Setup, idx, seeds, visual_sigma_m: float):
    """Scale errors (len(seeds),) of the linearised least-squares estimate, one IMU draw per sensor
    seed (the generator's stream of that seed; visual centre noise from each seed's own stream)."""
    cached = SampledOnce(setup.trajectory)
    times, T_world_cam, v, _ = truth_at(setup, setup.trajectory, idx)
    errors = np.empty(len(seeds))
    for n, seed in enumerate(seeds):
        sim = setup.rig.simulate_imu(cached, float(setup.times_s[-1]), seed)
        offsets = None
        if visual_sigma_m > 0:
            rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(0x766973,)))  # "vis"
            offsets = rng.normal(0.0, visual_sigma_m, size=(len(times), 3))
        system = scale_system(times, T_world_cam, setup.rig.T_cam_imu, sim.measured, setup.noise,
                              visual_sigma_m=visual_sigma_m, velocity_world_imu=v, visual_offsets_m=offsets)
        errors[n] = linearised_scale_step(system).scale_rel_error
    return errors


def pct(x: float) -> str:
    return f"{100 * x:.3f} %"


def report_trajectory(kind: str, draws: int):
    setup = make_setup(kind, 0)
    span = setup.times_s[-1]
    print(f"\n== {kind} (trajectory seed 0): {FRAMES} frames, {span:.2f} s; "
          f"noise {setup.noise.accel_noise_density:g} m/s^2/rtHz, {setup.noise.accel_random_walk:g} m/s^3/rtHz")
    kf = keyframe_indices(FRAMES, KEYFRAMES)
    for label, idx in ((f"{len(kf)} keyframes (every ~{(FRAMES - 1) / (len(kf) - 1):.1f} frames)", kf),
                       (f"every frame ({FRAMES} keyframes)", keyframe_indices(FRAMES, None))):
        for sigma in VISUAL_SIGMAS_M:
            b = bound(setup, idx, sigma)
            known = bound(setup, idx, sigma, prior=(0.0, 0.0))
            print(f"  {label}, visual {1000 * sigma:.1f} mm: sigma(s) {pct(b.sigma_rel)} "
                  f"(gravity known {pct(b.sigma_rel_known_gravity)}, first bias known {pct(known.sigma_rel)}); "
                  f"tilt {np.degrees(b.sigma_tilt_rad).max():.4f} deg, first accel bias "
                  f"{1000 * b.sigma_bias_first[:3].max():.2f} mm/s^2")
    lo, hi = np.sqrt(scipy.stats.chi2.ppf([0.025, 0.975], draws) / draws)
    for sigma in VISUAL_SIGMAS_M:
        t0 = time.perf_counter()
        b = bound(setup, kf, sigma)
        errors = monte_carlo(setup, kf, range(draws), sigma)
        rms = float(np.sqrt(np.mean(errors ** 2)))
        print(f"  Monte Carlo, {len(kf)} keyframes, visual {1000 * sigma:.1f} mm, {draws} draws: RMS scale error "
              f"{pct(rms)} vs bound {pct(b.sigma_rel)} (ratio {rms / b.sigma_rel:.2f}; 95 % of such "
              f"ratios fall in [{lo:.2f}, {hi:.2f}]), mean {pct(errors.mean())} ({time.perf_counter() - t0:.1f} s)")
    for seed in (0, 1):
        s = make_setup(kind, seed)  # the hand-held path depends on the seed, the orbit does not
        b = bound(s, kf)
        err = monte_carlo(s, kf, [seed], 0.0)[0]
        print(f"  sequence seed {seed}: bound {pct(b.sigma_rel)}, IMU-only linearised estimate error with this "
              f"sequence's IMU {pct(abs(err))} (bench_slam.py --seed {seed} prints the dense SLAM's beside its bound)")


def report_variants():
    base = make_setup("orbit", 0)
    kf = keyframe_indices(FRAMES, KEYFRAMES)
    print(f"\n== orbit variants ({KEYFRAMES} keyframes, {FRAMES} frames; visual 0 mm / 1.5 mm)")
    for label, changes in ORBIT_VARIANTS:
        cfg = dataclasses.replace(base.trajectory.config, **changes)
        trajectory = make_trajectory(cfg, np.random.default_rng(0))
        b0, b1 = (bound(base, kf, sigma, trajectory=trajectory) for sigma in VISUAL_SIGMAS_M)
        mark = "  < 1/3 %" if b0.sigma_rel < 1 / 300 else ""
        print(f"  {label:58s} {pct(b0.sigma_rel):>9s} / {pct(b1.sigma_rel):>9s}{mark}")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--draws", type=int, default=100, help="Monte Carlo IMU noise draws")
    args = parser.parse_args()
    t0 = time.perf_counter()
    for kind in ("orbit", "handheld"):
        report_trajectory(kind, args.draws)
    report_variants()
    print(f"\ntotal {time.perf_counter() - t0:.1f} s")


if __name__ == "__main__":
    main()
