"""What a pipeline run writes (../shared/CONTRACT.md, "What a pipeline run writes"), atomically.

    OUT/trajectory.txt     keyframe poses T_world_cam, TUM format
    OUT/objects.json       per fused object: id, category, T_world_obj (rigid), scale (metric
                           extents), views, covariance
    OUT/results/NNNN.pkl   per keyframe, named by frame, official NOCS results format (plus
                           "image_path" and "gt_inst_ids": the instance id of each ground-truth row)
    OUT/metrics.json       when ground truth exists
    OUT/report.png         trajectory, per-object errors, AP curves

The folder is built under a temporary name and renamed into place (:class:`AtomicDirectory`):
a failed run leaves nothing at OUT.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Sequence

import numpy as np

from mvrope.errors import InputFileError
from mvrope.io.atomic import AtomicDirectory, write_failure
from mvrope.io.nocs_results import NocsResult, posed_ground_truth, save_results
from mvrope.io.sequence_folder import frame_stem
from mvrope.io.tum import TumTrajectory, write_tum
from mvrope.types import CATEGORIES, ObjectEstimate, RunResult


def check_output_folder(out_dir: str | Path, overwrite: bool) -> None:
    """Fail early (before a long run) where :func:`write_run` would refuse to write."""
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise InputFileError(out_dir, "exists and is not a folder")
    if out_dir.is_dir() and any(out_dir.iterdir()) and not overwrite:
        raise InputFileError(out_dir, "folder exists and is not empty (pass --overwrite to replace it)")


def _json_safe(value):
    """Numbers and arrays as JSON: NaN/inf become null, numpy types plain Python."""
    if isinstance(value, dict):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    if isinstance(value, np.ndarray):
        return _json_safe(value.tolist())
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    return value


def object_record(obj: ObjectEstimate) -> dict:
    """One entry of objects.json."""
    return _json_safe({
        "id": obj.object_id, "class_id": obj.class_id, "category": obj.category,
        "T_world_obj": obj.T_world_obj, "scale": obj.size_m, "diagonal_m": obj.scale_m,
        "nocs_scale": obj.nocs_extents, "symmetric": obj.y_symmetric, "n_views": obj.n_views,
        "n_inlier_views": obj.n_inlier_views, "score": obj.score,
        "covariance": obj.covariance,
        "covariance_coordinates": "gtsam Pose3 local [rot (rad), trans (m)] of T_world_obj, then log scale",
    })


def write_run(out_dir: str | Path, result: RunResult, results: Sequence[NocsResult],
              metrics: dict | None, report_png: bytes | None, overwrite: bool = False) -> Path:
    """Write OUT/ (see the module docstring); returns its final path."""
    if len(results) != len(result.frame_indices):
        raise ValueError(f"{len(results)} NOCS results for {len(result.frame_indices)} keyframes")
    folder = AtomicDirectory(out_dir, overwrite=overwrite)
    try:
        root = folder.path
        write_tum(root / "trajectory.txt", TumTrajectory.from_poses(result.timestamps_s, result.T_world_cam))
        (root / "objects.json").write_text(json.dumps([object_record(o) for o in result.objects], indent=2) + "\n")
        for k, (frame_index, nocs_result) in enumerate(zip(result.frame_indices, results)):
            extra = {"image_path": frame_stem(int(frame_index))}
            if k < len(result.ground_truth):  # which instance each ground-truth row is (the viewer's error plots)
                extra["gt_inst_ids"] = np.array([g.inst_id for g in posed_ground_truth(result.ground_truth[k])],
                                                dtype=np.int64)
            save_results(root / "results" / f"{frame_stem(int(frame_index))}.pkl", nocs_result, extra=extra)
        if not results:
            (root / "results").mkdir()
        if metrics is not None:
            (root / "metrics.json").write_text(json.dumps(_json_safe(metrics), indent=2) + "\n")
        if report_png is not None:
            (root / "report.png").write_bytes(report_png)
    except OSError as exc:  # disk full, no permission: nothing left at OUT, the one-line error
        folder.abort()
        raise write_failure(folder.final, exc) from None
    except BaseException:
        folder.abort()
        raise
    return folder.commit()
