"""report.png of a pipeline run: what a person looks at first.

Top row: the camera path and the fused objects from above, both in the ground truth's world frame
(the estimate moved by the rigid alignment of its keyframe poses, ``RunEvaluation.T_align``), and the fused objects'
rotation and translation errors. Middle row: NOCS AP curves over 3D IoU, rotation and translation
(fused objects, solid; single-view registrations, dotted). Bottom row: a contact sheet of
keyframes with the fused boxes drawn in colour and the ground-truth boxes in white.
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Sequence

import numpy as np

from mvrope.eval.run_evaluation import RunEvaluation, ground_truth_objects
from mvrope.geometry.transforms import invert_transform
from mvrope.types import CATEGORIES, RunResult

CONTACT_SHEET_KEYFRAMES = 6
BOX_EDGES = ((0, 1), (1, 3), (3, 2), (2, 0), (4, 5), (5, 7), (7, 6), (6, 4), (0, 4), (1, 5), (2, 6), (3, 7))
"""Edges between the corners of :func:`box_corners` (corner i has bit 2/1/0 = x/y/z sign)."""


def contact_sheet_positions(n_keyframes: int, n: int = CONTACT_SHEET_KEYFRAMES) -> list[int]:
    """Keyframe positions shown in the contact sheet: ``n`` spread evenly, first and last included."""
    if n_keyframes <= 0:
        return []
    return sorted({int(round(x)) for x in np.linspace(0, n_keyframes - 1, min(n, n_keyframes))})


def box_corners(extents: np.ndarray) -> np.ndarray:
    """(8, 3) corners of a box centred at the origin with ``extents`` (3,) (any unit)."""
    signs = np.array([[(i >> 2) & 1, (i >> 1) & 1, i & 1] for i in range(8)], dtype=np.float64) * 2 - 1
    return 0.5 * signs * np.asarray(extents, dtype=np.float64)


def project_box(T_cam_obj_sim3: np.ndarray, nocs_extents: np.ndarray, K: np.ndarray) -> np.ndarray | None:
    """(8, 2) pixel coordinates of a NOCS box (extents in NOCS units) posed by the Sim(3)
    ``T_cam_obj_sim3`` (camera frame, OpenCV), or None when a corner lies behind the camera."""
    corners = box_corners(nocs_extents) @ T_cam_obj_sim3[:3, :3].T + T_cam_obj_sim3[:3, 3]
    if np.any(corners[:, 2] <= 1e-6):
        return None
    uv = corners @ K.T
    return uv[:, :2] / uv[:, 2:3]


def box_polyline(uv: np.ndarray) -> np.ndarray:
    """(3 x 12, 2) the 12 edges of a projected box (8, 2) as one polyline: each edge's two ends,
    then a NaN row that breaks the line (one matplotlib artist per box instead of twelve)."""
    ends = np.asarray(uv, dtype=np.float64)[np.asarray(BOX_EDGES)]           # (12, 2 ends, 2)
    return np.concatenate([ends, np.full((len(BOX_EDGES), 1, 2), np.nan)], axis=1).reshape(-1, 2)


def _draw_box(ax, uv: np.ndarray, color, scale: float, style: str = "-") -> None:
    line = scale * box_polyline(uv)
    ax.plot(line[:, 0], line[:, 1], style, color=color, linewidth=1.0)


def _ap_panels(axes, evaluation, style: str, label_suffix: str) -> None:
    panels = ((evaluation.iou_thresholds * 100, evaluation.iou_ap, "3D IoU (%)"),
              (evaluation.rotation_thresholds_deg, evaluation.rotation_ap, "rotation error (deg)"),
              (evaluation.translation_thresholds_cm, evaluation.translation_ap, "translation error (cm)"))
    present = np.flatnonzero(evaluation.n_gt)
    for ax, (xs, ap, label) in zip(axes, panels):
        for c in present:
            ax.plot(xs, 100 * ap[c], style, color=f"C{c + 1}",
                    label=f"{CATEGORIES[c]}{label_suffix}" if style == "-" else None)
        if present.size:
            ax.plot(xs, 100 * np.mean(ap[present], axis=0), style, color="k", linewidth=2,
                    label=f"mean ({present.size} classes present){label_suffix}")
        ax.set_xlabel(label)
        ax.set_ylabel("AP (%)")
        ax.set_ylim(0, 102)
        ax.grid(alpha=0.3)


def report_png(result: RunResult, evaluation: RunEvaluation, K: np.ndarray | None = None,
               keyframe_images: dict[int, np.ndarray] | None = None, dpi: int = 90) -> bytes:
    """The PNG bytes of the report (module docstring). ``K`` (3, 3) and ``keyframe_images``
    (keyframe position -> (H, W, 3) uint8 RGB, e.g. at :func:`contact_sheet_positions`) give the
    contact sheet; without them that row is left out."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    metrics = evaluation.metrics
    sheet = sorted(keyframe_images.items()) if keyframe_images and K is not None else []
    n_rows = 3 if sheet else 2
    # a fixed layout (inches): matplotlib's constrained layout looked the same and took 0.6 s of the 1.2
    heights = [4.3, 4.3, 3.0][:n_rows]
    height = sum(heights) + 0.6
    fig = plt.figure(figsize=(15, height))
    grid = fig.add_gridspec(n_rows, 3, left=0.05, right=0.99, bottom=0.1 / height if sheet else 0.8 / height,
                            top=1 - 0.6 / height, wspace=0.2, hspace=0.45, height_ratios=heights)
    try:
        ax = fig.add_subplot(grid[0, 0])
        T_align = evaluation.T_align
        if result.T_world_cam_gt is not None:
            ax.plot(result.T_world_cam_gt[:, 0, 3], result.T_world_cam_gt[:, 1, 3], "k--", label="camera (gt)")
        est = T_align @ result.T_world_cam
        ax.plot(est[:, 0, 3], est[:, 1, 3], "b-", label="camera (est, aligned)")
        for n, gt in enumerate(ground_truth_objects(result)):
            c = gt.T_world_obj_sim3[:3, 3]
            ax.plot(c[0], c[1], "kx", markersize=8, label="object (gt)" if n == 0 else None)
        for obj in result.objects:
            c = (T_align @ obj.T_world_obj)[:3, 3]
            ax.plot(c[0], c[1], "o", color=f"C{obj.class_id}")
            ax.annotate(f"{obj.object_id} {obj.category}", c[:2], fontsize=7)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ate = metrics.get("trajectory", {}).get("ate_rmse_m")
        ax.set_title("trajectory and objects (top view, world)" + (f"; ATE {1000 * ate:.2f} mm" if ate else ""))
        ax.legend(fontsize=7)

        rows = [r for r in metrics.get("objects", []) if r.get("rotation_error_deg") is not None]
        labels = [f"{r['object_id']} {r['category']}" for r in rows]
        x = np.arange(len(rows))
        for col, key, scale, unit in ((1, "rotation_error_deg", 1.0, "deg"), (2, "translation_error_m", 100.0, "cm")):
            ax = fig.add_subplot(grid[0, col])
            ax.bar(x, [scale * r[key] for r in rows],
                   color=[f"C{CATEGORIES.index(r['category']) + 1}" for r in rows])
            ax.set_xticks(x, labels, rotation=45, ha="right", fontsize=7)
            ax.set_ylabel(f"{key.split('_')[0]} error ({unit})")
            ax.set_title(f"fused object {key.split('_')[0]} error")
            ax.grid(alpha=0.3, axis="y")

        ap_axes = [fig.add_subplot(grid[1, c]) for c in range(3)]
        if evaluation.nocs is not None:
            _ap_panels(ap_axes, evaluation.nocs, "-", "")
            if evaluation.nocs_single_view is not None:
                _ap_panels(ap_axes, evaluation.nocs_single_view, ":", " (single view)")
            ap_axes[0].set_title("NOCS AP: fused (solid), single view (dotted)")
            ap_axes[2].legend(fontsize=7, loc="lower right")
        else:
            for ax in ap_axes:
                ax.set_axis_off()

        if sheet:
            sub = grid[2, :].subgridspec(1, len(sheet), wspace=0.03)
            for i, (position, image) in enumerate(sheet):
                ax = fig.add_subplot(sub[0, i])
                scale = min(1.0, 320.0 / image.shape[1])  # thumbnails at most 320 px wide
                step = max(1, int(round(1 / scale)))
                thumb = image[::step, ::step]
                scale = thumb.shape[1] / image.shape[1]
                ax.imshow(thumb)
                T_cam_world = invert_transform(result.T_world_cam[position])
                if position < len(result.ground_truth):
                    for gt in result.ground_truth[position]:
                        if gt.T_cam_obj_sim3 is not None and gt.nocs_extents is not None:
                            uv = project_box(gt.T_cam_obj_sim3, gt.nocs_extents, K)
                            if uv is not None:
                                _draw_box(ax, uv, "white", scale, "--")
                seen = {o.track_id for o in result.observations if o.keyframe == position}
                for obj in result.objects:
                    if obj.object_id in seen:
                        uv = project_box(T_cam_world @ obj.T_world_obj_sim3, obj.nocs_extents, K)
                        if uv is not None:
                            _draw_box(ax, uv, f"C{obj.class_id}", scale)
                ax.set_xlim(0, thumb.shape[1])
                ax.set_ylim(thumb.shape[0], 0)
                ax.set_axis_off()
                ax.set_title(f"keyframe {position} (frame {int(result.frame_indices[position])})", fontsize=8)
        fig.suptitle(f"{Path(result.sequence_name).name}: {len(result.frame_indices)} keyframes, "
                     f"{len(result.objects)} objects", y=1 - 0.08 / height, va="top")
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=dpi)
    finally:
        plt.close(fig)
    return buf.getvalue()


def keyframe_thumbnails(sequence, result: RunResult, positions: Sequence[int]) -> dict[int, np.ndarray]:
    """Colour images (H, W, 3) uint8 of the run's keyframes at ``positions``, read from ``sequence``."""
    return {p: sequence.frame(int(result.frame_indices[p]), parts=frozenset()).color_rgb for p in positions}
