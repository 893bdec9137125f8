"""The IMU scale factor over many generated sequences: how its metric scale error spreads.

One sequence is one draw of the IMU's noise and biases (and of the scene), so a scale error on
one seed says little; this runs the dense SLAM with the IMU factor on --seeds sequences per
trajectory (the small preset as benchmarks/bench_slam.py makes it: 320x240, --frames at 30 fps,
EuRoC ADIS16448 noise at 200 Hz) and prints per sequence the keyframes, the ATE after SE(3)
alignment, the signed scale error (Sim(3) scale - 1), the Cramer-Rao bound the run reports
(SlamResult.scale_sigma_rel: the scale's std the IMU allows on the estimated keyframes with the
visual shape exact) and the error in units of it; then per trajectory the RMS error, the RMS of
those ratios (1 for an estimator at the bound; vision's own errors add to it), the largest error
and how many stay under the issue's 1 %.

Trajectories: orbit (the preset's 120 deg at constant speed: the body-frame acceleration is
constant but for the two 1 s ease segments, so the IMU sees little of the scale, bound ~1.4 %),
handheld (hand jitter: bound ~0.3 %), circle (the orbit swept 360 deg with a 0.5 s ease: bound
~0.25 %, and the global BA's loop edges close it).

    PYTHONPATH=. python benchmarks/bench_slam_imu_seeds.py [--seeds 10] [--frames 300]
        [--trajectories orbit handheld circle] [--cache DIR]
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
import argparse
import logging
import tempfile
import time
from pathlib import Path

import numpy as np

from bench_slam import keyframe_metrics, scene_config
from mvrope.io.readers import read_sequence
from mvrope.slam.slam import SlamConfig, run_slam
from sim.generator import generate_sequence

TARGET_REL = 0.01
"""Issue 6: scale error below 1 %."""


def sequence(cache: Path, trajectory: str, seed: int, frames: int):
    path = cache / f"{trajectory}_imu_{frames}_{seed}"
    if not (path / "sequence.json").exists():  # written atomically: present means complete
        generate_sequence(scene_config(frames, trajectory, seed, "imu"), path)
    return read_sequence(path)


def run_one(seq) -> dict:
    t = time.perf_counter()
    result = run_slam(seq, SlamConfig(), scale="imu")
    wall = time.perf_counter() - t
    idx, se3, sim3 = keyframe_metrics(seq, result)
    return {"keyframes": len(idx), "ate_m": se3.ate_rmse_m, "scale_err": sim3.scale - 1,
            "bound": result.scale_sigma_rel, "wall_s": wall}


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", type=int, default=10, help="sequences per trajectory (seeds 0..N-1)")
    p.add_argument("--frames", type=int, default=300)
    p.add_argument("--trajectories", nargs="+", default=["orbit", "handheld", "circle"],
                   choices=["orbit", "handheld", "circle"])
    p.add_argument("--cache", type=Path, help="keep the generated sequences here (default: a temporary folder)")
    args = p.parse_args()
    logging.getLogger("mvrope").setLevel(logging.ERROR)  # the bound's warning is printed below instead
    with tempfile.TemporaryDirectory() as tmp:
        cache = args.cache or Path(tmp)
        cache.mkdir(parents=True, exist_ok=True)
        for traj in args.trajectories:
            print(f"{traj}, {args.frames} frames, monocular colour + IMU (EuRoC noise), seeds 0..{args.seeds - 1}:")
            rows = []
            for seed in range(args.seeds):
                r = run_one(sequence(cache, traj, seed, args.frames))
                rows.append(r)
                print(f"  seed {seed}: {r['keyframes']} keyframes, ATE {1000 * r['ate_m']:.2f} mm, scale error "
                      f"{100 * r['scale_err']:+.2f} %, bound {100 * r['bound']:.2f} % "
                      f"({r['scale_err'] / r['bound']:+.2f} sigma), {r['wall_s']:.0f} s", flush=True)
            err = np.array([r["scale_err"] for r in rows])
            z = err / np.array([r["bound"] for r in rows])
            print(f"  {traj}: scale error RMS {100 * np.sqrt(np.mean(err ** 2)):.2f} %, max "
                  f"{100 * np.max(np.abs(err)):.2f} %, RMS in bound units {np.sqrt(np.mean(z ** 2)):.2f}, "
                  f"under {100 * TARGET_REL:.0f} %: {int(np.sum(np.abs(err) < TARGET_REL))} of {len(err)}", flush=True)


if __name__ == "__main__":
    main()
