"""A data set of generated sequences (``mvrope dataset make --kind sequences``): one scene
configuration, N scene seeds, each a sequence folder, for regression suites and ablations (issue 16).

Layout::

    DIR/manifest.json              the arguments, every scene's seed, the shards (written first)
    DIR/sequences/<scene:05d>/     a sequence folder (../shared/CONTRACT.md), as ``mvrope generate`` writes it
    DIR/shards/<shard:05d>.json    a finished shard: its scenes and the SHA-256 of each of their files

Scene i is the configuration with ``seed = scene_seed(seed, i)``. A scene whose objects cannot be
placed (a ConfigError from the generator) is skipped, and its shard record says why; the same
arguments skip it again. Sharding, resuming and the workers: :mod:`sim.datasets.shards`,
:mod:`sim.datasets.runner`.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import mvrope
from mvrope.errors import ConfigError
from sim.datasets import bop
from sim.datasets.coco import fragment_path, merge_fragments, sequence_fragment, write_fragment
from sim.datasets.runner import ShardOutcome, check_ray, run_shards
from sim.datasets.shards import Shard, clear_shard, plan_shards, prepare_manifest, shard_problem, write_record

log = logging.getLogger(__name__)

SCHEMA = "mvrope-sequence-dataset/1"
FORMATS: tuple[str, ...] = ("nocs", "coco", "bop")
"""What ``--format`` adds to the sequence folders: nothing (nocs), COCO instance annotations
(:mod:`sim.datasets.coco`) or a BOP copy with its models (:mod:`sim.datasets.bop`)."""
DEFAULT_SHARD_SIZE = 4
"""Scenes per shard: small enough that a killed run loses little, large enough that records stay few."""
_SEED_STREAM = 0x73657173  # "seqs"


def scene_seed(seed: int, index: int) -> int:
    """The seed of scene ``index`` of a data set made with ``seed`` (a 31-bit integer of its own stream)."""
    return int(np.random.SeedSequence(seed, spawn_key=(_SEED_STREAM, index)).generate_state(1)[0] >> 1)


def sequence_folder(index: int) -> str:
    return f"sequences/{index:05d}"


@dataclass(frozen=True)
class SequenceShardTask:
    """Make the sequence folders of one shard and its record (picklable, for worker processes)."""

    root: str
    shard: Shard
    config: object  # sim.config.SceneConfig; each scene's seed replaces its own
    seeds: tuple[int, ...]
    format: str = "nocs"

    @property
    def shard_index(self) -> int:
        return self.shard.index

    @property
    def units(self) -> int:
        return len(self.shard.items) * self.config.frames

    def run(self, state: dict) -> ShardOutcome:
        from sim.generator import generate_sequence, prepare_scene

        root = Path(self.root)
        folders = [sequence_folder(i) for i in self.shard.items]
        extra = [fragment_path(self.shard.index), bop.info_fragment_path(self.shard.index),
                 *(bop.scene_folder(i) for i in self.shard.items)]
        clear_shard(root, self.shard, [*folders, *extra])
        skipped, seconds, recorded, bop_infos = {}, 0.0, [], {}
        for index, seed in zip(self.shard.items, self.seeds):
            t0 = time.perf_counter()
            config = dataclasses.replace(self.config, seed=seed)
            try:
                settled = prepare_scene(config)
                generate_sequence(config, root / sequence_folder(index), settled=settled)
            except ConfigError as exc:  # the scene's objects do not fit: the same arguments skip it again
                skipped[index] = str(exc)
                continue
            finally:
                seconds += time.perf_counter() - t0
            recorded.append(sequence_folder(index))
            if self.format == "bop":
                written, infos = bop.write_bop_scene(root, sequence_folder(index), index, settled)
                recorded += written
                bop_infos.update(infos)
        if self.format == "coco":
            parts = [sequence_fragment(root, f, i) for i, f in zip(self.shard.items, folders) if i not in skipped]
            recorded.append(write_fragment(root, self.shard.index, parts))
        if self.format == "bop":
            recorded.append(bop.write_info_fragment(root, self.shard.index, bop_infos))
        write_record(root, self.shard, recorded, {"skipped": {str(i): why for i, why in skipped.items()}})
        return ShardOutcome(self.shard.index, self.units, skipped, {"generate": seconds})


@dataclass(frozen=True)
class SequenceDatasetSummary:
    """What a run made: scenes and frames in the data set, shards kept and made, wall time (s)."""

    out_dir: Path
    scenes: int
    frames_made: int
    shards_kept: int
    shards_made: int
    skipped: dict[int, str]
    total_s: float

    @property
    def frames_per_second(self) -> float:
        return self.frames_made / max(self.total_s, 1e-9)

    def describe(self) -> str:
        skipped = f"; {len(self.skipped)} scenes skipped (objects did not fit)" if self.skipped else ""
        return (f"{self.out_dir}: {self.scenes} scenes; {self.shards_made} shards made, {self.shards_kept} complete "
                f"ones kept; {self.frames_made} frames at {self.frames_per_second:.1f} frames/s{skipped}")


def manifest(config, n_scenes: int, seed: int, shard_size: int, fmt: str = "nocs") -> dict:
    """The data set's manifest: arguments, the scene configuration, every scene's seed by shard."""
    scene = config.to_dict()
    scene.pop("seed", None)
    return {"schema": SCHEMA, "kind": "sequences", "generator": {"name": "mvrope-sim", "version": mvrope.__version__},
            "seed": seed, "scenes": n_scenes, "shard_size": shard_size, "format": fmt, "scene": scene,
            "shards": [{"shard": s.index, "scenes": [{"index": i, "seed": scene_seed(seed, i)} for i in s.items]}
                       for s in plan_shards(n_scenes, shard_size)]}


def make_sequence_dataset(out_dir: str | Path, config, n_scenes: int, seed: int = 0,
                          shard_size: int = DEFAULT_SHARD_SIZE, workers: int | None = None,
                          ray_address: str | None = None, fmt: str = "nocs", progress=None) -> SequenceDatasetSummary:
    """Make (or resume) ``n_scenes`` sequences of ``config`` (a SceneConfig) at ``out_dir``.

    fmt : one of FORMATS: "nocs" (the sequence folders), "coco" (also ``coco/instances.json``) or
    "bop" (also ``bop/``: models, scene folders, :mod:`sim.datasets.bop`);
    workers : processes (default: the CPU count, at most 2; 1 = this process); ray_address : run
    the shards on Ray instead ("auto" for a local instance); progress(frames done, frames in all).
    """
    if isinstance(n_scenes, bool) or not isinstance(n_scenes, int) or n_scenes < 1:
        raise ConfigError(f"--scenes must be a positive number of scenes, got {n_scenes!r}")
    if seed < 0:
        raise ConfigError(f"--seed must be >= 0, got {seed}")
    if shard_size < 1:
        raise ConfigError(f"--shard-size must be >= 1, got {shard_size}")
    if fmt not in FORMATS:
        raise ConfigError(f"--format: expected one of {', '.join(FORMATS)}, got {fmt!r}")
    if fmt == "bop":
        from sim.sensors import resolve_camera_params

        params = resolve_camera_params(config.sensors)
        if params is not None and params.lens is not None:
            raise ConfigError("--format bop: BOP images are pinhole, and this camera has lens distortion "
                              "(set [sensors.camera] distortion_model = \"none\")")
    if ray_address is not None:
        check_ray(ray_address)
    out_dir = Path(out_dir)
    wanted = manifest(config, n_scenes, seed, shard_size, fmt)
    prepare_manifest(out_dir, wanted)
    tasks, kept, done = [], 0, 0
    for shard in plan_shards(n_scenes, shard_size):
        problem = shard_problem(out_dir, shard)
        if problem is None:
            kept += 1
            done += len(shard.items) * config.frames
            continue
        if problem != "no record":
            log.warning("shard %d is made again: %s", shard.index, problem)
        tasks.append(SequenceShardTask(str(out_dir), shard, config, tuple(scene_seed(seed, i) for i in shard.items),
                                       fmt))
    workers = min(2, os.cpu_count() or 1) if workers is None else workers
    start = time.perf_counter()
    outcomes = run_shards(tasks, workers, ray_address, progress, done, n_scenes * config.frames)
    skipped = {i: why for o in outcomes for i, why in o.skipped.items()}
    frames = sum(o.units for o in outcomes) - len(skipped) * config.frames
    shards = [s.index for s in plan_shards(n_scenes, shard_size)]
    if fmt == "coco":  # every shard is complete here (a failed one raised): its parts make the whole
        merge_fragments(out_dir, shards, {"description": f"mvrope-sim sequences, seed {seed}",
                                          "version": mvrope.__version__})
    if fmt == "bop":
        bop.merge_models_info(out_dir, shards)
    return SequenceDatasetSummary(out_dir, n_scenes, frames, kept, len(outcomes), skipped,
                                  time.perf_counter() - start)
