"""One scene folder of a CAMERA-style training set: build a randomised scene, settle it once with
MuJoCo, render its views (each a random camera with its own intrinsics), write their files.

The folder is built under a temporary name and renamed when complete
(:class:`mvrope.io.atomic.AtomicDirectory`); the pool models it uses are in obj_models before
that. Everything is drawn from the scene's own seed sequence, so a scene's bytes do not depend
on which process made it, or what it made before.
"""

from __future__ import annotations

import pickle
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mvrope.io.atomic import AtomicDirectory
from mvrope.io.sequence_folder import depth_to_png_mm, encode_png
from mvrope.types import BACKGROUND_ID, CATEGORY_IDS, Intrinsics
from training.backgrounds import scene_canvas, view_background
from training.camera_layout import meta_line, scene_dir, view_stem, write_model

SETTLE = dict(timestep_s=0.004, max_time_s=1.5, rest_hold_s=0.06)
"""Settling for training scenes: coarser and shorter than sequences' (the NOCS maps come from the
rendered geometry, so they stay exact even for a body that still moves a little)."""
POOL_CACHE_MODELS = 1500
"""Most pool models a process keeps built (~1.1 MB each)."""
HANDLE_MIN_PIXELS = 10
MIN_OBJECT_PIXELS = 64
"""A view counts when some object shows this many pixels (and some pixels are background)."""
VIEW_ATTEMPTS = 6
"""Random views tried per image before the last one is kept whatever it shows."""
_VIEW_STREAM, _DITHER_STREAM, _BACKGROUND_STREAM, _FLOOR_STREAM = 0x76696577, 0x64697468, 0x626B6764, 0x666C6F6F


@dataclass(frozen=True)
class SceneJob:
    """What one scene folder needs (picklable, for worker processes)."""

    root: str
    split: str
    index: int
    seed_entropy: int
    spawn_key: tuple[int, ...]
    views: int
    width: int
    height: int
    randomization: object  # scenes.domain_randomization.DomainRandomization
    view_randomization: object  # sim.view_sampling.ViewRandomization
    pool_seed: int
    pool_key: int
    models_per_category: int
    backgrounds: tuple[str, ...] | None = None

    @property
    def seed_sequence(self) -> np.random.SeedSequence:
        return np.random.SeedSequence(self.seed_entropy, spawn_key=self.spawn_key)

    def stream(self, *key: int) -> np.random.Generator:
        return np.random.default_rng(np.random.SeedSequence(self.seed_entropy, spawn_key=(*self.spawn_key, *key)))


@dataclass
class SceneTimings:
    """Wall time (s) of one scene's stages: build (assets, layout, textures), settle (MuJoCo),
    render (GL setup and views), truth (NOCS maps, ground truth), write (encode and write)."""

    build: float = 0.0
    settle: float = 0.0
    render: float = 0.0
    truth: float = 0.0
    write: float = 0.0
    images: int = 0
    unsettled: int = 0
    """scenes whose bodies still moved when settling stopped (their last poses are used)"""

    def add(self, other: "SceneTimings") -> None:
        for name in ("build", "settle", "render", "truth", "write", "images", "unsettled"):
            setattr(self, name, getattr(self, name) + getattr(other, name))


@dataclass(frozen=True)
class SceneViews:
    """What a scene folder's files were made from, for the copies in other formats
    (:mod:`training.camera_formats`).

    scene : scenes.scene.Scene, its objects with their assets and metric scales
    T_world_obj : inst_id -> (4, 4) float64 settled pose of the object's canonical frame (m)
    T_world_cam : per view, (4, 4) float64 camera pose (m, OpenCV axes)
    K : per view, (3, 3) float64 pinhole intrinsics (px), as in the view's _gt.pkl
    """

    scene: object
    T_world_obj: dict
    T_world_cam: tuple
    K: tuple

    def __post_init__(self):
        if len(self.T_world_cam) != len(self.K):
            raise ValueError(f"{len(self.T_world_cam)} camera poses for {len(self.K)} intrinsics")


@dataclass
class WorkerState:
    """What a process keeps between scenes: asset pools and one GL context."""

    pools: dict = field(default_factory=dict)
    context: object = None

    def pool(self, job: SceneJob):
        from scenes.asset_pool import AssetPool

        key = (job.pool_seed, job.pool_key, job.split, job.models_per_category)
        if key not in self.pools:
            # the whole pool when it fits (~1.1 MB a model): each model is built once per process
            self.pools[key] = AssetPool(job.pool_seed, job.pool_key, job.split[:2], job.models_per_category,
                                        cache_size=min(6 * job.models_per_category, POOL_CACHE_MODELS))
        return self.pools[key]

    def render_context(self, width: int, height: int):
        from sim.render.scene_renderer import RenderContext

        if self.context is None or (self.context.width, self.context.height) != (width, height):
            if self.context is not None:
                self.context.close()
            self.context = RenderContext(width, height)
        return self.context

    def close(self):
        if self.context is not None:
            self.context.close()
            self.context = None


def _centres_in_view(centres: np.ndarray, T_world_cam: np.ndarray, K: np.ndarray, width: int, height: int) -> bool:
    T_cam_world = np.linalg.inv(T_world_cam)
    p = centres @ T_cam_world[:3, :3].T + T_cam_world[:3, 3]
    front = p[:, 2] > 0.05
    uv = p[front] @ K.T
    uv = uv[:, :2] / uv[:, 2:]
    return bool(np.any((uv[:, 0] >= 0) & (uv[:, 0] < width) & (uv[:, 1] >= 0) & (uv[:, 1] < height)))


def _good_view(inst_ids: np.ndarray) -> bool:
    counts = np.bincount(inst_ids.ravel(), minlength=256)
    return counts[BACKGROUND_ID] > 0 and counts[:BACKGROUND_ID].max() >= MIN_OBJECT_PIXELS


def make_scene_folder(job: SceneJob, state: WorkerState) -> tuple[SceneTimings, SceneViews]:
    """Write scene ``job.index`` of ``job.split`` (see the module docstring); its timings, and the
    scene and cameras its views show."""
    from scenes.domain_randomization import build_randomized_scene
    from sim.generator import view_ground_truth
    from sim.physics import SettleConfig, settle
    from sim.render.scene_renderer import SceneRenderer
    from sim.view_sampling import NOCS_CAMERA_FOCAL_PX, sample_view

    timings = SceneTimings()
    t0 = time.perf_counter()
    scene = build_randomized_scene(job.randomization, state.pool(job), job.seed_sequence)
    canvas = scene_canvas(job.backgrounds, job.width, job.height, job.stream(_BACKGROUND_STREAM))
    t1 = time.perf_counter()
    physics = settle(scene, SettleConfig(**SETTLE))
    t2 = time.perf_counter()
    timings.build, timings.settle = t1 - t0, t2 - t1
    timings.unsettled = int(not physics.settled)

    root = Path(job.root)
    for obj in scene.objects:
        write_model(root, job.split, obj.asset)
    meta = "".join(meta_line(o.inst_id, CATEGORY_IDS[o.asset.category], o.asset.category, o.asset.model_name) + "\n"
                   for o in scene.objects).encode()
    centres = np.array([physics.T_world_obj[o.inst_id][:3, 3] for o in scene.objects]).reshape(-1, 3)
    targets = centres if len(centres) else np.zeros((1, 3))  # nothing fitted on the table: look at its centre
    focal = NOCS_CAMERA_FOCAL_PX * job.width / 640.0
    nominal = Intrinsics(focal, focal, (job.width - 1) / 2, (job.height - 1) / 2, job.width, job.height)
    with AtomicDirectory(scene_dir(root, job.split, job.index), overwrite=True) as folder, \
            ThreadPoolExecutor(max_workers=2, thread_name_prefix="camera-writer") as pool:
        pending, poses, Ks = [], [], []
        t_render = time.perf_counter()
        renderer = SceneRenderer(scene, physics.T_world_obj, physics.T_world_distractor, nominal,
                                 floor_rng=job.stream(_FLOOR_STREAM),
                                 context=state.render_context(job.width, job.height))
        timings.render += time.perf_counter() - t_render
        try:
            for v in range(job.views):
                t_render = time.perf_counter()
                rng = job.stream(_VIEW_STREAM, v)
                background = view_background(canvas, job.width, job.height, rng)
                for attempt in range(VIEW_ATTEMPTS):
                    T_world_cam, intrinsics = sample_view(targets, job.width, job.height, job.view_randomization, rng)
                    if (len(centres) and attempt < VIEW_ATTEMPTS - 1
                            and not _centres_in_view(centres, T_world_cam, intrinsics.K, job.width, job.height)):
                        continue
                    rendered = renderer.render(T_world_cam, intrinsics, background)
                    if _good_view(rendered.inst_ids):
                        break
                t_truth = time.perf_counter()
                coord, _, gt = view_ground_truth(scene, physics.T_world_obj, intrinsics.K, rendered, T_world_cam,
                                                 HANDLE_MIN_PIXELS, job.stream(_DITHER_STREAM, v))
                gt["image_path"] = f"{job.split}/{job.index:05d}/{view_stem(v)}"
                gt["K"] = intrinsics.K
                poses.append(T_world_cam)
                Ks.append(intrinsics.K)
                depth_mm = depth_to_png_mm(rendered.depth_m)
                t_write = time.perf_counter()
                stem = folder.path / view_stem(v)
                for name, image in (("color", rendered.color_rgb), ("coord", coord), ("mask", rendered.inst_ids),
                                    ("depth", depth_mm)):
                    pending.append(pool.submit(_write_png, Path(f"{stem}_{name}.png"), image))
                Path(f"{stem}_meta.txt").write_bytes(meta)
                Path(f"{stem}_gt.pkl").write_bytes(pickle.dumps(gt, protocol=4))
                t_end = time.perf_counter()
                timings.render += t_truth - t_render
                timings.truth += t_write - t_truth
                timings.write += t_end - t_write
        finally:
            renderer.close()
        t_write = time.perf_counter()
        for f in pending:
            f.result()
        folder.commit()
        timings.write += time.perf_counter() - t_write
    timings.images = job.views
    return timings, SceneViews(scene, dict(physics.T_world_obj), tuple(poses), tuple(Ks))


def _write_png(path: Path, image: np.ndarray) -> None:
    path.write_bytes(encode_png(image))
