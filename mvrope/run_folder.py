"""One pipeline run on a recording folder, end to end: read it, run the stages, score against its
ground truth, write OUT/ (../shared/CONTRACT.md) atomically. What ``mvrope run`` and ``mvrope
demo`` call."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from mvrope.eval.run_evaluation import RunEvaluation, evaluate_run
from mvrope.types import RunResult

ProgressFactory = Callable[[int], Callable[[int, int], None] | None]
"""Given the number of steps (frames for the SLAM, keyframes with oracle poses), a progress callback."""


@dataclass(frozen=True)
class FolderRun:
    """out_dir : where OUT/ was written; result : the run; evaluation : its scores (metrics.json)."""

    out_dir: Path
    result: RunResult
    evaluation: RunEvaluation

    def summary_line(self) -> str:
        """One line: keyframes, objects, the fused NOCS mAP over the classes present, object errors."""
        m = self.evaluation.metrics
        line = f"{self.out_dir}: {len(self.result.frame_indices)} keyframes, {len(self.result.objects)} objects"
        if not self.result.objects:
            line += " (no object was found: the masks hold no instance, or none registered)"
        mean = m.get("nocs_map", {}).get("mean_present_classes")
        if mean:
            line += (f"; NOCS mAP over the {len(m['nocs_map']['present_classes'])} classes present: "
                     f"iou50 {mean['iou50']:.1f}, 5deg2cm {mean['5deg2cm']:.1f}, 10deg5cm {mean['10deg5cm']:.1f}")
        s = m.get("objects_summary", {})
        if s.get("median_rotation_error_deg") is not None:
            line += (f"; objects {s['n_matched']}/{s['n_gt']} matched, median error "
                     f"{s['median_rotation_error_deg']:.2f} deg / {100 * s['median_translation_error_m']:.2f} cm")
        bound = (m.get("slam") or {}).get("scale_sigma_rel")
        if bound is not None:
            line += f"; IMU scale bound (Cramer-Rao, 1 sigma) {100 * bound:.2f} %"
        lost = (m.get("slam") or {}).get("frames_not_integrated") or []
        if lost:
            line += f"; the SLAM could not integrate {len(lost)} of {m['slam']['n_frames']} frames"
        return line


def run_sequence_folder(sequence_path, out_dir, config, overwrite: bool = False,
                        progress: ProgressFactory | None = None, reader_options: dict | None = None,
                        viewer=None) -> FolderRun:
    """Run the pipeline (``config``: a :class:`mvrope.pipeline.RunConfig`) on the recording at
    ``sequence_path`` (any format :func:`mvrope.io.readers.read_sequence` reads, with its
    ``reader_options``) and write OUT/. ``viewer``: a :class:`mvrope.viewer.live_run.LiveRunView`
    that sees each keyframe as it is fused and the written run at the end."""
    from mvrope.eval.run_report import contact_sheet_positions, keyframe_thumbnails, report_png
    from mvrope.io.readers import read_sequence
    from mvrope.io.run_output import check_output_folder, write_run
    from mvrope.pipeline import check_stages_available, keyframe_frame_indices, run, run_nocs_results

    check_stages_available(config)
    check_output_folder(out_dir, overwrite)
    sequence = read_sequence(sequence_path, **(reader_options or {}))
    n_steps = (len(keyframe_frame_indices(len(sequence), config.keyframe_every)) if config.oracle_poses
               else len(sequence))  # the SLAM reports progress per frame
    if viewer is not None:
        viewer.start(sequence)
    result = run(sequence, config, progress=progress(n_steps) if progress is not None else None,
                 on_keyframe=viewer.keyframe if viewer is not None else None)
    results = run_nocs_results(result)
    evaluation = evaluate_run(result, results)
    images = keyframe_thumbnails(sequence, result, contact_sheet_positions(len(result.frame_indices)))
    png = report_png(result, evaluation, sequence.intrinsics.K, images)
    out = write_run(out_dir, result, results, evaluation.metrics, png, overwrite=overwrite)
    if viewer is not None:
        viewer.finish(out, sequence)
    return FolderRun(out, result, evaluation)
