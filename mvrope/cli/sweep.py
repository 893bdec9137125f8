"""``mvrope sweep``: the sensor-noise ablation report (:mod:`mvrope.noise_sweep`): for each scale
factor, its sensor swept over a preset and the whole pipeline run on every sequence; writes
OUT/sweep.json and OUT/sweep.png (pose accuracy against noise level)."""

from __future__ import annotations

from mvrope.cli.generate import add_scene_options, load_config, progress_bar

KNOBS = (("depth", "--depth-noise", "depth.noise_scale"), ("imu", "--imu-noise", "imu.noise_scale"),
         ("stereo", "--stereo-baseline", "stereo.baseline_m"))


def register(sub) -> None:
    from mvrope.noise_sweep import DEFAULT_VALUES

    p = sub.add_parser("sweep", help="pose accuracy against sensor noise, per scale factor (PNG and JSON)",
                       description=__doc__)
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    for scale, flag, param in KNOBS:
        default = ",".join(map(str, DEFAULT_VALUES[scale]))
        p.add_argument(flag, metavar="V1,V2,...", default=default,
                       help=f"values of {param} for the {scale} factor (default {default}; 'none' skips it)")
    p.add_argument("--oracle-nocs", action="store_true",
                   help="ground-truth NOCS maps instead of the predictor (only the sensor's effect shows)")
    add_scene_options(p)
    p.set_defaults(func=run)


def run(args) -> int:
    from mvrope.noise_sweep import run_noise_sweep
    from sim.ablation import parse_values

    config = load_config(args)
    values = {scale: tuple(parse_values(getattr(args, flag[2:].replace("-", "_"))))
              for scale, flag, _ in KNOBS if getattr(args, flag[2:].replace("-", "_")) != "none"}

    def report(point) -> None:
        m = point.metrics
        fmt = lambda v, f: "n/a" if v is None else format(v, f)  # noqa: E731
        print(f"{point.scale}: {point.parameter} = {point.value:g}: ATE {fmt(m['ate_mm'], '.2f')} mm, "
              f"scale error {fmt(m['scale_error_pct'], '.2f')} %, fused {fmt(m['median_rotation_error_deg'], '.2f')} deg / "
              f"{fmt(m['median_translation_error_cm'], '.2f')} cm, 10deg5cm {fmt(m['nocs_10deg5cm'], '.1f')}", flush=True)

    points = run_noise_sweep(config, args.out, values, oracle_nocs=args.oracle_nocs, overwrite=args.overwrite,
                             progress=lambda n: progress_bar(n, "sweep", args.no_progress), on_point=report)
    print(f"{args.out}: {len(points)} runs; sweep.json, sweep.png")
    return 0
