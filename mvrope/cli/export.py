"""``mvrope export SEQ --format tum|euroc|rosbag2 --out DIR``: a sequence folder for other SLAM and
VIO systems (ORB-SLAM3, VINS-Fusion, OpenVINS, DROID-SLAM, Kimera): a TUM RGB-D folder, a EuRoC
MAV folder (ASL layout) or a ROS 2 bag, each with the ground truth its format holds and an
export.json saying what maps to what (:mod:`mvrope.export`)."""

from __future__ import annotations

FORMATS = ("tum", "euroc", "rosbag2")
"""mvrope.export.FORMATS, spelt out so that the command line starts without importing the writers."""


def register(sub) -> None:
    p = sub.add_parser("export", help="write a sequence as TUM RGB-D, EuRoC or a ROS 2 bag for other SLAM/VIO systems",
                       description=__doc__)
    p.add_argument("sequence", metavar="SEQ", help="sequence folder as `mvrope generate` writes it")
    p.add_argument("--format", required=True, choices=FORMATS,
                   help="tum (TUM RGB-D folder), euroc (EuRoC MAV ASL folder; needs an IMU) or rosbag2 (ROS 2 bag)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (the bag's folder for rosbag2)")
    p.add_argument("--overwrite", action="store_true", help="replace DIR if it exists")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def _progress(disable: bool):
    from tqdm import tqdm

    bar = None

    def update(done: int, total: int) -> None:
        nonlocal bar
        if bar is None:
            bar = tqdm(total=total, desc="export", unit="frame", disable=disable, leave=False)
        bar.update(done - bar.n)
        if done == total:
            bar.close()

    return update


def run(args) -> int:
    from mvrope.export import export_sequence

    summary = export_sequence(args.sequence, args.format, args.out, overwrite=args.overwrite,
                              progress=_progress(args.no_progress))
    print(summary.describe())
    return 0
