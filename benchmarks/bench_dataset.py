"""Data-set throughput (issue 16): frames per second written end to end, every file on disk, for
1 and 2 worker processes and on a local Ray instance, and the scaling ratio, in one run.

The job is ``mvrope dataset make --kind sequences`` on the small preset (ideal sensors, as
``mvrope generate`` makes it by default) and, with ``--camera-images``, ``--kind camera``. Every
configuration makes the same data set into its own folder, timed from the call to its return
(manifest, every shard, every record; Ray's start-up included and also printed apart). The bytes of
each folder are compared with the first one's. Goal: >= 20 frames/s on this 2-core machine.

Timings are only a measurement on an otherwise idle machine: the load average is printed.

    python benchmarks/bench_dataset.py [--scenes 8] [--frames 30] [--workers 1 2] [--no-ray]
        [--camera-images 200] [--json FILE]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import tempfile
import time
from pathlib import Path

GOAL_FRAMES_PER_S = 20.0


def tree_digest(root: Path) -> str:
    digest = hashlib.sha256()
    for p in sorted(root.rglob("*")):
        if p.is_file():
            digest.update(p.relative_to(root).as_posix().encode())
            digest.update(hashlib.sha256(p.read_bytes()).digest())
    return digest.hexdigest()


def ray_start_s() -> float | None:
    """Seconds for ray.init() and shutdown of a local instance (part of every --ray auto run)."""
    try:
        import ray
    except ImportError:
        return None
    t0 = time.perf_counter()
    ray.init(include_dashboard=False, log_to_driver=False)
    ray.shutdown()
    return time.perf_counter() - t0


def main() -> None:
    from sim.config import load_scene_config
    from sim.datasets.sequences import make_sequence_dataset

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scene", default="small")
    parser.add_argument("--scenes", type=int, default=8, help="sequences in the data set (8)")
    parser.add_argument("--frames", type=int, default=30, help="frames per sequence (30)")
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--no-ray", action="store_true", help="skip the local Ray instance")
    parser.add_argument("--camera-images", type=int, default=0,
                        help="also time --kind camera with this many images (0: skip)")
    parser.add_argument("--json", help="also write the figures to this JSON file")
    args = parser.parse_args()
    print(f"machine: {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f} at start; {args.scenes} "
          f"sequences of {args.frames} frames of the {args.scene} preset", flush=True)
    config = load_scene_config(args.scene).replace(frames=args.frames)
    runs = [(f"{w} worker{'s' if w > 1 else ''}", {"workers": w}) for w in args.workers]
    if not args.no_ray:
        runs.append(("local Ray", {"workers": 1, "ray_address": "auto"}))
    report = {"scene": args.scene, "scenes": args.scenes, "frames": args.frames, "sequences": {}}
    with tempfile.TemporaryDirectory() as tmp:
        digests = {}
        for name, kw in runs:
            out = Path(tmp) / name.replace(" ", "-")
            t0 = time.perf_counter()
            summary = make_sequence_dataset(out, config, args.scenes, seed=0, **kw)
            wall = time.perf_counter() - t0
            digests[name] = tree_digest(out)
            frames = args.scenes * args.frames
            report["sequences"][name] = {"wall_s": wall, "frames_per_s": frames / wall}
            print(f"  sequences, {name}: {frames} frames in {wall:.1f} s = {frames / wall:.1f} frames/s "
                  f"({summary.describe()})", flush=True)
            shutil.rmtree(out)
        report["identical_bytes"] = len(set(digests.values())) == 1
        if not args.no_ray:
            report["ray_start_s"] = ray_start_s()
        if args.camera_images:
            from training.camera_dataset import make_camera_dataset

            report["camera"] = {}
            for name, kw in runs:
                out = Path(tmp) / f"camera-{name.replace(' ', '-')}"
                t0 = time.perf_counter()
                make_camera_dataset(out, args.camera_images, seed=0, **kw)
                wall = time.perf_counter() - t0
                report["camera"][name] = {"wall_s": wall, "images_per_s": args.camera_images / wall}
                print(f"  camera, {name}: {args.camera_images} images in {wall:.1f} s = "
                      f"{args.camera_images / wall:.1f} images/s", flush=True)
                shutil.rmtree(out)
    seq = report["sequences"]
    first = next(iter(seq.values()))["frames_per_s"]
    print(f"\nsequences ({args.scene}, {args.frames} frames each), frames/s written end to end:")
    for name, r in seq.items():
        print(f"  {name:<12} {r['frames_per_s']:6.1f}  ({r['frames_per_s'] / first:.2f}x the first)")
    if report.get("ray_start_s") is not None:
        print(f"  (a local Ray instance takes {report['ray_start_s']:.1f} s to start and stop, in its figure)")
    best = max(r["frames_per_s"] for r in seq.values())
    print(f"  every configuration wrote the same bytes: {report['identical_bytes']}")
    print(f"  [{'ok' if best >= GOAL_FRAMES_PER_S else 'FAIL'}] best {best:.1f} frames/s >= {GOAL_FRAMES_PER_S:g}")
    report["load_average_end"] = os.getloadavg()[0]
    print(f"load average at the end {report['load_average_end']:.2f}")
    if args.json:
        from mvrope.io.atomic import write_text_atomic

        write_text_atomic(args.json, json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
