"""``mvrope dataset make``: a NOCS training set (``--kind camera``: CAMERA-style randomised scenes) or
a set of generated sequences (``--kind sequences``), sharded and resumable, on worker processes or Ray."""

from __future__ import annotations

import logging

from mvrope.cli.generate import add_scene_selection, load_config
from mvrope.errors import ConfigError

KINDS = ("camera", "sequences")


def _fractions(text: str) -> tuple[float, ...]:
    try:
        return tuple(float(v) for v in text.split(","))
    except ValueError:
        raise ConfigError(f"--split: expected three numbers like 0.9,0.05,0.05, got {text!r}") from None


def register(sub) -> None:
    p = sub.add_parser("dataset", help="make data sets (NOCS training views, sequences) and summarise them")
    verbs = p.add_subparsers(dest="dataset_verb", required=True, metavar="ACTION")
    make = verbs.add_parser("make", help="make (or resume) a training set")
    make.add_argument("--kind", default="camera",
                      help="camera: randomised scenes in the NOCS CAMERA layout; sequences: sequence folders of "
                           "one scene configuration with their own seeds (default: camera)")
    make.add_argument("--out", required=True, metavar="DIR", help="output folder (resumed if it exists)")
    make.add_argument("--images", type=int, metavar="N",
                      help="camera: number of images (rounded up to whole scene folders)")
    make.add_argument("--scenes", type=int, metavar="N",
                      help="sequences: number of sequences; camera: number of scene folders (instead of --images)")
    make.add_argument("--workers", type=int, metavar="N",
                      help="worker processes (default: the CPU count, at most 2; 1 = this process)")
    make.add_argument("--ray", metavar="ADDRESS|auto",
                      help="make the shards on a Ray cluster at ADDRESS, or on a local one (auto); "
                           "needs the optional extra: pip install '.[ray]'")
    make.add_argument("--format", default="nocs", metavar="nocs|coco|bop",
                      help="what goes beside the data set's folders: nothing (nocs), COCO instance annotations "
                           "(RLE masks; sequences: coco/instances.json, camera: coco/instances_<split>.json) or a "
                           "BOP copy (bop/: models in mm, per split scene_gt, scene_gt_info, scene_camera, mask, "
                           "mask_visib) (default: nocs)")
    make.add_argument("--shard-size", type=int, metavar="K",
                      help="scenes per shard (default: 4 sequences, or 10 camera scene folders)")
    make.add_argument("--seed", type=int, default=0, help="random seed (default: 0)")
    make.add_argument("--backgrounds", metavar="DIR",
                      help="folder of jpg/png images shown where no surface is hit (default: procedural)")
    make.add_argument("--views-per-scene", type=int, default=10, metavar="V",
                      help="views of each settled scene, 1..10 (default: 10)")
    make.add_argument("--split", default="0.9,0.05,0.05", metavar="TRAIN,VAL,TEST",
                      help="shares of the scene folders per split (default: 0.9,0.05,0.05)")
    make.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_scene_selection(make)
    make.set_defaults(func=run)
    summary = verbs.add_parser("summary", help="counts, size, pose and visibility distributions, a contact sheet")
    summary.add_argument("dir", metavar="DIR", help="a data set folder made by dataset make")
    summary.add_argument("--json", metavar="FILE", help="where to write the figures (default: DIR/summary.json)")
    summary.add_argument("--sheet", metavar="FILE.png",
                         help="where to write the contact sheet (default: DIR/contact_sheet.png)")
    summary.add_argument("--max-images", type=int, metavar="N",
                         help="read an even sample of N views (default: every view)")
    summary.add_argument("--no-progress", action="store_true", help="no progress bar")
    summary.set_defaults(func=run_summary)


def run(args) -> int:
    from tqdm import tqdm

    if args.kind not in KINDS:
        raise ConfigError(f"--kind: unknown kind {args.kind!r} (known: {', '.join(KINDS)})")
    if args.workers is not None and args.workers < 1:
        raise ConfigError(f"--workers must be >= 1, got {args.workers}")
    if args.kind == "sequences":
        return _make_sequences(args)
    if (args.images is None) == (args.scenes is None):
        raise ConfigError("--kind camera needs --images N or --scenes N (scene folders of --views-per-scene views)")
    if args.scenes is not None:
        if args.scenes < 1:
            raise ConfigError(f"--scenes must be a positive number of scenes, got {args.scenes}")
        args.images = args.scenes * args.views_per_scene
    for name, value in (("--frames", args.frames), ("--depth-sensor", args.depth_sensor), ("--imu", args.imu),
                        ("--stereo", args.stereo or None), ("--camera", args.camera)):
        if value is not None:
            raise ConfigError(f"{name} is for --kind sequences; --kind camera renders its own randomised views")
    from training.camera_dataset import DEFAULT_SHARD_SIZE, make_camera_dataset

    # the summary counts scenes that did not come to rest; one warning per scene would bury the bar
    logging.getLogger("sim.physics").setLevel(logging.ERROR)
    bar = tqdm(desc="dataset", unit="img", disable=args.no_progress, leave=False)

    def progress(done: int, total: int) -> None:
        bar.total = total
        bar.update(done - bar.n)

    try:
        summary = make_camera_dataset(args.out, args.images, seed=args.seed, backgrounds_dir=args.backgrounds,
                                      views_per_scene=args.views_per_scene, split_fractions=_fractions(args.split),
                                      workers=args.workers, ray_address=args.ray,
                                      shard_size=args.shard_size or DEFAULT_SHARD_SIZE, fmt=args.format,
                                      progress=progress)
    finally:
        bar.close()
    print(summary.describe())
    return 0


def _make_sequences(args) -> int:
    from tqdm import tqdm

    from sim.datasets.sequences import DEFAULT_SHARD_SIZE, make_sequence_dataset

    if args.scenes is None:
        raise ConfigError("--kind sequences needs --scenes N")
    if args.images is not None:
        raise ConfigError("--images is for --kind camera; --kind sequences takes --scenes N (and --frames)")
    config = load_config(args)
    bar = tqdm(desc="dataset", unit="frame", disable=args.no_progress, leave=False)

    def progress(done: int, total: int) -> None:
        bar.total = total
        bar.update(done - bar.n)

    try:
        summary = make_sequence_dataset(args.out, config, args.scenes, seed=args.seed,
                                        shard_size=args.shard_size or DEFAULT_SHARD_SIZE, workers=args.workers,
                                        ray_address=args.ray, fmt=args.format, progress=progress)
    finally:
        bar.close()
    print(summary.describe())
    return 0


def run_summary(args) -> int:
    from pathlib import Path

    from tqdm import tqdm

    from sim.datasets.summary import contact_sheet, describe, summarize, write_summary_json

    if args.max_images is not None and args.max_images < 1:
        raise ConfigError(f"--max-images must be >= 1, got {args.max_images}")
    root = Path(args.dir)
    bar = tqdm(desc="summary", unit="img", disable=args.no_progress, leave=False)

    def progress(done: int, total: int) -> None:
        bar.total = total
        bar.update(done - bar.n)

    try:
        figures = summarize(root, args.max_images, progress)
    finally:
        bar.close()
    json_path = Path(args.json) if args.json else root / "summary.json"
    write_summary_json(figures, json_path)
    sheet = contact_sheet(root, Path(args.sheet) if args.sheet else root / "contact_sheet.png")
    print(describe(figures))
    print(f"figures: {json_path}; contact sheet: {sheet}")
    return 0
