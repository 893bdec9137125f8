"""``mvrope train --data DIR... --out CKPT``: train the NOCS predictor (symmetry-aware loss).

Writes CKPT (resumable, rewritten atomically every --checkpoint-every steps), CKPT with suffix
.json (history) and .png (curves). ``--resume`` continues the run stored at CKPT (same data,
seeded order: the same batches as an uninterrupted run); ``--init OTHER`` fine-tunes from another
checkpoint's weights (e.g. generated data first, then NOCS REAL275 scenes).
"""

from __future__ import annotations

import argparse
import logging

from mvrope.errors import ConfigError

log = logging.getLogger(__name__)


def register(subparsers) -> None:
    p = subparsers.add_parser("train", help="train the NOCS predictor on folders in the NOCS layout",
                              description=__doc__)
    p.add_argument("--data", nargs="+", required=True, metavar="DIR",
                   help="training folders: `mvrope dataset make` sets (train/, val/), sequences, NOCS scenes")
    p.add_argument("--out", required=True, metavar="CKPT", help="checkpoint to write (.pt)")
    p.add_argument("--resume", action="store_true", help="continue the run stored at --out")
    p.add_argument("--init", metavar="CKPT", help="start from this checkpoint's weights (fine-tuning)")
    p.add_argument("--steps", type=int, default=30000, help="optimiser steps in all (30000)")
    p.add_argument("--batch-size", type=int, default=4, help="views per step (4)")
    p.add_argument("--lr", type=float, default=1e-3, help="peak learning rate (1e-3)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=1, help="data-loading processes (1)")
    p.add_argument("--val-every", type=int, default=500, help="steps between validations (500)")
    p.add_argument("--checkpoint-every", type=int, default=250, help="steps between checkpoint writes (250)")
    p.add_argument("--input", default="240x320", metavar="HxW", help="network input size (240x320)")
    p.add_argument("--base-channels", type=int, default=16, help="encoder width (16)")
    p.add_argument("--head-channels", type=int, default=32, help="head width (32)")
    p.add_argument("--bins", type=int, default=32, help="bins per coordinate; 0 = regression (32)")
    p.add_argument("--segmentation-channels", type=int, default=24,
                   help="width of the instance-segmentation head, 0 = none (24); with --init, a head is added "
                        "to a checkpoint that has none")
    p.add_argument("--segmentation-weight", type=float, default=1.0,
                   help="weight of the segmentation loss beside the NOCS loss (1.0)")
    p.add_argument("--max-steps-this-run", type=int, metavar="N", help="stop after N steps (resume later)")
    p.set_defaults(func=run)


def _input_size(text: str) -> tuple[int, int]:
    try:
        h, w = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ConfigError(f"--input must be HxW, e.g. 240x320, got {text!r}") from None
    return h, w


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from mvrope.objects.nocs_net import NocsNetConfig
    from training.train_nocs import TrainConfig, train

    h, w = _input_size(args.input)
    try:
        net = NocsNetConfig(input_height=h, input_width=w, base_channels=args.base_channels,
                            head_channels=args.head_channels, n_bins=args.bins,
                            segmentation_channels=args.segmentation_channels)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    config = TrainConfig(steps=args.steps, batch_size=args.batch_size, lr=args.lr, seed=args.seed,
                         workers=args.workers, val_every=args.val_every, checkpoint_every=args.checkpoint_every,
                         segmentation_weight=args.segmentation_weight, net=net)
    bars = []

    def progress(step, total, loss, val_l1):
        if not bars:  # made at the first step: bad input fails before any bar is drawn
            bars.append(tqdm(total=total, initial=step - 1, unit="step", desc="train", dynamic_ncols=True))
        bar = bars[0]
        bar.total = total
        bar.n = step
        bar.set_postfix(loss=f"{loss:.4f}", val_l1=f"{val_l1:.4f}", refresh=False)
        bar.refresh()

    try:
        summary = train(args.data, args.out, config, resume=args.resume, init=args.init, progress=progress,
                        max_steps_this_run=args.max_steps_this_run)
    finally:
        for bar in bars:
            bar.close()
    val = summary.val.get("val_l1", float("nan"))
    print(f"{summary.checkpoint}: {summary.steps} steps, loss {summary.loss:.4f}, validation L1 {val:.4f} "
          f"(box diagonals), {summary.wall_s:.0f} s; curves in {summary.curves}")
    return 0
