"""``mvrope ablate``: one sequence per value of a sensor parameter, same scene and trajectory."""

from __future__ import annotations

from mvrope.cli.generate import add_scene_options, load_config, progress_bar


def register(sub) -> None:
    p = sub.add_parser("ablate", help="sweep a sensor parameter: one sequence per value, same scene and trajectory")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (one sequence folder per value)")
    p.add_argument("--param", required=True, metavar="NAME",
                   help="depth.<key> (e.g. depth.noise_scale), imu.<key> (e.g. imu.accel_noise_density), "
                        "camera.<key> (e.g. camera.read_noise_e, camera.distortion_coeffs) or stereo.baseline_m")
    p.add_argument("--values", required=True, metavar="V1,V2,...", help="comma-separated values: numbers, true/false, words (radtan), "
                                                  "lists ([0.1,-0.2,0,0],[0,0,0,0])")
    add_scene_options(p)
    p.set_defaults(func=run)


def run(args) -> int:
    from sim.ablation import parse_values, run_ablation

    config = load_config(args)
    values = parse_values(args.values)
    summary = run_ablation(config, args.out, args.param, values, overwrite=args.overwrite,
                           progress=progress_bar(config.frames, "ablate", args.no_progress))
    print(summary.describe())
    return 0
