"""A CAMERA-style NOCS training set (``mvrope dataset make --kind camera``): many randomised
scenes, each settled once and seen in up to 10 random views, split by object instance.

Layout: ``training.camera_layout``; one scene folder: ``training.camera_scene``; what is
randomised: ``scenes.domain_randomization`` and ``sim.view_sampling``.

- Splits by object: each split draws its models from its own pool (``scenes.asset_pool``, a pool
  key per split), so val and test objects are shapes never seen in training; each split's scenes
  have their own seeds too.
- Resumable: scene folders appear atomically; a run finds the complete ones and makes the rest,
  after checking that the manifest (written first) matches its arguments.
- Reproducible: every file is a function of the arguments alone (same seed, same bytes), whatever
  the number of worker processes.
"""

from __future__ import annotations

import json
import logging
import math
import multiprocessing
import os
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import mvrope
from mvrope.errors import ConfigError, InputFileError
from mvrope.io.atomic import write_text_atomic
from mvrope.io.sequence_folder import DEPTH_SCALE
from mvrope.types import CATEGORY_IDS
from training.camera_layout import MAX_VIEWS_PER_SCENE, NOCS_SYNSETS, SCHEMA, SPLITS, scene_complete, scene_dir
from training.camera_scene import SETTLE, SceneJob, SceneTimings, WorkerState, make_scene_folder

log = logging.getLogger(__name__)

ProgressCallback = Callable[[int, int], None]
DEFAULT_SPLIT_FRACTIONS = (0.9, 0.05, 0.05)
DEFAULT_MODELS_PER_CATEGORY = (200, 20, 20)
"""Pool models per category of train, val and test (the NOCS CAMERA release: 1085 training and
184 validation ShapeNet models over the six categories, ~180 and ~30 per category)."""
_SPLIT_KEYS = {"train": 0x7472, "val": 0x7661, "test": 0x7465}  # "tr", "va", "te"
_SCENE_STREAM = 0x7363656E  # "scen"


def split_scene_counts(n_scenes: int, fractions: tuple[float, float, float]) -> dict[str, int]:
    """Whole scene folders per split: floor of each share, the rest to the largest remainders."""
    raw = [n_scenes * f for f in fractions]
    counts = [math.floor(r) for r in raw]
    for i in sorted(range(3), key=lambda i: (counts[i] - raw[i], i))[:n_scenes - sum(counts)]:
        counts[i] += 1
    return dict(zip(SPLITS, counts))


@dataclass(frozen=True)
class CameraDatasetSummary:
    """What a run made: scenes and images per split, how many were already there, timings (s)."""

    out_dir: Path
    scenes: dict[str, int]
    images_made: int
    scenes_skipped: int
    total_s: float
    timings: SceneTimings = field(default_factory=SceneTimings)

    @property
    def images_per_second(self) -> float:
        return self.images_made / max(self.total_s, 1e-9)

    def describe(self) -> str:
        counts = ", ".join(f"{self.scenes[s]} {s}" for s in SPLITS)
        return (f"{self.out_dir}: scenes {counts}; made {self.images_made} images "
                f"({self.scenes_skipped} complete scene folders kept) at {self.images_per_second:.1f} images/s; "
                f"{self.timings.unsettled} scenes still moved after {SETTLE['max_time_s']} s of settling "
                f"(last poses used)")


def _check_arguments(n_images, views_per_scene, split_fractions, models_per_category, width, height):
    if isinstance(n_images, bool) or not isinstance(n_images, int) or n_images < 1:
        raise ConfigError(f"--images must be a positive number of images, got {n_images!r}")
    if not 1 <= views_per_scene <= MAX_VIEWS_PER_SCENE:
        raise ConfigError(f"--views-per-scene must be 1..{MAX_VIEWS_PER_SCENE} (the NOCS loader reads views "
                          f"0000..0009 of each scene), got {views_per_scene}")
    if (len(split_fractions) != 3 or any(not f >= 0 for f in split_fractions)
            or abs(sum(split_fractions) - 1.0) > 1e-6 or split_fractions[0] <= 0):
        raise ConfigError(f"--split: need three shares train,val,test >= 0 that sum to 1 (train > 0), "
                          f"got {','.join(str(f) for f in split_fractions)}")
    if len(models_per_category) != 3 or min(models_per_category) < 1:
        raise ConfigError(f"models per category: need three counts >= 1, got {models_per_category}")
    if not (16 <= width <= 4096 and 16 <= height <= 4096):
        raise ConfigError(f"image size must be 16..4096 px, got {width}x{height}")


def _manifest(seed, n_scenes_by_split, views, width, height, fractions, models, randomization, view_randomization,
              backgrounds) -> dict:
    from training.backgrounds import describe_backgrounds

    return {
        "schema": SCHEMA,
        "kind": "camera",
        "generator": {"name": "mvrope-sim", "version": mvrope.__version__},
        "seed": seed,
        "image_size": {"width": width, "height": height},
        "views_per_scene": views,
        "split_fractions": list(fractions),
        "splits": {s: {"scenes": n_scenes_by_split[s], "images": n_scenes_by_split[s] * views,
                       "models_per_category": models[i]} for i, s in enumerate(SPLITS)},
        "categories": {c: {"class_id": CATEGORY_IDS[c], "synset": NOCS_SYNSETS[c]} for c in NOCS_SYNSETS},
        "depth_scale": DEPTH_SCALE,
        "randomization": {"scene": randomization.to_dict(), "view": view_randomization.to_dict(),
                          "settle": dict(SETTLE), "backgrounds": describe_backgrounds(backgrounds)},
    }


def _prepare_output(out_dir: Path, manifest: dict) -> None:
    """Write the manifest, or check that the one there is the same; remove stale partial folders."""
    path = out_dir / "manifest.json"
    text = json.dumps(manifest, indent=2) + "\n"
    if path.is_file():
        try:
            existing = json.loads(path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise InputFileError(path, f"not valid JSON: {exc}") from None
        if existing != json.loads(text):
            raise InputFileError(path, "the folder holds a data set made with other arguments; "
                                       "use a new --out or the same arguments to resume")
    elif out_dir.is_dir() and any(out_dir.iterdir()):
        raise InputFileError(out_dir, "folder exists, is not empty and has no manifest.json")
    else:
        write_text_atomic(path, text)
    for split in SPLITS:
        folder = out_dir / split
        if folder.is_dir():
            for stale in folder.glob(".*.partial"):  # left by an interrupted run
                shutil.rmtree(stale, ignore_errors=True)


_WORKER_STATE: WorkerState | None = None


def _init_worker(threads: int | None) -> None:
    global _WORKER_STATE
    if threads is not None:
        os.environ["LP_NUM_THREADS"] = str(threads)  # llvmpipe's rasteriser threads, read at context creation
    # a scene that has not come to rest is counted in SceneTimings.unsettled, not warned about
    logging.getLogger("sim.physics").setLevel(logging.ERROR)
    _WORKER_STATE = WorkerState()


def _run_job(job: SceneJob) -> SceneTimings:
    return make_scene_folder(job, _WORKER_STATE)


def make_camera_dataset(out_dir: str | Path, n_images: int, seed: int = 0, backgrounds_dir: str | Path | None = None,
                        views_per_scene: int = MAX_VIEWS_PER_SCENE,
                        split_fractions: tuple[float, float, float] = DEFAULT_SPLIT_FRACTIONS,
                        models_per_category: tuple[int, int, int] = DEFAULT_MODELS_PER_CATEGORY,
                        width: int = 640, height: int = 480, randomization=None, view_randomization=None,
                        workers: int | None = None, progress: ProgressCallback | None = None) -> CameraDatasetSummary:
    """Make (or resume) the CAMERA-style data set of ``n_images`` images (rounded up to whole scenes
    of ``views_per_scene`` views) at ``out_dir``; see the module docstring.

    randomization : scenes.domain_randomization.DomainRandomization (default: its defaults)
    view_randomization : sim.view_sampling.ViewRandomization (default: its defaults)
    workers : processes making scene folders (default: the CPU count, at most 2; 1 = this process)
    progress : called with (images done, images in total) after each scene folder
    """
    from scenes.domain_randomization import DomainRandomization
    from sim.view_sampling import ViewRandomization
    from training.backgrounds import list_background_images

    _check_arguments(n_images, views_per_scene, tuple(split_fractions), tuple(models_per_category), width, height)
    if seed < 0:
        raise ConfigError(f"--seed must be >= 0, got {seed}")
    randomization = randomization or DomainRandomization()
    view_randomization = view_randomization or ViewRandomization()
    backgrounds = list_background_images(backgrounds_dir) if backgrounds_dir is not None else None
    out_dir = Path(out_dir)
    n_scenes = split_scene_counts(math.ceil(n_images / views_per_scene), tuple(split_fractions))
    manifest = _manifest(seed, n_scenes, views_per_scene, width, height, tuple(split_fractions),
                         tuple(models_per_category), randomization, view_randomization, backgrounds)
    _prepare_output(out_dir, manifest)

    jobs, skipped = [], 0
    for i, split in enumerate(SPLITS):
        for index in range(n_scenes[split]):
            if scene_complete(scene_dir(out_dir, split, index), views_per_scene):
                skipped += 1
                continue
            jobs.append(SceneJob(root=str(out_dir), split=split, index=index, seed_entropy=seed,
                                 spawn_key=(_SCENE_STREAM, _SPLIT_KEYS[split], index), views=views_per_scene,
                                 width=width, height=height, randomization=randomization,
                                 view_randomization=view_randomization, pool_seed=seed,
                                 pool_key=_SPLIT_KEYS[split], models_per_category=models_per_category[i],
                                 backgrounds=None if backgrounds is None else tuple(str(p) for p in backgrounds)))
    total_images = sum(n_scenes.values()) * views_per_scene
    done = skipped * views_per_scene
    if progress is not None:
        progress(done, total_images)
    timings = SceneTimings()
    workers = min(2, os.cpu_count() or 1) if workers is None else workers
    start = time.perf_counter()
    if workers <= 1 or len(jobs) <= 1:
        state = WorkerState()
        try:
            for job in jobs:
                timings.add(make_scene_folder(job, state))
                done += job.views
                if progress is not None:
                    progress(done, total_images)
        finally:
            state.close()
    else:
        # spawned, not forked: each worker opens its own EGL context from a clean process
        threads = max(1, (os.cpu_count() or 1) // workers)
        with multiprocessing.get_context("spawn").Pool(workers, initializer=_init_worker, initargs=(threads,)) as pool:
            for t in pool.imap_unordered(_run_job, jobs):
                timings.add(t)
                done += t.images
                if progress is not None:
                    progress(done, total_images)
    total_s = time.perf_counter() - start
    return CameraDatasetSummary(out_dir=out_dir, scenes=n_scenes, images_made=timings.images,
                                scenes_skipped=skipped, total_s=total_s, timings=timings)
