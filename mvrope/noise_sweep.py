"""The sensor-noise ablation report: pose accuracy against noise level, per scale factor.

For each scale factor, the sensor it takes its scale from is swept over a preset (same scene,
trajectory, seed and random streams for every value, :func:`sim.ablation.run_ablation`), and
the whole pipeline runs on every sequence with that factor:

    depth   depth.noise_scale  (structured-light depth; 1 = the sensor model as published)
    imu     imu.noise_scale    (EuRoC's ADIS16448; noise densities and random walks together)
    stereo  stereo.baseline_m  (the pair's baseline: depth error grows as it shrinks; the
                                camera-noise knobs of the realistic-camera issue will join)

Written atomically under OUT: ``<scale>/sequences/`` (the ablation folders), ``<scale>/runs/<value>/``
(each run's OUT), ``sweep.json`` (every point's metrics) and ``sweep.png`` (one panel per metric,
one curve per scale factor against its own knob).
"""

from __future__ import annotations

import dataclasses
import io
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from mvrope.errors import ConfigError
from mvrope.io.atomic import AtomicDirectory
from mvrope.pipeline import SCALE_SOURCES, RunConfig
from mvrope.run_folder import FolderRun, ProgressFactory, run_sequence_folder

SWEPT_PARAMETER = {"depth": "depth.noise_scale", "imu": "imu.noise_scale", "stereo": "stereo.baseline_m"}
"""The knob of each scale factor's own sensor."""
SENSORS = {"depth": {"depth": "structure"}, "imu": {"imu": "euroc"}, "stereo": {"stereo": True}}
"""The sensor each factor needs, added to the preset's."""
DEFAULT_VALUES = {"depth": (0.5, 1.0, 2.0, 4.0), "imu": (0.5, 1.0, 4.0, 16.0), "stereo": (0.03, 0.06, 0.12)}
METRICS = (("ate_mm", "ATE (mm)"), ("scale_error_pct", "|scale error| (%)"),
           ("median_rotation_error_deg", "fused rotation error, median (deg)"),
           ("median_translation_error_cm", "fused translation error, median (cm)"),
           ("nocs_10deg5cm", "NOCS mAP 10°5cm (%)"))


@dataclass(frozen=True)
class SweepPoint:
    """One run of the sweep: the scale factor, its knob's value and the scores (see METRICS)."""

    scale: str
    parameter: str
    value: float
    metrics: dict
    run_dir: str


def point_metrics(run: FolderRun) -> dict:
    """The swept scores of one run (None where the run has no ground truth for them)."""
    from mvrope.eval.trajectory_metrics import trajectory_metrics

    m = run.evaluation.metrics
    result = run.result
    scale_error = None
    if result.T_world_cam_gt is not None and len(result.frame_indices) >= 3:
        try:
            sim3 = trajectory_metrics(result.T_world_cam_gt, result.T_world_cam, "sim3")
            scale_error = 100 * abs(sim3.scale - 1)
        except ValueError:
            pass
    summary = m.get("objects_summary", {})
    ate = m.get("trajectory", {}).get("ate_rmse_m")
    rot, trans = summary.get("median_rotation_error_deg"), summary.get("median_translation_error_m")
    nocs = (m.get("nocs_map", {}).get("mean_present_classes") or {}).get("10deg5cm")
    return {"ate_mm": None if ate is None else 1000 * ate, "scale_error_pct": scale_error,
            "median_rotation_error_deg": rot, "median_translation_error_cm": None if trans is None else 100 * trans,
            "nocs_10deg5cm": nocs, "n_keyframes": m["n_keyframes"],
            "imu_scale_bound_pct": None if not (m.get("slam") or {}).get("scale_sigma_rel")
            else 100 * m["slam"]["scale_sigma_rel"]}


def sweep_png(points: list[SweepPoint], dpi: int = 90) -> bytes:
    """One panel per metric; per scale factor, the metric against its knob's value."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scales = list(dict.fromkeys(p.scale for p in points))
    fig, axes = plt.subplots(len(scales), len(METRICS), figsize=(3.6 * len(METRICS), 3.0 * len(scales)),
                             constrained_layout=True, squeeze=False)
    try:
        for row, scale in enumerate(scales):
            mine = sorted((p for p in points if p.scale == scale), key=lambda p: p.value)
            for col, (key, label) in enumerate(METRICS):
                ax = axes[row, col]
                xs = [p.value for p in mine if p.metrics.get(key) is not None]
                ys = [p.metrics[key] for p in mine if p.metrics.get(key) is not None]
                ax.plot(xs, ys, "o-", color=f"C{row}")
                ax.set_xlabel(f"{mine[0].parameter} ({scale} factor)")
                ax.set_ylabel(label)
                ax.grid(alpha=0.3)
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=dpi)
    finally:
        plt.close(fig)
    return buf.getvalue()


def run_noise_sweep(config, out_dir: str | Path, values: dict[str, tuple[float, ...]] | None = None,
                    oracle_nocs: bool = False, overwrite: bool = False, progress: ProgressFactory | None = None,
                    on_point: Callable[[SweepPoint], None] | None = None) -> list[SweepPoint]:
    """Sweep each scale factor's sensor (``values``: scale factor -> knob values; default
    DEFAULT_VALUES) over the scene ``config`` (a :class:`sim.config.SceneConfig`) and run the
    pipeline on every sequence; ``oracle_nocs`` takes the NOCS maps from the ground truth so
    that only the sensor's effect shows. Returns the points; writes OUT (module docstring)."""
    from sim.ablation import run_ablation, variant_name

    values = dict(DEFAULT_VALUES if values is None else values)
    for scale, vals in values.items():
        if scale not in SCALE_SOURCES:
            raise ConfigError(f"noise sweep: unknown scale factor {scale!r} (one of {', '.join(SCALE_SOURCES)})")
        if not vals:
            raise ConfigError(f"noise sweep: no values for the {scale} factor")
    points: list[SweepPoint] = []
    with AtomicDirectory(out_dir, overwrite=overwrite) as folder:
        for scale, vals in values.items():
            param = SWEPT_PARAMETER[scale]
            sensors = dataclasses.replace(config.sensors, **SENSORS[scale])
            ablation = run_ablation(dataclasses.replace(config, sensors=sensors), folder.path / scale / "sequences",
                                    param, list(vals), progress=progress(config.frames) if progress else None)
            for value in vals:
                name = variant_name(param, value)
                run = run_sequence_folder(ablation.out_dir / name, folder.path / scale / "runs" / name,
                                          RunConfig(scale=scale, oracle_nocs=oracle_nocs, seed=config.seed),
                                          progress=progress)
                point = SweepPoint(scale, param, float(value), point_metrics(run),
                                   str(Path(scale) / "runs" / name))
                points.append(point)
                if on_point is not None:
                    on_point(point)
        report = {"scene": config.source, "seed": config.seed, "frames": config.frames, "oracle_nocs": oracle_nocs,
                  "points": [dataclasses.asdict(p) for p in points]}
        (folder.path / "sweep.json").write_text(json.dumps(report, indent=2) + "\n")
        (folder.path / "sweep.png").write_bytes(sweep_png(points))
        folder.commit()
    return points
