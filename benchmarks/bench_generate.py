"""Generation throughput (issue 2): frames per second with all four outputs, and settle time.

Prints, for the small preset at 640x480:
- seconds to build and settle a scene (several seeds);
- frames/s of the one-pass renderer (colour + depth + ids in one pass, NOCS from geometry);
- frames/s of the naive baseline, one render pass per output (lit colour, depth only,
  segmentation, flat-shaded NOCS colours), on the same scene and poses, interleaved frame by
  frame with the one-pass renderer so that other load on the machine slows both alike;
- the one-pass renderer's median ms per stage and CPU time per frame (all threads: on a busy
  machine a steadier measure of the work than wall time), with the load average around it;
- frames/s of ``mvrope generate`` end to end (rendering, ground truth, PNG encoding, writing).

Usage: python benchmarks/bench_generate.py [--frames N] [--seeds K]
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
from sim.generator import frame_ground_truth, generate_sequence, prepare_scene
from sim.render.gl_camera import gl_pose_from_cv
from sim.render.pyrender_compat import import_pyrender, open_offscreen_renderer
from sim.render.scene_renderer import SceneRenderer


class PerPassBaseline:
    """The naive renderer: one pyrender pass per output, NOCS rendered as flat vertex colours.

    The lit, depth and segmentation passes share the one-pass renderer's GL context (same shader,
    same draw order); the NOCS scene has a context of its own, because a pyrender renderer deletes
    and re-uploads every mesh and texture whenever it switches scenes, which would charge both
    paths for uploads that neither needs.
    """

    def __init__(self, renderer: SceneRenderer, settled):
        pyrender = import_pyrender()
        self.pyrender = pyrender
        self.renderer = renderer
        self.scene = renderer._scene
        self.seg_map = {}
        self.nocs_scene = pyrender.Scene(bg_color=[0, 0, 0, 1.0], ambient_light=[1.0, 1.0, 1.0])
        for node in self.scene.mesh_nodes:
            if node.name and node.name.startswith("object_"):
                inst_id = int(node.name.split("_")[1])
                self.seg_map[node] = np.array([inst_id, inst_id, inst_id], dtype=np.uint8)
        for obj in settled.scene.objects:
            mesh = obj.asset.mesh.copy()
            nocs = mesh.vertices + 0.5
            mesh.visual.vertex_colors = np.concatenate(
                [np.round(nocs * 255), np.full((len(nocs), 1), 255)], axis=1).astype(np.uint8)
            mesh.apply_scale(obj.scale_m)
            self.nocs_scene.add(pyrender.Mesh.from_trimesh(mesh, smooth=False),
                                pose=settled.physics.T_world_obj[obj.inst_id])
        self.nocs_camera = self.nocs_scene.add(renderer._camera_node.camera, pose=np.eye(4))
        intr = renderer.intrinsics
        self.nocs_renderer = open_offscreen_renderer(intr.width, intr.height)

    def render(self, T_world_cam):
        flags = self.pyrender.RenderFlags
        r = self.renderer._renderer
        pose = gl_pose_from_cv(T_world_cam)
        self.scene.set_pose(self.renderer._camera_node, pose)
        color, _ = r.render(self.scene)
        depth = r.render(self.scene, flags=flags.DEPTH_ONLY)
        seg, _ = r.render(self.scene, flags=flags.SEG, seg_node_map=self.seg_map)
        self.nocs_scene.set_pose(self.nocs_camera, pose)
        nocs, _ = self.nocs_renderer.render(self.nocs_scene, flags=flags.FLAT)
        return color, depth, seg, nocs

    def close(self):
        self.nocs_renderer.delete()


def time_interleaved(fns: dict, poses, repeats: int = 2) -> dict:
    """Median seconds per frame of each function, calling them in turn on every pose, so that a
    busy machine slows all of them alike."""
    for fn in fns.values():
        fn(poses[0])  # warm-up: shader compilation, buffer uploads
    times = {name: [] for name in fns}
    for _ in range(repeats):
        for T in poses:
            for name, fn in fns.items():
                start = time.perf_counter()
                fn(T)
                times[name].append(time.perf_counter() - start)
    return {name: float(np.median(t)) for name, t in times.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=60)
    parser.add_argument("--seeds", type=int, default=5)
    args = parser.parse_args()

    base = load_scene_config("small")
    settle_s, n_objects = [], []
    for seed in range(args.seeds):
        t0 = time.perf_counter()
        settled = prepare_scene(dataclasses.replace(base, seed=seed, frames=args.frames))
        settle_s.append(time.perf_counter() - t0)
        n_objects.append(len(settled.scene.objects))
        physics_s = settled.physics.wall_time_s
    print(f"scene build + settle, small preset, {args.seeds} seeds ({min(n_objects)}-{max(n_objects)} objects): "
          f"median {np.median(settle_s):.3f} s (MuJoCo alone, last seed: {physics_s:.3f} s)")

    config = dataclasses.replace(base, seed=0, frames=args.frames)
    settled = prepare_scene(config)
    intr = settled.intrinsics
    renderer = SceneRenderer(settled.scene, settled.physics.T_world_obj, settled.physics.T_world_distractor,
                             intr, blur_sigma_px=config.render.blur_sigma_px)
    poses = list(settled.T_world_cam)

    stages = {"render": [], "ground truth": [], "cpu": []}

    def one_pass(T):
        c0, t0 = time.process_time(), time.perf_counter()
        frame = renderer.render(T)
        t1 = time.perf_counter()
        out = frame_ground_truth(settled, frame, T, config.render.handle_min_pixels, np.random.default_rng(0))
        stages["render"].append(t1 - t0)
        stages["ground truth"].append(time.perf_counter() - t1)
        stages["cpu"].append(time.process_time() - c0)
        return out

    baseline = PerPassBaseline(renderer, settled)
    load_before = os.getloadavg()[0]
    median_s = time_interleaved({"one_pass": one_pass, "baseline": baseline.render}, poses)
    fps_one_pass, fps_baseline = 1.0 / median_s["one_pass"], 1.0 / median_s["baseline"]
    renderer.close()
    baseline.close()
    print(f"rendering {intr.width}x{intr.height}, {len(settled.scene.objects)} objects, {len(poses)} frames, "
          f"colour + depth + mask + NOCS in memory:")
    print(f"  one pass + NOCS from geometry : {fps_one_pass:6.1f} frames/s ({1000 / fps_one_pass:.1f} ms median)")
    print(f"  one pass per output (baseline): {fps_baseline:6.1f} frames/s ({1000 / fps_baseline:.1f} ms median)   "
          f"speed-up {fps_one_pass / fps_baseline:.2f}x (interleaved frame by frame)")
    ms = {name: 1000 * np.median(t) for name, t in stages.items()}
    print(f"  one pass, median per stage: render (colour, depth, ids) {ms['render']:.1f} ms, NOCS + ground truth "
          f"{ms['ground truth']:.1f} ms; CPU time of all threads {ms['cpu']:.1f} ms/frame "
          f"(load average {load_before:.1f} before, {os.getloadavg()[0]:.1f} after, on {os.cpu_count()} cores)")

    with tempfile.TemporaryDirectory() as tmp:
        summary = generate_sequence(config, Path(tmp) / "seq")
        size_mb = sum(p.stat().st_size for p in summary.out_dir.rglob("*") if p.is_file()) / 1e6  # with obj_models/
    print(f"mvrope generate end to end (settle, render, ground truth, PNG, write): "
          f"{summary.frames_per_second:.1f} frames/s over {summary.n_frames} frames, {size_mb:.0f} MB")


if __name__ == "__main__":
    main()
