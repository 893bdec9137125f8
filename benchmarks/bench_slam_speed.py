"""The dense SLAM's speed end to end, per scale factor and per step, against the old settings (issue 17).

One held-out small-preset sequence (orbit, 640x480, --frames, seed --seed) recorded once with every
scale factor's sensor (structured-light depth, a 12 cm stereo pair, a 200 Hz EuRoC IMU). For each
scale factor and SLAM profile (``--profiles``; "reference" is the settings before issue 17: the
1/8 grid and every flow and match at full resolution), ``mvrope run SEQ --scale S --oracle nocs
--slam-profile P`` runs in a child process, as a user runs it. Printed:

1. per scale factor and profile: keyframes, keyframes/s and input frames/s of the whole run (the
   child's wall time, imports and output writing included), the speed-up over "reference", ATE
   (SE(3)-aligned), scale error (Sim(3)), the median error of the output depth on object pixels
   and its coverage, peak resident memory of the child;
2. seconds per keyframe of every SLAM step (per-frame tracking, keyframe-edge flow, stereo
   matching, two-view depth, BA linearisation with the Schur complement, BA solve, BA cost
   evaluation, loop search, output depth, IMU) and of the pipeline's other stages;
3. ``--realtime``: the SLAM fed at the recording's own rate (30 frames/s; frames pre-loaded, a live
   camera's one-frame buffer: mvrope.slam.realtime), the frames it took and dropped, its ATE;
4. ``--memory 300,1000``: peak resident memory of ``mvrope run --scale depth`` on small-preset
   sequences of those lengths at the main sequence's angular rate (longer ones circle the table
   again), and its growth per 100 frames;
5. the checks: >= 5 keyframes/s with every scale factor; ATE under the regression tests' limits
   (depth 1 cm, stereo 2 cm, IMU 3 cm); object depth median under 1 cm.

Timings are a measurement only on an otherwise idle machine: the load average is printed at the
start and the end.

    python benchmarks/bench_slam_speed.py [--frames 150] [--seed 1717] [--scales depth stereo imu]
        [--profiles reference accurate fast] [--realtime] [--memory 300,1000] [--no-runs] [--keep DIR]
        [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path

import numpy as np

GOAL_KEYFRAMES_PER_S = 5.0
ATE_LIMIT_M = {"depth": 0.01, "stereo": 0.02, "imu": 0.03}
"""The regression tests' ATE limits per scale factor (tests/mvrope/test_slam_regression.py)."""
OBJECT_DEPTH_LIMIT_M = 0.01
SENSORS = {"depth": "structure", "stereo": True, "imu": "euroc"}
"""Every scale factor's sensor in one recording (as bench_pipeline.py and the demo record it)."""
SLAM_STEPS = ("track", "flow", "stereo", "two_view_depth", "ba_linearize", "ba_solve", "ba_cost", "loop_search",
              "output_depth", "imu")
PIPELINE_STAGES = ("load", "registration", "association", "pose_graph_incremental", "pose_graph_batch")


def generate(out: Path, frames: int, seed: int, sensors: dict, base_frames: int | None = None) -> Path:
    """The small preset at ``frames`` frames with the given ``[sensors]`` table (kept when
    present). Without ``base_frames`` its 120-degree sweep is stretched over the frames (the same
    path, slower for more frames, as the issue's 150-frame sequence); with it, the sweep keeps the
    angular rate it has at ``base_frames`` (a 1,000-frame run circles the table more than twice,
    so keyframes and loop edges grow with the length)."""
    from sim.config import PRESET_DIR, scene_config_from_dict
    from sim.generator import generate_sequence

    if not (out / "sequence.json").exists():
        d = tomllib.loads((PRESET_DIR / "small.toml").read_text())
        if base_frames is not None:
            d["camera"]["sweep_deg"] = d["camera"]["sweep_deg"] * frames / base_frames
        d.update(frames=frames, seed=seed, sensors=dict(sensors))
        generate_sequence(scene_config_from_dict(d), out)
    return out


def run_child(seq: Path, out: Path, scale: str, profile: str) -> dict:
    """``mvrope run`` in a child process: its metrics.json plus wall time and peak memory."""
    cmd = [sys.executable, "-m", "mvrope.cli", "run", str(seq), "--out", str(out), "--scale", scale, "--oracle",
           "nocs", "--slam-profile", profile, "--no-progress", "--overwrite"]
    t0 = time.perf_counter()
    child = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, usage = os.wait4(child.pid, 0)
    wall = time.perf_counter() - t0
    err = child.stderr.read().decode(errors="replace")
    if os.waitstatus_to_exitcode(status) != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{err[-2000:]}")
    metrics = json.loads((out / "metrics.json").read_text())
    return {"wall_s": wall, "peak_rss_mb": usage.ru_maxrss / 1024.0, "metrics": metrics}


def summarise(run: dict, n_frames: int) -> dict:
    m = run["metrics"]
    slam = m.get("slam") or {}
    depth = slam.get("object_depth_error") or {}
    n_kf = m["n_keyframes"]
    return {"keyframes": n_kf, "frames_lost": len(slam.get("frames_not_integrated", [])),
            "keyframes_per_s": n_kf / run["wall_s"], "frames_per_s": n_frames / run["wall_s"],
            "wall_s": run["wall_s"], "ate_m": m.get("trajectory", {}).get("ate_rmse_m"),
            "scale_error_rel": m.get("trajectory", {}).get("scale_error_rel"),
            "object_depth_median_m": depth.get("median_m"), "object_depth_coverage": depth.get("coverage"),
            "peak_rss_mb": run["peak_rss_mb"], "slam_steps_s": {k: slam.get("timings_s", {}).get(k, 0.0)
                                                              for k in SLAM_STEPS},
            "stages_s": {k: m["timings_s"].get(k, 0.0) for k in PIPELINE_STAGES + ("slam", "total")}}


def fmt(x, scale=1.0, digits=2):
    return "-" if x is None else f"{scale * x:.{digits}f}"


def print_speed_table(rows: dict):
    print("\n| scale | profile | keyframes | lost | keyframes/s | frames/s | speed-up | ATE mm | scale err % "
          "| object depth mm (coverage) | peak MB |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for (scale, profile), r in rows.items():
        ref = rows.get((scale, "reference"))
        speedup = f"{ref['wall_s'] / r['wall_s']:.2f}x" if ref else "-"
        print(f"| {scale} | {profile} | {r['keyframes']} | {r['frames_lost']} | {r['keyframes_per_s']:.2f} | "
              f"{r['frames_per_s']:.1f} | {speedup} | {fmt(r['ate_m'], 1e3)} | {fmt(r['scale_error_rel'], 1e2, 3)} | "
              f"{fmt(r['object_depth_median_m'], 1e3)} ({fmt(r['object_depth_coverage'])}) | {r['peak_rss_mb']:.0f} |")


def print_step_table(rows: dict):
    names = SLAM_STEPS + PIPELINE_STAGES
    print("\nms per keyframe, per step (SLAM steps, then the pipeline's other stages; wall = the child's whole run)")
    print("| scale | profile | " + " | ".join(names) + " | wall |")
    print("|---|---|" + "---|" * (len(names) + 1))
    for (scale, profile), r in rows.items():
        n = max(r["keyframes"], 1)
        values = [r["slam_steps_s"][k] for k in SLAM_STEPS] + [r["stages_s"][k] for k in PIPELINE_STAGES]
        print(f"| {scale} | {profile} | " + " | ".join(f"{1e3 * v / n:.0f}" for v in values)
              + f" | {1e3 * r['wall_s'] / n:.0f} |")


def realtime_report(seq_dir: Path, scale: str, profile: str) -> dict:
    """The SLAM fed at the recording's rate (frames read beforehand); its drops and ATE."""
    from mvrope.eval.trajectory_metrics import trajectory_metrics
    from mvrope.io.readers import read_sequence
    from mvrope.slam.realtime import feed_in_real_time
    from mvrope.slam.slam import FRAME_PARTS, SLAM_PROFILES, add_sequence_frame, slam_for_sequence

    sequence = read_sequence(seq_dir)
    frames = [sequence.frame(i, FRAME_PARTS[scale]) for i in range(len(sequence))]
    slam = slam_for_sequence(sequence, SLAM_PROFILES[profile](), scale=scale)
    stamps = np.array([f.timestamp_s for f in frames])
    live = feed_in_real_time(stamps - stamps[0], lambda n: add_sequence_frame(slam, frames[n], scale, sequence.name))
    result = slam.finish()
    idx = [k.frame_index for k in result.keyframes]
    ate = None  # tracking lost for good: too few keyframes to align
    if len(idx) >= 3:
        ate = trajectory_metrics(sequence.T_world_cam[idx], np.stack([k.T_world_cam for k in result.keyframes]),
                                 "se3").ate_rmse_m
    return {"fed": len(live.fed), "dropped": len(live.dropped), "max_latency_s": live.max_latency_s,
            "keyframes": len(idx), "frames_not_integrated": len(result.events), "ate_m": ate}


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--frames", type=int, default=150)
    p.add_argument("--seed", type=int, default=1717, help="held out: no test or training scene uses it")
    p.add_argument("--scales", nargs="+", default=["depth", "stereo", "imu"], choices=["depth", "stereo", "imu"])
    p.add_argument("--profiles", nargs="+", default=["reference", "accurate", "fast"],
                   choices=["reference", "accurate", "fast"])
    p.add_argument("--realtime", action="store_true", help="also feed the SLAM at the recording's rate")
    p.add_argument("--memory", default="", metavar="N,N", help="sequence lengths for the memory runs, e.g. 300,1000")
    p.add_argument("--no-runs", action="store_true", help="skip the end-to-end runs (only --realtime / --memory)")
    p.add_argument("--keep", metavar="DIR", help="keep the sequences and outputs here (reused when present)")
    p.add_argument("--json", metavar="FILE", help="write every figure here")
    args = p.parse_args()
    root = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="bench_slam_speed_"))
    root.mkdir(parents=True, exist_ok=True)
    print(f"load average at the start: {os.getloadavg()}; {os.cpu_count()} cores; output in {root}")
    seq = generate(root / f"small_{args.frames}_s{args.seed}", args.frames, args.seed, SENSORS)
    rows, report = {}, {"frames": args.frames, "seed": args.seed}
    for scale in args.scales if not args.no_runs else []:
        for profile in args.profiles:
            run = run_child(seq, root / f"out_{scale}_{profile}", scale, profile)
            rows[(scale, profile)] = summarise(run, args.frames)
            r = rows[(scale, profile)]
            print(f"{scale} / {profile}: {r['keyframes']} keyframes, {r['keyframes_per_s']:.2f} keyframes/s, "
                  f"{r['frames_per_s']:.1f} frames/s, ATE {fmt(r['ate_m'], 1e3)} mm", flush=True)
    if rows:
        print_speed_table(rows)
        print_step_table(rows)
    report["runs"] = {f"{s}/{p}": r for (s, p), r in rows.items()}
    if args.realtime:
        report["realtime"] = {}
        print("\nfed at the recording's rate (30 frames/s, frames pre-loaded)")
        print("| scale | profile | frames taken | dropped | not integrated | keyframes | max latency s | ATE mm |")
        print("|---|---|---|---|---|---|---|---|")
        for scale in args.scales:
            for profile in [p for p in args.profiles if p != "reference"]:
                rt = realtime_report(seq, scale, profile)
                report["realtime"][f"{scale}/{profile}"] = rt
                print(f"| {scale} | {profile} | {rt['fed']} | {rt['dropped']} | {rt['frames_not_integrated']} | "
                      f"{rt['keyframes']} | {rt['max_latency_s']:.2f} | {fmt(rt['ate_m'], 1e3)} |", flush=True)
    if args.memory:
        report["memory"] = {}
        lengths = [int(x) for x in args.memory.split(",")]
        print("\npeak resident memory of mvrope run --scale depth (accurate profile)")
        for n in lengths:
            mem_seq = generate(root / f"small_{n}_s{args.seed}_rate{args.frames}", n, args.seed,
                               {"depth": "structure"}, base_frames=args.frames)
            run = run_child(mem_seq, root / f"out_memory_{n}", "depth", "accurate")
            report["memory"][n] = {"peak_rss_mb": run["peak_rss_mb"], "wall_s": run["wall_s"],
                                   "keyframes": run["metrics"]["n_keyframes"]}
            print(f"  {n} frames: {run['peak_rss_mb']:.0f} MB peak, {run['metrics']['n_keyframes']} keyframes, "
                  f"{run['wall_s']:.0f} s", flush=True)
        if len(lengths) >= 2:
            a, b = lengths[0], lengths[-1]
            growth = (report["memory"][b]["peak_rss_mb"] - report["memory"][a]["peak_rss_mb"]) / (b - a) * 100
            print(f"  growth: {growth:.0f} MB per 100 frames between {a} and {b}")
            report["memory_growth_mb_per_100_frames"] = growth
    print("\nchecks")
    checks = {}
    for (scale, profile), r in rows.items():
        if profile == "reference":
            continue
        rate_ok = r["keyframes_per_s"] >= GOAL_KEYFRAMES_PER_S
        checks[f"{scale}/{profile} >= {GOAL_KEYFRAMES_PER_S:g} keyframes/s"] = rate_ok
        checks[f"{scale}/{profile} ATE < {ATE_LIMIT_M[scale] * 100:g} cm"] = (r["ate_m"] or np.inf) < ATE_LIMIT_M[scale]
        depth_m = r["object_depth_median_m"]
        checks[f"{scale}/{profile} object depth < 1 cm"] = depth_m is not None and depth_m < OBJECT_DEPTH_LIMIT_M
    for name, ok in checks.items():
        print(f"  [{'x' if ok else ' '}] {name}")
    report["checks"] = checks
    print(f"load average at the end: {os.getloadavg()}")
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
