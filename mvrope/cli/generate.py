"""``mvrope generate``: write one generated sequence folder."""

from __future__ import annotations

import dataclasses

from mvrope.errors import ConfigError

DEPTH_SENSORS = ("ideal", "structure", "kinect", "zed")
IMU_PRESETS = ("none", "euroc", "tumvi", "ideal")
CAMERA_MODELS = ("ideal", "d435", "zed2", "phone")


def add_scene_options(p) -> None:
    """Scene and sensor options shared by ``generate`` and ``ablate``."""
    add_scene_selection(p)
    p.add_argument("--seed", type=int, help="random seed (overrides the scene's 'seed')")
    p.add_argument("--overwrite", action="store_true", help="replace the output folder if it exists")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def add_scene_selection(p) -> None:
    """The scene and its sensors (also ``dataset make --kind sequences``, which draws its own seeds)."""
    p.add_argument("--scene", default="small", metavar="NAME|FILE.toml",
                   help="a preset name (small, cluttered, approach) or a scene TOML file (default: small)")
    p.add_argument("--frames", type=int, help="number of frames (overrides the scene's 'frames')")
    p.add_argument("--depth-sensor", choices=DEPTH_SENSORS,
                   help="depth sensor model (overrides [sensors] depth; default: ideal)")
    p.add_argument("--imu", choices=IMU_PRESETS, help="IMU preset (overrides [sensors] imu; default: none)")
    p.add_argument("--stereo", action="store_true",
                   help="also write the right camera image NNNN_right.png and T_left_right "
                        "(always on with --depth-sensor zed)")
    p.add_argument("--gt", metavar="flow,normals",
                   help="optional ground truth per frame (overrides [render] ground_truth): flow (KITTI-encoded "
                        "NNNN_flow_fwd.png / _flow_bwd.png), normals (NNNN_normals.png)")
    p.add_argument("--camera", choices=CAMERA_MODELS,
                   help="colour camera sensor model (overrides [sensors.camera] model, keeping its parameter "
                        "overrides; 'ideal' drops them: the rendered image as it is; default: ideal)")


def register(sub) -> None:
    p = sub.add_parser("generate", help="generate a sequence with exact ground truth from a scene config")
    p.add_argument("--out", required=True, metavar="SEQ", help="output sequence folder")
    add_scene_options(p)
    p.set_defaults(func=run)


def load_config(args):
    from sim.config import load_scene_config
    from sim.sensors.config import CameraTable

    config = load_scene_config(args.scene)
    changes = {}
    if args.frames is not None:
        changes["frames"] = args.frames
    if getattr(args, "seed", None) is not None:
        changes["seed"] = args.seed
    sensor_changes = {}
    if args.depth_sensor is not None:
        sensor_changes["depth"] = args.depth_sensor
    if args.imu is not None:
        sensor_changes["imu"] = args.imu
    if args.stereo:
        sensor_changes["stereo"] = True
    if args.camera is not None:
        sensor_changes["camera"] = (CameraTable() if args.camera == "ideal"
                                    else dataclasses.replace(config.sensors.camera, model=args.camera))
    try:
        if getattr(args, "gt", None) is not None:
            wanted = tuple(g.strip() for g in args.gt.split(",") if g.strip())
            changes["render"] = dataclasses.replace(config.render, ground_truth=wanted)
        if sensor_changes:
            changes["sensors"] = dataclasses.replace(config.sensors, **sensor_changes)
        return dataclasses.replace(config, **changes)
    except ConfigError as exc:
        raise ConfigError(f"command line: {exc}") from None


def progress_bar(total: int, desc: str, disable: bool):
    from tqdm import tqdm

    bar = tqdm(total=total, desc=desc, unit="frame", disable=disable, leave=False)

    def update(done: int, _total: int) -> None:
        bar.update(done - bar.n)
        if done == _total:
            bar.close()

    return update


def run(args) -> int:
    from sim.generator import generate_sequence

    config = load_config(args)
    summary = generate_sequence(config, args.out, overwrite=args.overwrite,
                                progress=progress_bar(config.frames, "generate", args.no_progress))
    print(summary.describe())
    return 0
