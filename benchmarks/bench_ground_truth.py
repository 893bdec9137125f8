"""The cost of the optional ground truth (issue 18): ``mvrope generate`` of one scene with and
without ``[render] ground_truth = ["flow", "normals"]``, in one run.

Each configuration (plain, flow, normals, both) generates the same scene and trajectory; they are
run in turn, ``--repeats`` times, and the median wall time per frame and the CPU time per frame
(all threads) are printed, with the extra files' size. Settling is done once and shared, so the
figures are the per-frame work.

Usage: python benchmarks/bench_ground_truth.py [--frames 30] [--scene small] [--repeats 2]
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from sim.config import load_scene_config
from sim.generator import generate_sequence, prepare_scene

VARIANTS = {"plain": (), "flow": ("flow",), "normals": ("normals",), "flow + normals": ("flow", "normals")}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=30)
    parser.add_argument("--scene", default="small")
    parser.add_argument("--repeats", type=int, default=2)
    args = parser.parse_args()
    base = dataclasses.replace(load_scene_config(args.scene), frames=args.frames)
    settled = prepare_scene(base)
    wall, cpu, size = {k: [] for k in VARIANTS}, {k: [] for k in VARIANTS}, {}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.repeats):
            for name, outputs in VARIANTS.items():
                config = dataclasses.replace(base, render=dataclasses.replace(base.render, ground_truth=outputs))
                out = Path(tmp) / f"{r}-{name.replace(' + ', '_')}"
                t0, c0 = time.perf_counter(), os.times()
                generate_sequence(config, out, settled=settled)
                c1 = os.times()
                wall[name].append((time.perf_counter() - t0) / args.frames)
                cpu[name].append((c1.user - c0.user + c1.system - c0.system) / args.frames)
                size[name] = sum(p.stat().st_size for p in out.rglob("*") if p.is_file()) / args.frames
    print(f"{args.scene} preset, {base.camera.width}x{base.camera.height}, {args.frames} frames, "
          f"median of {args.repeats}; load average {os.getloadavg()[0]:.1f}")
    print(f"{'ground truth':16s} {'ms/frame':>9s} {'CPU ms/frame':>13s} {'extra':>8s} {'KB/frame':>9s}")
    plain = np.median(wall["plain"])
    for name in VARIANTS:
        w = np.median(wall[name])
        print(f"{name:16s} {1000 * w:9.1f} {1000 * np.median(cpu[name]):13.1f} {1000 * (w - plain):+8.1f} "
              f"{size[name] / 1e3:9.0f}")


if __name__ == "__main__":
    main()
