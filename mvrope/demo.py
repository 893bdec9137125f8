"""The demo: generate the small tabletop, check its ground truth, run the whole pipeline (SLAM,
instance masks and NOCS from the predictor, registration, pose graph; no oracle) once per scale
factor, and tabulate the results in the MV-ROPE paper's layout, fused and single view. ``mvrope
demo`` prints it. A checkpoint without a segmentation head runs on the sequence's masks instead
(the table's title says which)."""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from mvrope.pipeline import SCALE_SOURCES, RunConfig
from mvrope.run_folder import FolderRun, ProgressFactory, run_sequence_folder

DEMO_FRAMES = 60
DEMO_DEG_PER_FRAME = 1.0
"""The small preset's own rate (a 120 deg orbit over 120 frames), kept for any --frames."""
DEMO_SENSORS = {"depth": "structure", "stereo": True, "imu": "euroc"}
"""Every scale factor's sensor in one recording: structured-light depth, a stereo pair, an EuRoC IMU."""


def demo_scene(frames: int = DEMO_FRAMES, seed: int = 0):
    """The small preset with every sensor, ``frames`` frames at the preset's angular rate."""
    from sim.config import PRESET_DIR, scene_config_from_dict

    d = tomllib.loads((PRESET_DIR / "small.toml").read_text())
    d.update(frames=frames, seed=seed)
    d["camera"]["sweep_deg"] = DEMO_DEG_PER_FRAME * frames
    d["sensors"] = dict(DEMO_SENSORS)
    return scene_config_from_dict(d)


@dataclass(frozen=True)
class DemoReport:
    """sequence_dir; ground_truth_check : one line on the generated ground truth's consistency;
    runs : scale factor -> its run (OUT/run-<scale>/); masks : "predicted" or "gt"."""

    sequence_dir: Path
    ground_truth_check: str
    runs: dict[str, FolderRun]
    masks: str = "predicted"

    def table(self) -> str:
        """The paper's table: fused rows, then single-view rows, one per scale factor (mean over
        the classes present), with the ATE, the keyframe rate and, for the IMU, its scale bound."""
        from mvrope.eval.paper_table import paper_table

        rows, extra = [], []
        for kind, key in (("fused", "nocs_map"), ("single view", "nocs_map_single_view")):
            for scale, run in self.runs.items():
                m = run.evaluation.metrics
                rows.append((f"{kind}, {scale}", m.get(key, {}).get("mean_present_classes")))
                ate = m.get("trajectory", {}).get("ate_rmse_m")
                seconds = m["timings_s"]["total"]
                bound = (m.get("slam") or {}).get("scale_sigma_rel")
                extra.append((f"{1000 * ate:.2f}" if ate is not None else "n/a",
                              f"{m['n_keyframes'] / seconds:.2f}" if kind == "fused" else "",
                              f"{100 * bound:.2f}" if bound is not None and kind == "fused" else ""))
        classes = next(iter(self.runs.values())).evaluation.metrics.get("nocs_map", {}).get("present_classes", [])
        masks = "predicted masks" if self.masks == "predicted" else "ground-truth masks (the checkpoint cannot segment)"
        title = f"NOCS mAP (%), mean over the {len(classes)} classes present ({', '.join(classes)}); {masks}"
        return title + "\n" + paper_table(rows, ("ATE (mm)", "keyframe/s", "scale CRB %"), extra)


def run_demo(out_dir: str | Path, frames: int = DEMO_FRAMES, seed: int = 0,
             scales: tuple[str, ...] = SCALE_SOURCES, checkpoint: str | None = None,
             progress: ProgressFactory | None = None,
             on_run: Callable[[str, FolderRun], None] | None = None) -> DemoReport:
    """Generate OUT/sequence (replaced) and run it into OUT/run-<scale> for each scale factor."""
    from mvrope.eval.sequence_consistency import check_sequence
    from mvrope.io.sequence_folder import SequenceFolder
    from sim.generator import generate_sequence

    out_dir = Path(out_dir)
    config = demo_scene(frames, seed)
    summary = generate_sequence(config, out_dir / "sequence", overwrite=True,
                                progress=progress(config.frames) if progress is not None else None)
    checks = check_sequence(SequenceFolder(summary.out_dir))
    nocs_mm = np.median([c.nocs_median_error_m for c in checks]) * 1000
    rot = np.nanmax([c.rotation_error_deg for c in checks])
    trans_mm = np.nanmax([c.translation_error_m for c in checks]) * 1000
    check_line = (f"{summary.describe()}\nground truth check over {len(checks)} object views: NOCS vs depth "
                  f"median {nocs_mm:.2f} mm, Umeyama from NOCS+depth worst {rot:.3f} deg / {trans_mm:.2f} mm")
    masks = demo_mask_source(checkpoint)
    runs = {}
    for scale in scales:
        run_config = RunConfig(scale=scale, seed=seed, checkpoint=checkpoint, masks=masks)
        runs[scale] = run_sequence_folder(summary.out_dir, out_dir / f"run-{scale}", run_config,
                                          overwrite=True, progress=progress)
        if on_run is not None:
            on_run(scale, runs[scale])
    return DemoReport(summary.out_dir, check_line, runs, masks)


def demo_mask_source(checkpoint: str | None) -> str:
    """"predicted" when the checkpoint (None: the shipped one) has a segmentation head, else "gt"."""
    from mvrope.objects.nocs_checkpoint import load_checkpoint, shipped_checkpoint_path

    net = load_checkpoint(checkpoint if checkpoint is not None else shipped_checkpoint_path()).net
    return "predicted" if net.segmentation_channels else "gt"
