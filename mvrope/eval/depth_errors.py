"""Errors of estimated depth maps against the generator's noiseless depth, on the objects.

The SLAM's output depth (sensor depth where it agrees with the BA, stereo or two-view depth, the
BA depth elsewhere) is what registration fits the NOCS maps to, so its error on object pixels
bounds the object poses' translation and size. A pixel counts where the ground truth has depth
and an instance (mask != 255) and the estimate has a value (> 0); coverage is the fraction of
such ground-truth pixels that the estimate covers.
"""

from __future__ import annotations

import numpy as np

BACKGROUND = 255
"""Instance-mask value of pixels that belong to no object (the sequence-folder convention)."""


class ObjectDepthErrors:
    """Accumulates |depth - depth_gt| (m) over the object pixels of several frames."""

    def __init__(self):
        self._errors: list[np.ndarray] = []
        self._object_px = 0

    def add(self, depth_m: np.ndarray, depth_gt_m: np.ndarray, mask: np.ndarray) -> None:
        """One frame: estimated and noiseless depth (H, W) m (0 = none), instance mask (H, W)."""
        if depth_m.shape != depth_gt_m.shape or mask.shape != depth_gt_m.shape:
            raise ValueError(f"depth {depth_m.shape}, ground truth {depth_gt_m.shape} and mask {mask.shape} differ")
        objects = (mask != BACKGROUND) & (depth_gt_m > 0)
        ok = objects & (depth_m > 0) & np.isfinite(depth_m)
        self._object_px += int(objects.sum())
        self._errors.append(np.abs(depth_m[ok] - depth_gt_m[ok]).astype(np.float64))

    def summary(self) -> dict | None:
        """{"median_m", "p90_m", "coverage", "n_px"}; None before any object pixel."""
        errors = np.concatenate(self._errors) if self._errors else np.zeros(0)
        if errors.size == 0:
            return None
        return {"median_m": float(np.median(errors)), "p90_m": float(np.percentile(errors, 90)),
                "coverage": errors.size / self._object_px, "n_px": int(errors.size)}
