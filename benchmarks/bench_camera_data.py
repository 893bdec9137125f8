"""CAMERA-style training data throughput (issue 12): images per second with every file written.

Makes a data set of --images images (640x480, 10 views per scene) into a temporary folder and
prints images/s overall, and the time per image of each stage summed over the worker processes
(build: pool models, layout, textures; settle: MuJoCo; render: GL set-up and views; truth: NOCS
maps and ground truth; write: PNG encoding and files). A process builds each pool model once
(10-80 ms each); --warm-pool uses a small pool, so that the figure shows the steady state of a
long run, in which every model has long been built (default pool: 200 train models per category).
The load average is printed before and after: a figure measured beside other heavy work on the
machine is no measurement; the CPU time per image (all processes and threads) is steadier, and
bounds what the machine's CPUs can do when idle.

Usage: python benchmarks/bench_camera_data.py [--images N] [--workers W] [--warm-pool]
"""

from __future__ import annotations

import argparse
import os
import resource
import tempfile
import time

from training.camera_dataset import DEFAULT_MODELS_PER_CATEGORY, make_camera_dataset


def _cpu_s() -> float:
    """User + system CPU time (s) of this process and its finished children."""
    own, children = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--images", type=int, default=200)
    parser.add_argument("--workers", type=int, default=None, help="default: the library's (CPU count, at most 2)")
    parser.add_argument("--warm-pool", action="store_true", help="a pool of 4 models per category (steady state)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    models = (4, 4, 4) if args.warm_pool else DEFAULT_MODELS_PER_CATEGORY
    load_before = os.getloadavg()[0]
    cpu_before = _cpu_s()
    with tempfile.TemporaryDirectory(prefix="bench_camera_") as tmp:
        start = time.perf_counter()
        summary = make_camera_dataset(f"{tmp}/data", args.images, seed=args.seed, workers=args.workers,
                                      models_per_category=models, split_fractions=(1.0, 0.0, 0.0))
        wall = time.perf_counter() - start
        cpu = _cpu_s() - cpu_before
        size_mb = sum(f.stat().st_size for f in __import__("pathlib").Path(tmp).rglob("*") if f.is_file()) / 1e6
    t, n = summary.timings, max(summary.images_made, 1)
    print(f"{summary.images_made} images 640x480 (colour, coord, mask, depth PNG, meta, gt.pkl), "
          f"pool {models[0]} models per category, {size_mb:.0f} MB")
    print(f"  {summary.images_made / wall:.1f} images/s wall, start-up of the worker processes included "
          f"({wall:.1f} s)")
    print(f"  CPU time of all processes and threads: {cpu / n * 1e3:.0f} ms per image, so at most "
          f"{os.cpu_count() * n / cpu:.1f} images/s on {os.cpu_count()} idle CPUs")
    print("  per image, summed over workers (ms): " + ", ".join(
        f"{name} {getattr(t, name) / n * 1e3:.1f}" for name in ("build", "settle", "render", "truth", "write")))
    print(f"  load average (1 min) {load_before:.2f} before, {os.getloadavg()[0]:.2f} after, "
          f"{os.cpu_count()} CPUs")


if __name__ == "__main__":
    main()
