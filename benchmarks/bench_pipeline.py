"""The whole pipeline's figures (issue 13), in the MV-ROPE paper's table layout.

Held-out generated scenes (the cluttered preset by default; 5 seeds of 300 frames; every scene's
shapes are drawn from the generator's own streams, never the training set's), each recorded once
with every scale factor's sensor (structured-light depth, a stereo pair, an EuRoC IMU), then
``mvrope run`` with no oracle (SLAM, masks, NOCS predictor, registration, pose graph) once per
scale factor. Printed:

1. NOCS mAP (%) pooled over every keyframe of every scene, fused (the pose graph's objects seen
   from each keyframe) and single view (each keyframe's own registration), one row per scale
   factor, with the ATE, the keyframe rate and the IMU's scale error against its Cramer-Rao bound;
2. the checks: fused beats single view on every metric; stereo and IMU within 5 points of depth on
   IoU50 and 10deg5cm; the goals with depth (IoU50 >= 95, 5deg2cm >= 45, 10deg5cm >= 85); the
   IMU scale criterion (|error| <= 3 sigma, and < 1 % where sigma < 0.33 %);
3. end-to-end speed per scale factor: keyframes/s, frames/s and seconds per keyframe of every stage.

Timings are only a measurement on an otherwise idle machine: the load average is printed at the
start and the end.

    python benchmarks/bench_pipeline.py [--preset cluttered] [--seeds 5] [--first-seed 9300]
        [--frames 300] [--scales depth stereo imu] [--masks auto] [--checkpoint CKPT] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
import tomllib
from pathlib import Path

import numpy as np

from mvrope.eval.nocs_eval import TABLE_KEYS
from mvrope.slam.imu_scale_bound import imu_scale_criterion

GOALS_DEPTH = {"iou50": 95.0, "5deg2cm": 45.0, "10deg5cm": 85.0}
PAPER_REAL275 = {"iou50": 93.6, "5deg2cm": 31.4, "10deg5cm": 73.7}
"""The MV-ROPE paper's REAL275 row (depth scale), which the goals are set above."""
WITHIN_POINTS = 5.0
WITHIN_KEYS = ("iou50", "10deg5cm")
SENSORS = {"depth": "structure", "stereo": True, "imu": "euroc"}
"""Every scale factor's sensor in one recording, as the demo records it."""


def scene_dict(preset: str, seed: int, frames: int) -> dict:
    """The preset at ``frames`` frames (its own angular rate kept) with every scale factor's sensor."""
    from sim.config import PRESET_DIR

    d = tomllib.loads((PRESET_DIR / f"{preset}.toml").read_text())
    rate = d["camera"].get("sweep_deg", 90.0) / d.get("frames", 120)
    d.update(frames=frames, seed=seed)
    d["camera"]["sweep_deg"] = rate * frames
    d["sensors"] = dict(SENSORS)
    return d


def generate_scenes(preset: str, first_seed: int, n: int, frames: int, root: Path) -> list[tuple[int, Path]]:
    """``n`` sequences under ``root``; a seed whose objects do not fit the table is skipped."""
    from mvrope.errors import ConfigError
    from sim.config import scene_config_from_dict
    from sim.generator import generate_sequence

    scenes, seed = [], first_seed
    while len(scenes) < n:
        out = root / f"seed{seed}"
        t0 = time.perf_counter()
        try:
            summary = generate_sequence(scene_config_from_dict(scene_dict(preset, seed, frames)), out)
        except ConfigError as exc:
            print(f"  seed {seed} skipped: {exc}", flush=True)
        else:
            print(f"  generated seed {seed} in {time.perf_counter() - t0:.0f} s: {summary.describe()}", flush=True)
            scenes.append((seed, out))
        seed += 1
    return scenes


def run_record(seed: int, run) -> dict:
    """What the report keeps of one run."""
    from mvrope.noise_sweep import point_metrics

    m = run.evaluation.metrics
    slam = m.get("slam") or {}
    bound = slam.get("scale_sigma_rel")
    return {"seed": seed, "n_frames": slam.get("n_frames"), "n_keyframes": m["n_keyframes"],
            "n_objects": m["n_objects"], "timings_s": m["timings_s"], "slam_timings_s": slam.get("timings_s", {}),
            "ate_mm": 1000 * m["trajectory"]["ate_rmse_m"] if "trajectory" in m else None,
            "scale_error_pct": point_metrics(run)["scale_error_pct"],  # |Sim(3) scale - 1| (%)
            "scale_bound_pct": None if bound is None else 100 * bound,
            "frames_not_integrated": len(slam.get("frames_not_integrated") or []),
            "objects_summary": m.get("objects_summary")}


def pooled(results) -> dict:
    from mvrope.eval.nocs_eval import evaluate_nocs
    from mvrope.eval.run_evaluation import nocs_map_summary

    if not results:  # every run of the scale factor failed
        return {"mean_present_classes": None, "present_classes": [], "n_images": 0}
    return nocs_map_summary(evaluate_nocs(results))


def paper_rows(report: dict) -> str:
    from mvrope.eval.paper_table import paper_table

    rows, extra = [], []
    for kind, key in (("fused", "fused"), ("single view", "single_view")):
        for scale, entry in report["scales"].items():
            rows.append((f"{kind}, {scale}", entry[key]["mean_present_classes"]))
            if kind != "fused":
                extra.append(("", "", ""))
                continue
            ates = [r["ate_mm"] for r in entry["runs"] if r["ate_mm"] is not None]
            errors = [r["scale_error_pct"] for r in entry["runs"] if r["scale_bound_pct"] is not None]
            extra.append((f"{np.mean(ates):.2f}" if ates else "n/a", f"{entry['speed']['keyframes_per_s']:.2f}",
                          f"{np.max(errors):.2f}" if errors else ""))
    rows.append(("MV-ROPE paper, REAL275", PAPER_REAL275))
    extra.append(("", "", ""))
    return paper_table(rows, ("ATE (mm)", "keyframe/s", "|scale err| % (max)"), extra)


def checks(report: dict) -> list[tuple[str, bool]]:
    """(statement, holds) for each of the issue's claims."""
    out = []
    scales = report["scales"]
    for scale, entry in scales.items():
        if entry["failures"]:
            out.append((f"{scale}: every run completes ({len(entry['failures'])} failed: "
                        f"seeds {', '.join(str(f['seed']) for f in entry['failures'])})", False))
        if entry["fused"]["mean_present_classes"] is None:
            continue
        f, s = entry["fused"]["mean_present_classes"], entry["single_view"]["mean_present_classes"]
        worse = [k for k in TABLE_KEYS if f[k] < s[k] or f[k] == s[k] < 100.0]  # a tie at 100 leaves no room
        out.append((f"{scale}: fused beats single view on every metric (or both at 100)"
                    + (f" (not on {', '.join(worse)})" if worse else ""), not worse))
    if "depth" in scales and scales["depth"]["fused"]["mean_present_classes"] is not None:
        depth = scales["depth"]["fused"]["mean_present_classes"]
        for scale in ("stereo", "imu"):
            if scale in scales:
                mine = scales[scale]["fused"]["mean_present_classes"]
                if mine is None:
                    continue  # its failures are listed above
                gaps = {k: depth[k] - mine[k] for k in WITHIN_KEYS}
                out.append((f"{scale} within {WITHIN_POINTS:.0f} points of depth on {', '.join(WITHIN_KEYS)}: "
                            + ", ".join(f"{k} {v:+.1f}" for k, v in gaps.items()),
                            all(v <= WITHIN_POINTS for v in gaps.values())))
        for k, goal in GOALS_DEPTH.items():
            out.append((f"depth {k} >= {goal:.0f} (now {depth[k]:.1f})", depth[k] >= goal))
    if "imu" in scales:
        for r in scales["imu"]["runs"]:
            err, bound = r["scale_error_pct"], r["scale_bound_pct"]
            if err is None or bound is None:
                out.append((f"imu seed {r['seed']}: no scale bound or no truth", False))
                continue
            holds, statement = imu_scale_criterion(err / 100, bound / 100)
            out.append((f"imu seed {r['seed']}: {statement}", holds))
    return out


def speed(runs: list[dict]) -> dict:
    """Totals over the runs of one scale factor: keyframes/s, frames/s, seconds per keyframe by stage."""
    keyframes = sum(r["n_keyframes"] for r in runs)
    frames = sum(r["n_frames"] or 0 for r in runs)
    stages: dict[str, float] = {}
    for r in runs:
        for name, seconds in r["timings_s"].items():
            stages[name] = stages.get(name, 0.0) + seconds
        for name, seconds in r["slam_timings_s"].items():
            stages[f"slam.{name}"] = stages.get(f"slam.{name}", 0.0) + seconds
    total = stages.get("total", 0.0)
    return {"keyframes": keyframes, "frames": frames, "seconds": total,
            "keyframes_per_s": keyframes / total if total else 0.0, "frames_per_s": frames / total if total else 0.0,
            "seconds_per_keyframe": {name: s / keyframes for name, s in stages.items()} if keyframes else {}}


def speed_table(report: dict) -> str:
    scales = list(report["scales"])
    names = list(dict.fromkeys(n for s in scales for n in report["scales"][s]["speed"]["seconds_per_keyframe"]))
    lines = [f"{'ms per keyframe':<26}" + "".join(f"{s:>10}" for s in scales)]
    for name in names:
        cells = [report["scales"][s]["speed"]["seconds_per_keyframe"].get(name) for s in scales]
        lines.append(f"{name:<26}" + "".join(f"{1000 * c:>10.0f}" if c is not None else f"{'':>10}" for c in cells))
    for key in ("keyframes_per_s", "frames_per_s"):
        lines.append(f"{key:<26}" + "".join(f"{report['scales'][s]['speed'][key]:>10.2f}" for s in scales))
    return "\n".join(lines)


def main() -> None:
    from mvrope.demo import demo_mask_source
    from mvrope.errors import MvropeError
    from mvrope.eval.run_evaluation import single_view_nocs_results
    from mvrope.pipeline import SCALE_SOURCES, RunConfig, run_nocs_results
    from mvrope.run_folder import run_sequence_folder

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="cluttered", help="scene preset (cluttered)")
    parser.add_argument("--seeds", type=int, default=5, help="scenes (5)")
    parser.add_argument("--first-seed", type=int, default=9300, help="first scene seed (9300)")
    parser.add_argument("--frames", type=int, default=300, help="frames per scene (300)")
    parser.add_argument("--scales", nargs="+", default=list(SCALE_SOURCES), choices=SCALE_SOURCES)
    parser.add_argument("--masks", default="auto",
                        help="auto (the checkpoint's segmentation head where it has one, else the scenes' "
                             "masks), gt or predicted")
    parser.add_argument("--checkpoint", help="NOCS predictor checkpoint (default: the shipped one)")
    parser.add_argument("--json", help="also write the figures to this JSON file")
    parser.add_argument("--keep", help="keep the sequences and runs in this folder (default: a temporary one)")
    args = parser.parse_args()
    masks = demo_mask_source(args.checkpoint) if args.masks == "auto" else args.masks
    print(f"machine: {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f} at start; preset {args.preset}, "
          f"{args.seeds} seeds from {args.first_seed}, {args.frames} frames; masks {masks}", flush=True)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(args.keep) if args.keep else Path(tmp)
        root.mkdir(parents=True, exist_ok=True)
        scenes = generate_scenes(args.preset, args.first_seed, args.seeds, args.frames, root / "sequences")
        report = {"preset": args.preset, "frames": args.frames, "masks": masks, "checkpoint": args.checkpoint,
                  "seeds": [s for s, _ in scenes], "scales": {}}
        for scale in args.scales:
            fused, single, runs, failures = [], [], [], []
            for seed, seq in scenes:
                config = RunConfig(scale=scale, seed=seed, checkpoint=args.checkpoint, masks=masks)
                try:
                    run = run_sequence_folder(seq, root / "runs" / f"{scale}-seed{seed}", config, overwrite=True)
                except MvropeError as exc:  # a run that fails counts against its scale factor's checks
                    print(f"  {scale}, seed {seed}: FAILED: {exc}", flush=True)
                    failures.append({"seed": seed, "error": str(exc)})
                    continue
                fused += run_nocs_results(run.result)
                single += single_view_nocs_results(run.result)
                runs.append(run_record(seed, run))
                print(f"  {scale}, seed {seed}: {run.summary_line()}", flush=True)
            report["scales"][scale] = {"fused": pooled(fused), "single_view": pooled(single), "runs": runs,
                                       "failures": failures, "speed": speed(runs)}
    entry = next(iter(report["scales"].values()))
    classes = entry["fused"]["present_classes"]
    print(f"\nNOCS mAP (%) over {entry['fused']['n_images']} keyframes of {len(scenes)} scenes, mean over the "
          f"{len(classes)} classes present ({', '.join(classes)}); {masks} masks")
    print(paper_rows(report))
    print("\nchecks:")
    report["checks"] = [{"claim": claim, "holds": holds} for claim, holds in checks(report)]
    for c in report["checks"]:
        print(f"  [{'ok' if c['holds'] else 'FAIL'}] {c['claim']}")
    print("\nend-to-end speed (all scenes):")
    print(speed_table(report))
    report["load_average_end"] = os.getloadavg()[0]
    print(f"\nwall {time.perf_counter() - t0:.0f} s; load average at the end {report['load_average_end']:.2f}")
    if args.json:
        from mvrope.io.atomic import write_text_atomic

        write_text_atomic(args.json, json.dumps(report, indent=1, default=float))


if __name__ == "__main__":
    main()
