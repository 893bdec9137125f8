"""The SLAM and the object stages on a realistic colour camera (issue 15), in one run.

One scene (the demo's: the small preset with structured-light depth, a stereo pair and an EuRoC
IMU) is recorded once per camera variant, all variants from the same renders
(``generate_sensor_variants``): the ideal camera; each effect alone on the ideal camera (the D435
preset's value of that effect, everything else off and the photometric chain noiseless); and the
device presets with every effect on. Each recording runs through ``mvrope run`` once per scale
factor (NOCS from the ground truth by default, so that what changes is the camera's effect on
the SLAM, the masks' geometry and the registration). Printed per variant and scale factor: ATE
(mm), the Sim(3) scale error (%), frames the SLAM could not integrate, keyframes, fused NOCS mAP
(IoU50, 5deg2cm, 10deg5cm). Then the issue's bars on the presets (ATE < 1 cm with depth, < 2 cm
with stereo, < 3 cm with the IMU) and the generator's speed, ideal against each preset, each
generated on its own (same scene, --speed-frames frames).

Timings are only a measurement on an otherwise idle machine: the load average is printed.

    python benchmarks/bench_camera.py [--frames 90] [--seed 0] [--scales depth stereo imu]
        [--variants ideal noise ... d435 zed2 phone] [--oracle nocs|none] [--speed-frames 20]
        [--speed-only] [--json FILE] [--keep DIR]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import tempfile
import time
from pathlib import Path

ATE_BARS_MM = {"depth": 10.0, "stereo": 20.0, "imu": 30.0}
"""The issue's bars on the realistic presets (they hold on the ideal camera today)."""

OFF = {"exposure_s": 0.0, "readout_s": 0.0, "focal_error_rel": 0.0, "cx_error_px": 0.0, "cy_error_px": 0.0,
       "time_offset_s": 0.0, "timestamp_jitter_s": 0.0, "vignetting": 0.0, "auto_exposure": False,
       "distortion_model": "none", "distortion_coeffs": ()}
"""Every effect but the photometric chain off."""
NOISELESS = {"full_well_e": 1e9, "read_noise_e": 0.0, "bayer": False, "adc_bits": 16, "jpeg": False}
"""The photometric chain without noise: a billion-electron well, no read noise, mosaic or codec."""


def effect_variants() -> dict[str, dict]:
    """name -> [sensors.camera] table: each D435 effect alone on a noiseless camera."""
    from sim.sensors.camera_model import CAMERA_PRESETS

    d435 = CAMERA_PRESETS["d435"]
    alone = {
        "noise": {},  # the D435's photometric chain: shot and read noise, Bayer, 10-bit ADC, sRGB
        "blur": {"exposure_s": d435.exposure_s},
        "rolling": {"readout_s": d435.readout_s},
        "lens": {"distortion_model": d435.distortion_model, "distortion_coeffs": d435.distortion_coeffs},
        "calibration": {"focal_error_rel": d435.focal_error_rel, "cx_error_px": d435.cx_error_px,
                        "cy_error_px": d435.cy_error_px},
        "clock": {"time_offset_s": d435.time_offset_s, "timestamp_jitter_s": d435.timestamp_jitter_s},
        "exposure": {"vignetting": d435.vignetting, "auto_exposure": True},
    }
    out = {}
    for name, effect in alone.items():
        photometric = {} if name == "noise" else NOISELESS
        out[name] = {"model": "d435", **OFF, **photometric, **effect}
    return out


def variants() -> dict[str, dict]:
    """Every variant: ideal, the effects alone, the presets whole."""
    return {"ideal": {"model": "ideal"}, **effect_variants(),
            **{name: {"model": name} for name in ("d435", "zed2", "phone")}}


def with_camera(config, table: dict):
    from sim.sensors.config import CameraTable

    return config.replace(sensors=dataclasses.replace(config.sensors, camera=CameraTable(**table)))


def run_record(run) -> dict:
    from mvrope.noise_sweep import point_metrics

    m = run.evaluation.metrics
    slam = m.get("slam") or {}
    nocs = (m.get("nocs_map") or {}).get("mean_present_classes") or {}
    return {"ate_mm": 1000 * m["trajectory"]["ate_rmse_m"] if "trajectory" in m else None,
            "scale_error_pct": point_metrics(run)["scale_error_pct"],
            "frames_not_integrated": len(slam.get("frames_not_integrated") or []),
            "n_keyframes": m["n_keyframes"], "iou50": nocs.get("iou50"), "5deg2cm": nocs.get("5deg2cm"),
            "10deg5cm": nocs.get("10deg5cm")}


def fmt(value, spec: str) -> str:
    return "-" if value is None else format(value, spec)


def table(report: dict) -> str:
    lines = [f"{'camera':<12} {'scale':<7} {'ATE mm':>8} {'scale %':>8} {'lost':>5} {'KF':>4} "
             f"{'IoU50':>6} {'5d2cm':>6} {'10d5cm':>6}"]
    for name, by_scale in report["runs"].items():
        for scale, r in by_scale.items():
            if "error" in r:
                lines.append(f"{name:<12} {scale:<7} FAILED: {r['error']}")
                continue
            lines.append(f"{name:<12} {scale:<7} {fmt(r['ate_mm'], '8.2f')} {fmt(r['scale_error_pct'], '8.2f')} "
                         f"{r['frames_not_integrated']:>5} {r['n_keyframes']:>4} {fmt(r['iou50'], '6.1f')} "
                         f"{fmt(r['5deg2cm'], '6.1f')} {fmt(r['10deg5cm'], '6.1f')}")
    return "\n".join(lines)


def checks(report: dict) -> list[tuple[str, bool]]:
    out = []
    for name in ("d435", "zed2", "phone"):
        for scale, bar in ATE_BARS_MM.items():
            r = report["runs"].get(name, {}).get(scale)
            if r is None:
                continue
            ate = r.get("ate_mm")
            holds = ate is not None and ate < bar and r.get("frames_not_integrated", 1) == 0
            out.append((f"{name}, {scale}: ATE {fmt(ate, '.2f')} mm < {bar:g} mm with every frame integrated", holds))
    return out


def generator_speed(config, names: list[str], frames: int, root: Path) -> dict:
    """Frames/s of the generator for each camera, each generated on its own."""
    from sim.generator import generate_sequence

    short = config.replace(frames=frames)
    out = {}
    for name in names:
        t0 = time.perf_counter()
        generate_sequence(with_camera(short, variants()[name]), root / f"speed-{name}", overwrite=True)
        out[name] = frames / (time.perf_counter() - t0)
        print(f"  generator, {name}: {out[name]:.2f} frames/s", flush=True)
    return out


def main() -> None:
    from mvrope.demo import demo_mask_source, demo_scene
    from mvrope.errors import MvropeError
    from mvrope.pipeline import SCALE_SOURCES, RunConfig
    from mvrope.run_folder import run_sequence_folder
    from sim.generator import generate_sensor_variants

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=90, help="frames of the scene (90)")
    parser.add_argument("--seed", type=int, default=0, help="scene seed (0)")
    parser.add_argument("--scales", nargs="+", default=list(SCALE_SOURCES), choices=SCALE_SOURCES)
    parser.add_argument("--variants", nargs="+", default=list(variants()), choices=list(variants()))
    parser.add_argument("--oracle", default="nocs", choices=("nocs", "none"),
                        help="nocs: NOCS maps and masks from the ground truth (default); none: the shipped predictor")
    parser.add_argument("--speed-frames", type=int, default=20, help="frames per generator timing (20; 0 skips)")
    parser.add_argument("--speed-only", action="store_true", help="only the generator's speed")
    parser.add_argument("--json", help="also write the figures to this JSON file")
    parser.add_argument("--keep", help="keep the sequences and runs in this folder (default: a temporary one)")
    args = parser.parse_args()
    print(f"machine: {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f} at start; demo scene seed "
          f"{args.seed}, {args.frames} frames; oracle {args.oracle}", flush=True)
    t_start = time.perf_counter()
    base = demo_scene(args.frames, args.seed)
    report = {"frames": args.frames, "seed": args.seed, "oracle": args.oracle, "variants": {}, "runs": {}}
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(args.keep) if args.keep else Path(tmp)
        root.mkdir(parents=True, exist_ok=True)
        tables = {name: variants()[name] for name in args.variants}
        if args.speed_only:
            tables = {}
        t0 = time.perf_counter()
        if tables:
            generate_sensor_variants([with_camera(base, t) for t in tables.values()],
                                     [root / "sequences" / name for name in tables], overwrite=True)
            print(f"  generated {len(tables)} variants of {args.frames} frames in {time.perf_counter() - t0:.0f} s",
                  flush=True)
        report["variants"] = {name: {k: list(v) if isinstance(v, tuple) else v for k, v in t.items()}
                              for name, t in tables.items()}
        for name in tables:
            report["runs"][name] = {}
            for scale in args.scales:
                config = RunConfig(scale=scale, seed=args.seed, oracle_nocs=args.oracle == "nocs",
                                   masks="gt" if args.oracle == "nocs" else demo_mask_source(None))
                t0 = time.perf_counter()
                try:
                    run = run_sequence_folder(root / "sequences" / name, root / "runs" / f"{name}-{scale}", config,
                                              overwrite=True)
                except MvropeError as exc:
                    report["runs"][name][scale] = {"error": str(exc)}
                    print(f"  {name}, {scale}: FAILED: {exc}", flush=True)
                    continue
                record = run_record(run)
                record["wall_s"] = time.perf_counter() - t0
                report["runs"][name][scale] = record
                print(f"  {name}, {scale}: ATE {fmt(record['ate_mm'], '.2f')} mm, scale error "
                      f"{fmt(record['scale_error_pct'], '.2f')} %, {record['frames_not_integrated']} frames lost, "
                      f"10deg5cm {fmt(record['10deg5cm'], '.1f')} ({record['wall_s']:.0f} s)", flush=True)
        if args.speed_frames > 0:
            presets = ["ideal", *(n for n in ("d435", "zed2", "phone") if n in args.variants)]
            report["generator_frames_per_s"] = generator_speed(base, presets, args.speed_frames, root)
    print(f"\ncamera variants on the demo scene (seed {args.seed}, {args.frames} frames, oracle {args.oracle}):")
    print(table(report))
    report["checks"] = [{"claim": c, "holds": h} for c, h in checks(report)]
    if report["checks"]:
        print("\nchecks:")
        for c in report["checks"]:
            print(f"  [{'ok' if c['holds'] else 'FAIL'}] {c['claim']}")
    if "generator_frames_per_s" in report:
        speeds = report["generator_frames_per_s"]
        print("\ngenerator (frames/s, each camera on its own): " + ", ".join(
            f"{n} {v:.2f} ({v / speeds['ideal']:.2f}x ideal)" for n, v in speeds.items()))
    report["load_average_end"] = os.getloadavg()[0]
    print(f"\nwall {time.perf_counter() - t_start:.0f} s; load average at the end {report['load_average_end']:.2f}")
    if args.json:
        from mvrope.io.atomic import write_text_atomic

        write_text_atomic(args.json, json.dumps(report, indent=1, default=float))


if __name__ == "__main__":
    main()
