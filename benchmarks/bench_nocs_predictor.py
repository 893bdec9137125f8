"""The NOCS predictor's figures (issue 12): single-view NOCS mAP on held-out generated views, the
fused multi-view mAP on generated sequences, and the inference time per keyframe.

1. Single view: every view of the test split of a CAMERA-style set (other scene seeds and other
   object instances than training; ground-truth masks; ideal depth): NOCS from the predictor,
   RANSAC-Umeyama on the depth, the project's NOCS mAP, all seven metrics and per category.
   Baseline in the same run: the ground-truth NOCS maps through the same registration (the
   ceiling the predictor is measured against).
2. Fused: ``mvrope run --oracle poses`` (ground-truth camera poses, the sequence's structured-light
   depth, the predictor's NOCS) on generated small-preset sequences (held-out seeds and shapes),
   the fused objects' mAP over the keyframes against the same keyframes' single-view poses.
3. Time of ``NocsPredictor.predict`` per 640x480 view (median over views with 6 objects or more,
   one ROI batch per view), on this CPU. Say whether anything else was running.

    python benchmarks/bench_nocs_predictor.py [--checkpoint CKPT] [--test build/nocs-camera/test]
        [--sequences 4] [--frames 60]
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from mvrope.eval.nocs_eval import TABLE_KEYS, evaluate_nocs
from mvrope.objects.nocs_predictor import NocsPredictor
from mvrope.types import CATEGORIES
from training.nocs_dataset import find_views
from training.nocs_evaluation import score_view

GOALS_SINGLE = {"iou50": 85.0, "5deg5cm": 45.0, "10deg5cm": 65.0}
GOALS_FUSED = {"5deg5cm": 60.0, "10deg5cm": 80.0}
GOAL_MS = 100.0


def summarise(evaluation) -> dict:
    """The evaluation's summary plus the mean over the classes present (the official mean counts
    an absent class as 0) and the ground-truth count per class."""
    summary = evaluation.summary()
    present = [name for name, n in zip(CATEGORIES, evaluation.n_gt) if n]
    summary["mean_present"] = {k: float(np.mean([summary["per_class"][c][k] for c in present]))
                               for k in TABLE_KEYS} if present else {}
    summary["n_gt"] = {name: int(n) for name, n in zip(CATEGORIES, evaluation.n_gt)}
    return summary


def table(title: str, summary: dict) -> str:
    lines = [title, f"{'class':<14} {'n_gt':>5} " + " ".join(f"{k:>8}" for k in TABLE_KEYS)]
    for name in CATEGORIES:
        row = summary["per_class"][name]
        lines.append(f"{name:<14} {summary['n_gt'][name]:>5} " + " ".join(f"{row[k]:>8.1f}" for k in TABLE_KEYS))
    lines.append(f"{'mean':<14} {sum(summary['n_gt'].values()):>5} "
                 + " ".join(f"{summary['mean'][k]:>8.1f}" for k in TABLE_KEYS))
    if summary["mean_present"] and min(summary["n_gt"].values()) == 0:
        lines.append(f"{'mean (present)':<14} {'':>5} " + " ".join(f"{summary['mean_present'][k]:>8.1f}" for k in TABLE_KEYS))
    return "\n".join(lines)


def single_view(predictor: NocsPredictor, test_dir: Path, max_views: int | None) -> tuple[dict, dict, list]:
    views = [v for v in find_views(test_dir) if v.path("gt.pkl").is_file()]
    views = views[:max_views] if max_views else views
    rng_p, rng_g = np.random.default_rng(0), np.random.default_rng(0)
    pred, gt, times = [], [], []
    for n, view in enumerate(views, start=1):
        scored = score_view(view, predictor, rng_p)
        pred.append(scored.result)
        times.append((len(scored.result.gt_class_ids), scored.predict_s))
        gt.append(score_view(view, None, rng_g).result)
        if n % 50 == 0:
            print(f"  {n}/{len(views)} views", flush=True)
    return summarise(evaluate_nocs(pred)), summarise(evaluate_nocs(gt)), times


def time_predictions(predictor: NocsPredictor, test_dir: Path, n_views: int = 60) -> list[float]:
    """Seconds of ``predict`` on test views with 6 objects or more, one after another."""
    from mvrope.io.readers.nocs_dataset import read_nocs_mask, read_nocs_meta
    from training.nocs_dataset import read_color

    times = []
    for view in find_views(test_dir):
        mask = read_nocs_mask(view.path("mask.png"))
        rows = [r for r in read_nocs_meta(view.path("meta.txt")) if r.class_id and (mask == r.inst_id).any()]
        if len(rows) < 6:
            continue
        color = read_color(view.path("color.png"))
        t0 = time.perf_counter()
        predictor.predict(color, mask, [r.inst_id for r in rows], [r.class_id for r in rows])
        times.append(time.perf_counter() - t0)
        if len(times) == n_views:
            break
    return times


def fused_sequences(checkpoint: str | None, n_sequences: int, frames: int) -> tuple[dict, dict]:
    import tomllib

    from mvrope.io.readers import read_sequence
    from mvrope.eval.run_evaluation import single_view_nocs_results
    from mvrope.pipeline import RunConfig, run, run_nocs_results
    from sim.config import PRESET_DIR, scene_config_from_dict
    from sim.generator import generate_sequence

    from mvrope.errors import ConfigError

    fused, single = [], []
    config = RunConfig(oracle_poses=True, keyframe_every=5, checkpoint=checkpoint)
    seeds = iter(range(9100, 9200))  # held-out seeds: shapes drawn from their own streams
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(n_sequences):
            out = Path(tmp) / f"seq{i}"
            while True:
                d = tomllib.loads((PRESET_DIR / "small.toml").read_text())
                d.update(frames=frames, seed=next(seeds))
                d["sensors"] = {"depth": "structure"}
                try:
                    generate_sequence(scene_config_from_dict(d), out)
                    break
                except ConfigError as exc:  # a draw whose objects do not fit the table: the next seed
                    print(f"  seed {d['seed']} skipped: {exc}")
            result = run(read_sequence(out), config)
            fused += run_nocs_results(result)
            single += single_view_nocs_results(result)
            print(f"  sequence {i + 1}/{n_sequences} (seed {d['seed']}): {len(result.frame_indices)} keyframes, "
                  f"{len(result.objects)} objects", flush=True)
    return summarise(evaluate_nocs(fused)), summarise(evaluate_nocs(single))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", help="predictor checkpoint (default: the shipped one)")
    parser.add_argument("--test", default="build/nocs-camera/test", help="held-out views (NOCS layout)")
    parser.add_argument("--max-views", type=int, help="score at most this many test views")
    parser.add_argument("--sequences", type=int, default=6, help="generated sequences for the fused figure (0: skip)")
    parser.add_argument("--frames", type=int, default=60, help="frames per sequence (every 5th a keyframe)")
    parser.add_argument("--json", help="also write the figures to this JSON file (for training.ship --scores)")
    args = parser.parse_args()
    print(f"machine: {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f} at start")
    predictor = NocsPredictor.load(args.checkpoint)
    print(f"checkpoint: {predictor.source}; trained {predictor.info.get('steps')} steps on "
          f"{predictor.info.get('n_train_views')} views; network {predictor.config}")
    t0 = time.perf_counter()
    pred, ceiling, times = single_view(predictor, Path(args.test), args.max_views)
    print(table(f"\nsingle view, predictor ({len(times)} test views)", pred))
    print(table("\nsingle view, ground-truth NOCS through the same registration (ceiling)", ceiling))
    print("goals: " + ", ".join(f"{k} >= {v:.0f} (now {pred['mean'][k]:.1f})" for k, v in GOALS_SINGLE.items()))
    report = {"single_view": pred, "single_view_gt_nocs": ceiling, "n_test_views": len(times),
              "test_dir": str(args.test)}
    six = [t for n, t in times if n >= 6]
    sample = six or [t for _, t in times]
    alone = time_predictions(predictor, Path(args.test))
    print(f"\ninference per 640x480 view with 6 or more objects (goal < {GOAL_MS:.0f} ms): median "
          f"{1000 * np.median(alone):.0f} ms, p90 {1000 * np.percentile(alone, 90):.0f} ms, predictions back to "
          f"back ({len(alone)} views); {1000 * np.median(sample):.0f} ms inside the scoring loop above, where "
          f"each follows a registration (numpy's and torch's thread pools then share the two cores); "
          f"load average now {os.getloadavg()[0]:.2f}")
    report["inference_ms"] = 1000 * float(np.median(alone))
    report["inference_ms_after_registration"] = 1000 * float(np.median(sample))
    if args.sequences:
        fused, single = fused_sequences(args.checkpoint, args.sequences, args.frames)
        print(table("\nfused over keyframes (GT poses, structured-light depth)", fused))
        print(table("\nsame keyframes, single view", single))
        report.update(fused=fused, fused_single_view=single, n_sequences=args.sequences)
        better = [k for k in TABLE_KEYS if fused["mean"][k] > single["mean"][k]]
        print(f"fused better than single view on {len(better)}/7 metrics; goals: "
              + ", ".join(f"{k} >= {v:.0f} (now {fused['mean'][k]:.1f})" for k, v in GOALS_FUSED.items()))
    print(f"\nwall {time.perf_counter() - t0:.0f} s; load average at the end {os.getloadavg()[0]:.2f}")
    if args.json:
        from mvrope.io.atomic import write_text_atomic

        write_text_atomic(args.json, json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
