"""A CAMERA-style NOCS training set (``mvrope dataset make --kind camera``): many randomised
scenes, each settled once and seen in up to 10 random views, split by object instance.

Layout: ``training.camera_layout``; one scene folder: ``training.camera_scene``; what is
randomised: ``scenes.domain_randomization`` and ``sim.view_sampling``.

- Splits by object: each split draws its models from its own pool (``scenes.asset_pool``, a pool
  key per split), so val and test objects are shapes never seen in training; each split's scenes
  have their own seeds too.
- Sharded and resumable (:mod:`sim.datasets.shards`): the scene folders, train then val then test,
  are cut into shards of ``shard_size``; a worker makes a shard's folders (each appears atomically)
  and then writes its record with the SHA-256 of every file. A run checks that the manifest
  (written first) matches its arguments, keeps the intact shards and makes the others again.
  A data set made before shards existed (its manifest has no shard_size) is resumed by adopting
  its complete scene folders as they are. ``obj_models`` is shared by the shards: each model file
  is a function of its name and is written atomically, once.
- Workers: a process pool or Ray (:mod:`sim.datasets.runner`).
- Reproducible: every file is a function of the arguments alone (same seed, same bytes), whatever
  the number of worker processes.
- Formats (``fmt``): the NOCS layout alone, or also a COCO or a BOP copy
  (:mod:`training.camera_formats`): each shard writes its part beside its scene folders, in its
  record; the COCO files and models_info.json are merged once every shard is complete. BOP model
  files are shared by the shards that use them: each writes them again (the same bytes, atomically)
  and lists them in its record.
"""

from __future__ import annotations

import json
import logging
import math
import os
import shutil
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable

import mvrope
from mvrope.errors import ConfigError
from mvrope.io.sequence_folder import DEPTH_SCALE
from mvrope.types import CATEGORY_IDS
from sim.datasets import bop, coco
from sim.datasets.runner import ShardOutcome, check_ray, run_shards
from sim.datasets.shards import (Shard, clear_shard, plan_shards, prepare_manifest, read_record, shard_problem,
                                 write_record)
from training.camera_formats import MAX_BOP_MODELS_PER_CATEGORY, coco_scene_part, write_bop_scene
from training.camera_layout import MAX_VIEWS_PER_SCENE, NOCS_SYNSETS, SCHEMA, SPLITS, scene_complete, scene_dir
from training.camera_scene import SETTLE, SceneJob, SceneTimings, WorkerState, make_scene_folder

log = logging.getLogger(__name__)

ProgressCallback = Callable[[int, int], None]
DEFAULT_SPLIT_FRACTIONS = (0.9, 0.05, 0.05)
FORMATS: tuple[str, ...] = ("nocs", "coco", "bop")
"""What ``--format`` writes: the NOCS layout only (nocs), or also COCO instance annotations or a BOP copy."""
DEFAULT_SHARD_SIZE = 10
"""Scene folders per shard (100 images at 10 views)."""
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


def _check_arguments(n_images, views_per_scene, split_fractions, models_per_category, width, height, fmt):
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
    if fmt not in FORMATS:
        raise ConfigError(f"--format: expected one of {', '.join(FORMATS)}, got {fmt!r}")
    if fmt == "bop" and max(models_per_category) > MAX_BOP_MODELS_PER_CATEGORY:
        raise ConfigError(f"--format bop: object ids hold at most {MAX_BOP_MODELS_PER_CATEGORY} pool models per "
                          f"category, got {max(models_per_category)}")


def _manifest(seed, n_scenes_by_split, views, width, height, fractions, models, randomization, view_randomization,
              backgrounds, shard_size, fmt) -> dict:
    from training.backgrounds import describe_backgrounds

    # "format" only beside the NOCS layout, so that data sets made before formats resume
    formats = {} if fmt == "nocs" else {"format": fmt}
    return {
        "shard_size": shard_size,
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
        **formats,
    }


def _prepare_output(out_dir: Path, manifest: dict) -> bool:
    """Write the manifest, or check that the one there is the same; remove stale partial folders.
    True when the data set there was made before shards (its manifest has no shard_size)."""
    legacy = prepare_manifest(out_dir, manifest, json.dumps(manifest, indent=2) + "\n", legacy_keys=("shard_size",))
    for split in SPLITS:
        folder = out_dir / split
        if folder.is_dir():
            for stale in folder.glob(".*.partial"):  # left by an interrupted run
                shutil.rmtree(stale, ignore_errors=True)
    for folder in (out_dir / "coco", out_dir / "bop" / "models"):  # shared files: no shard clears them
        for stale in folder.glob(".*.partial") if folder.is_dir() else ():
            stale.unlink(missing_ok=True)
    return legacy


def _folder(job: SceneJob) -> str:
    return f"{job.split}/{job.index:05d}"


@dataclass(frozen=True)
class CameraShardTask:
    """Make the scene folders of one shard and its record (picklable, for worker processes)."""

    root: str
    shard: Shard
    jobs: tuple[SceneJob, ...]
    fmt: str = "nocs"

    @property
    def shard_index(self) -> int:
        return self.shard.index

    @property
    def units(self) -> int:
        return sum(job.views for job in self.jobs)

    def run(self, state: dict) -> ShardOutcome:
        worker = state.setdefault("camera", WorkerState())
        root = Path(self.root)
        folders = [_folder(job) for job in self.jobs]
        extra = [] if self.fmt == "nocs" else [*(coco.fragment_path(self.shard.index, s) for s in SPLITS),
                                               bop.info_fragment_path(self.shard.index),
                                               *(bop.scene_folder(job.index, job.split) for job in self.jobs)]
        clear_shard(root, self.shard, [*folders, *extra])
        timings = SceneTimings()
        recorded, coco_parts, bop_infos = list(folders), {}, {}
        for number, job in zip(self.shard.items, self.jobs):  # number: the scene folder's in the data set
            made, views = make_scene_folder(job, worker)
            t0 = time.perf_counter()
            if self.fmt == "coco":
                coco_parts.setdefault(job.split, []).append(coco_scene_part(root, job.split, job.index, number,
                                                                            job.views))
            if self.fmt == "bop":
                written, infos = write_bop_scene(root, job.split, job.index, views, worker.pool(job))
                recorded += written
                bop_infos.update(infos)
            made.write += time.perf_counter() - t0
            timings.add(made)
        for split, parts in coco_parts.items():
            recorded.append(coco.write_fragment(root, self.shard.index, parts, split))
        if self.fmt == "bop":
            recorded.append(bop.write_info_fragment(root, self.shard.index, bop_infos))
        write_record(root, self.shard, list(dict.fromkeys(recorded)))  # a model recurs: listed once
        return ShardOutcome(self.shard.index, self.units, {}, asdict(timings))


def _adopt_legacy_shard(root: Path, shard: Shard, jobs: list[SceneJob]) -> bool:
    """A shard of a data set made before shards: its record from the complete folders that are there."""
    if read_record(root, shard) is None and all(scene_complete(scene_dir(root, j.split, j.index), j.views)
                                                for j in jobs):
        write_record(root, shard, [_folder(j) for j in jobs])
        return True
    return False


def make_camera_dataset(out_dir: str | Path, n_images: int, seed: int = 0, backgrounds_dir: str | Path | None = None,
                        views_per_scene: int = MAX_VIEWS_PER_SCENE,
                        split_fractions: tuple[float, float, float] = DEFAULT_SPLIT_FRACTIONS,
                        models_per_category: tuple[int, int, int] = DEFAULT_MODELS_PER_CATEGORY,
                        width: int = 640, height: int = 480, randomization=None, view_randomization=None,
                        workers: int | None = None, ray_address: str | None = None,
                        shard_size: int = DEFAULT_SHARD_SIZE, fmt: str = "nocs",
                        progress: ProgressCallback | None = None) -> CameraDatasetSummary:
    """Make (or resume) the CAMERA-style data set of ``n_images`` images (rounded up to whole scenes
    of ``views_per_scene`` views) at ``out_dir``; see the module docstring.

    randomization : scenes.domain_randomization.DomainRandomization (default: its defaults)
    view_randomization : sim.view_sampling.ViewRandomization (default: its defaults)
    workers : processes making shards (default: the CPU count, at most 2; 1 = this process)
    ray_address : make the shards on Ray instead ("auto": a local instance)
    shard_size : scene folders per shard
    fmt : one of FORMATS: "nocs" (the NOCS layout), "coco" (also ``coco/instances_<split>.json``) or
    "bop" (also ``bop/``: models, a BOP folder per split; :mod:`training.camera_formats`)
    progress : called with (images done, images in total) after each shard
    """
    from scenes.domain_randomization import DomainRandomization
    from sim.view_sampling import ViewRandomization
    from training.backgrounds import list_background_images

    _check_arguments(n_images, views_per_scene, tuple(split_fractions), tuple(models_per_category), width, height,
                     fmt)
    if seed < 0:
        raise ConfigError(f"--seed must be >= 0, got {seed}")
    if shard_size < 1:
        raise ConfigError(f"--shard-size must be >= 1, got {shard_size}")
    if ray_address is not None:
        check_ray(ray_address)
    randomization = randomization or DomainRandomization()
    view_randomization = view_randomization or ViewRandomization()
    backgrounds = list_background_images(backgrounds_dir) if backgrounds_dir is not None else None
    out_dir = Path(out_dir)
    n_scenes = split_scene_counts(math.ceil(n_images / views_per_scene), tuple(split_fractions))
    manifest = _manifest(seed, n_scenes, views_per_scene, width, height, tuple(split_fractions),
                         tuple(models_per_category), randomization, view_randomization, backgrounds, shard_size,
                         fmt)
    legacy = _prepare_output(out_dir, manifest)

    jobs = []
    for i, split in enumerate(SPLITS):
        for index in range(n_scenes[split]):
            jobs.append(SceneJob(root=str(out_dir), split=split, index=index, seed_entropy=seed,
                                 spawn_key=(_SCENE_STREAM, _SPLIT_KEYS[split], index), views=views_per_scene,
                                 width=width, height=height, randomization=randomization,
                                 view_randomization=view_randomization, pool_seed=seed,
                                 pool_key=_SPLIT_KEYS[split], models_per_category=models_per_category[i],
                                 backgrounds=None if backgrounds is None else tuple(str(p) for p in backgrounds)))
    tasks, skipped = [], 0
    for shard in plan_shards(len(jobs), shard_size):
        shard_jobs = [jobs[i] for i in shard.items]
        if legacy and _adopt_legacy_shard(out_dir, shard, shard_jobs):
            log.info("shard %d: complete scene folders of a data set made before shards, adopted", shard.index)
        problem = shard_problem(out_dir, shard)
        if problem is None:
            skipped += len(shard_jobs)
            continue
        if problem != "no record":
            log.warning("shard %d is made again: %s", shard.index, problem)
        tasks.append(CameraShardTask(str(out_dir), shard, tuple(shard_jobs), fmt))
    total_images = len(jobs) * views_per_scene
    workers = min(2, os.cpu_count() or 1) if workers is None else workers
    start = time.perf_counter()
    outcomes = run_shards(tasks, workers, ray_address, progress, skipped * views_per_scene, total_images)
    timings = SceneTimings()
    for outcome in outcomes:
        timings.add(SceneTimings(**outcome.timings))
    _merge_formats(out_dir, fmt, jobs, shard_size, seed)  # every shard is complete here (a failed one raised)
    total_s = time.perf_counter() - start
    return CameraDatasetSummary(out_dir=out_dir, scenes=n_scenes, images_made=timings.images,
                                scenes_skipped=skipped, total_s=total_s, timings=timings)


def _merge_formats(out_dir: Path, fmt: str, jobs: list[SceneJob], shard_size: int, seed: int) -> None:
    """The COCO file of each split, or models_info.json, from every shard's part (in shard order)."""
    shards = plan_shards(len(jobs), shard_size)
    if fmt == "coco":
        for split in SPLITS:  # every split's file, an empty one for a split of no scenes
            parts = [s.index for s in shards if any(jobs[i].split == split for i in s.items)]
            coco.merge_fragments(out_dir, parts, {"description": f"mvrope-sim camera {split}, seed {seed}",
                                                  "version": mvrope.__version__}, split)
    if fmt == "bop":
        bop.merge_models_info(out_dir, [s.index for s in shards])
