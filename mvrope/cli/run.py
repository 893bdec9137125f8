"""``mvrope run SEQ --out OUT``: the pipeline on a sequence folder; writes OUT/ (CONTRACT.md).

Without ``--oracle poses`` the dense SLAM estimates the keyframes with the ``--scale`` factor
(``depth``: sensor depth; ``stereo``: the right images; ``imu``: the IMU readings, monocular
colour otherwise). Without ``--oracle nocs`` the NOCS predictor (the shipped checkpoint, or
``--checkpoint CKPT``) predicts each keyframe's NOCS map; without ``--oracle depth`` the sensor
depth (oracle poses) or the SLAM's own depth is used.
"""

from __future__ import annotations

import logging
from pathlib import Path

from mvrope.errors import ConfigError

log = logging.getLogger(__name__)

ORACLES = ("poses", "depth", "nocs")


def register(sub) -> None:
    p = sub.add_parser("run", help="estimate camera poses and object poses/sizes of a sequence",
                       description=__doc__)
    p.add_argument("sequence", metavar="SEQ",
                   help="recording folder: as `mvrope generate` writes, a NOCS scene, TUM RGB-D or EuRoC")
    p.add_argument("--out", required=True, metavar="OUT", help="output folder")
    p.add_argument("--oracle", action="append", choices=ORACLES, default=[],
                   help="replace a stage by the sequence's ground truth (repeatable): poses (SLAM), "
                        "depth (noiseless depth), nocs (NOCS predictor)")
    p.add_argument("--scale", choices=("depth", "stereo", "imu"), default="depth",
                   help="the SLAM's metric scale source: depth (sensor depth), stereo (right images) or "
                        "imu (imu.csv with monocular colour)")
    p.add_argument("--masks", default="auto", metavar="auto|gt|predicted|DIR",
                   help="instance masks: gt (the sequence's), predicted (the checkpoint's segmentation head), "
                        "a folder of NNNN_mask.png + NNNN_meta.txt, or auto (default: the sequence's where it "
                        "has them, else predicted)")
    p.add_argument("--keyframe-every", type=int, default=5, metavar="N",
                   help="with --oracle poses, every N-th frame is a keyframe (5); "
                        "the SLAM picks its own keyframes by flow magnitude")
    p.add_argument("--slam-profile", choices=("accurate", "fast", "reference"), default="accurate",
                   help="SLAM settings: accurate (default), fast (flow at 8 px per grid cell, fewer flow "
                        "edges, coarser tracking flow: 1.4-1.7x the keyframes/s end to end, ATE ~1 mm more on the small "
                        "preset at 640x480) or reference (the settings before issue 17: 1/8 grid, "
                        "full-resolution flow)")
    p.add_argument("--checkpoint", metavar="CKPT", help="NOCS predictor checkpoint (default: the shipped one)")
    p.add_argument("--nocs-gt", metavar="DIR",
                   help="NOCS REAL275/CAMERA scene: the release's ground-truth pickles (e.g. gts/real_test), "
                        "to score the run")
    p.add_argument("--nocs-models", metavar="DIR",
                   help="NOCS scene: the release's object models (obj_models/real_test, obj_models/val) for "
                        "the box sizes the pickles lack")
    p.add_argument("--seed", type=int, default=0, metavar="S", help="random seed (0)")
    p.add_argument("--loss", choices=("l2", "huber", "gnc"), default="gnc",
                   help="pose-graph loss: l2, huber, gnc (robust to many outliers; default)")
    p.add_argument("--min-views", type=int, default=1, metavar="N",
                   help="report an object only when N or more views were posed with its class (1: all)")
    p.add_argument("--overwrite", action="store_true", help="replace OUT if it exists")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--view", action="store_true", help="stream the run to a rerun viewer as it goes (extra 'view')")
    p.add_argument("--view-save", metavar="FILE.rrd", help="stream the run into a rerun file as it goes")
    p.set_defaults(func=run)


def build_config(args):
    from mvrope.objects.fusion import FusionConfig
    from mvrope.objects.pose_graph import PoseGraphConfig
    from mvrope.pipeline import RunConfig

    oracles = set(args.oracle)
    try:
        fusion = FusionConfig(pose_graph=PoseGraphConfig(loss=args.loss), min_views=args.min_views)
        return RunConfig(oracle_poses="poses" in oracles, oracle_depth="depth" in oracles,
                         oracle_nocs="nocs" in oracles, masks=args.masks, keyframe_every=args.keyframe_every,
                         seed=args.seed, fusion=fusion, scale=args.scale, slam_profile=args.slam_profile,
                         checkpoint=args.checkpoint)
    except ConfigError as exc:
        raise ConfigError(f"command line: {exc}") from None


def reader_options(args) -> dict:
    """The recording reader's options from the command line (mvrope.io.readers.read_sequence)."""
    options = {"gt_dir": args.nocs_gt, "models_dir": args.nocs_models}
    options = {key: value for key, value in options.items() if value is not None}
    if options:
        from mvrope.io.readers import detect_kind

        if detect_kind(args.sequence) != "nocs":
            raise ConfigError("command line: --nocs-gt and --nocs-models apply to NOCS REAL275/CAMERA scene "
                              f"folders, and {args.sequence} is not one")
    return options


def run(args) -> int:
    viewer, rec = None, None
    if args.view or args.view_save:
        from mvrope.viewer.layout import live_run_blueprint
        from mvrope.viewer.live_run import LiveRunView
        from mvrope.viewer.recording import open_recording

        if args.view_save and not args.view_save.endswith(".rrd"):
            raise ConfigError(f"--view-save {args.view_save}: expected a .rrd file")
        rec = open_recording(Path(args.out).name, save=args.view_save, spawn=args.view,
                             blueprint=live_run_blueprint())
        viewer = LiveRunView(rec)
    print(run_and_report(args.sequence, args.out, build_config(args), overwrite=args.overwrite,
                         no_progress=args.no_progress, reader_options=reader_options(args), viewer=viewer))
    if rec is not None:
        rec.flush()
        rec.disconnect()
    return 0


def run_and_report(sequence_path, out_dir, config, overwrite: bool = False, no_progress: bool = False,
                   reader_options: dict | None = None, viewer=None) -> str:
    """Run the pipeline on a recording with a progress bar, write OUT/ and return its summary line."""
    from mvrope.cli.generate import progress_bar
    from mvrope.run_folder import run_sequence_folder

    outcome = run_sequence_folder(sequence_path, out_dir, config, overwrite=overwrite,
                                  progress=lambda n: progress_bar(n, "run", no_progress),
                                  reader_options=reader_options, viewer=viewer)
    return outcome.summary_line()
