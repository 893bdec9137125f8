"""``mvrope dataset make``: a NOCS training set (``--kind camera``: CAMERA-style randomised scenes)."""

from __future__ import annotations

import logging

from mvrope.errors import ConfigError

KINDS = ("camera",)
"""Kinds made so far; "sequences" (and --format, --workers, --ray) come with a later issue."""


def _fractions(text: str) -> tuple[float, ...]:
    try:
        return tuple(float(v) for v in text.split(","))
    except ValueError:
        raise ConfigError(f"--split: expected three numbers like 0.9,0.05,0.05, got {text!r}") from None


def register(sub) -> None:
    p = sub.add_parser("dataset", help="make NOCS training data sets")
    verbs = p.add_subparsers(dest="dataset_verb", required=True, metavar="ACTION")
    make = verbs.add_parser("make", help="make (or resume) a training set")
    make.add_argument("--kind", default="camera",
                      help="camera: randomised scenes in the NOCS CAMERA layout (default: camera)")
    make.add_argument("--out", required=True, metavar="DIR", help="output folder (resumed if it exists)")
    make.add_argument("--images", required=True, type=int, metavar="N",
                      help="number of images (rounded up to whole scene folders)")
    make.add_argument("--seed", type=int, default=0, help="random seed (default: 0)")
    make.add_argument("--backgrounds", metavar="DIR",
                      help="folder of jpg/png images shown where no surface is hit (default: procedural)")
    make.add_argument("--views-per-scene", type=int, default=10, metavar="V",
                      help="views of each settled scene, 1..10 (default: 10)")
    make.add_argument("--split", default="0.9,0.05,0.05", metavar="TRAIN,VAL,TEST",
                      help="shares of the scene folders per split (default: 0.9,0.05,0.05)")
    make.add_argument("--no-progress", action="store_true", help="no progress bar")
    make.set_defaults(func=run)


def run(args) -> int:
    from tqdm import tqdm

    from training.camera_dataset import make_camera_dataset

    if args.kind not in KINDS:
        raise ConfigError(f"--kind: unknown or not yet supported kind {args.kind!r} (supported: {', '.join(KINDS)})")
    # the summary counts scenes that did not come to rest; one warning per scene would bury the bar
    logging.getLogger("sim.physics").setLevel(logging.ERROR)
    bar = tqdm(desc="dataset", unit="img", disable=args.no_progress, leave=False)

    def progress(done: int, total: int) -> None:
        bar.total = total
        bar.update(done - bar.n)

    try:
        summary = make_camera_dataset(args.out, args.images, seed=args.seed, backgrounds_dir=args.backgrounds,
                                      views_per_scene=args.views_per_scene, split_fractions=_fractions(args.split),
                                      progress=progress)
    finally:
        bar.close()
    print(summary.describe())
    return 0
