"""``mvrope demo``: generate the small tabletop (every sensor), run the whole pipeline on it with
each scale factor (depth, stereo, imu; no oracle) and print the MV-ROPE paper's table, fused and
single view; each run's folder holds its report.png (:mod:`mvrope.demo`)."""

from __future__ import annotations

from mvrope.demo import DEMO_FRAMES


def register(sub) -> None:
    p = sub.add_parser("demo", help="generate one small scene, run the whole pipeline per scale factor, print the table",
                       description=__doc__)
    p.add_argument("--out", default="mvrope-demo", help="output folder (default: ./mvrope-demo, replaced)")
    p.add_argument("--frames", type=int, default=DEMO_FRAMES, help=f"frames (default {DEMO_FRAMES})")
    p.add_argument("--scale", action="append", choices=("depth", "stereo", "imu"),
                   help="run only this scale factor (repeatable; default: all three)")
    p.add_argument("--checkpoint", metavar="CKPT", help="NOCS predictor checkpoint (default: the shipped one)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=run)


def run(args) -> int:
    from mvrope.cli.generate import progress_bar
    from mvrope.demo import run_demo
    from mvrope.errors import ConfigError

    if args.frames < 10:
        raise ConfigError(f"--frames must be at least 10 (the SLAM needs a few keyframes), got {args.frames}")
    scales = tuple(dict.fromkeys(args.scale)) if args.scale else ("depth", "stereo", "imu")
    report = run_demo(args.out, frames=args.frames, seed=args.seed, scales=scales, checkpoint=args.checkpoint,
                      progress=lambda n: progress_bar(n, "demo", args.no_progress),
                      on_run=lambda scale, run: print(f"{scale}: {run.summary_line()}", flush=True))
    print(report.ground_truth_check)
    print(report.table())
    return 0
