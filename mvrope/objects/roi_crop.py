"""Regions of interest of instance masks: boxes, sampling grids, crops and their inverse (paste).

A box is (x0, y0, x1, y1) in full-resolution pixels, inclusive, OpenCV pixel centres at integer
coordinates (as the authors' crop: min and max row and column of the mask). An S x S crop samples
the box at the centres of S x S equal cells: pixel x = x0 - 0.5 + (i + 0.5) * (x1 - x0 + 1) / S.
The same points serve the features (bilinear, :func:`roi_grids`), the mask and the training target
(nearest, :func:`crop_nearest`), so all three line up exactly whatever the feature resolution.
"""

from __future__ import annotations

import cv2
import numpy as np
import torch


def instance_box(mask: np.ndarray) -> tuple[int, int, int, int] | None:
    """(x0, y0, x1, y1) inclusive box of a boolean (H, W) mask; None when it is empty."""
    rows = np.flatnonzero(mask.any(axis=1))
    if rows.size == 0:
        return None
    cols = np.flatnonzero(mask.any(axis=0))
    return int(cols[0]), int(rows[0]), int(cols[-1]), int(rows[-1])


def sample_points(box: tuple[int, int, int, int], size: int) -> tuple[np.ndarray, np.ndarray]:
    """(xs, ys): the (size,) pixel coordinates of the crop's cell centres along x and along y."""
    x0, y0, x1, y1 = box
    cells = (np.arange(size) + 0.5) / size
    return x0 - 0.5 + cells * (x1 - x0 + 1), y0 - 0.5 + cells * (y1 - y0 + 1)


def roi_grids(boxes: list[tuple[int, int, int, int]], width: int, height: int, size: int) -> torch.Tensor:
    """(N, size, size, 2) float32 grids for ``F.grid_sample(..., align_corners=False)`` on a feature
    map of a (height, width) image at any resolution: normalised x = (2 * x_px + 1) / width - 1."""
    grids = np.empty((len(boxes), size, size, 2), dtype=np.float32)
    for n, box in enumerate(boxes):
        xs, ys = sample_points(box, size)
        grids[n, :, :, 0] = ((2 * xs + 1) / width - 1)[None, :]
        grids[n, :, :, 1] = ((2 * ys + 1) / height - 1)[:, None]
    return torch.from_numpy(grids)


def crop_nearest(image: np.ndarray, box: tuple[int, int, int, int], size: int) -> np.ndarray:
    """(size, size, ...) crop of an (H, W, ...) array at the box's cell centres, nearest pixel."""
    xs, ys = sample_points(box, size)
    h, w = image.shape[:2]
    cols = np.clip(np.floor(xs + 0.5).astype(np.int64), 0, w - 1)
    rows = np.clip(np.floor(ys + 0.5).astype(np.int64), 0, h - 1)
    return image[rows[:, None], cols[None, :]]


def paste_roi(values: np.ndarray, box: tuple[int, int, int, int], mask: np.ndarray, out: np.ndarray) -> None:
    """Write a (size, size, C) crop back into ``out`` (H, W, C) on the pixels of ``mask`` (H, W) bool
    inside the box, bilinearly: the inverse of the cell-centre sampling (cv2.resize maps output
    pixel x to input (x + 0.5) * size / box_width - 0.5, the same half-pixel convention)."""
    x0, y0, x1, y1 = box
    resized = cv2.resize(np.ascontiguousarray(values, dtype=np.float32), (x1 - x0 + 1, y1 - y0 + 1),
                         interpolation=cv2.INTER_LINEAR)
    if resized.ndim == 2:
        resized = resized[..., None]
    inside = mask[y0:y1 + 1, x0:x1 + 1]
    out[y0:y1 + 1, x0:x1 + 1][inside] = resized[inside]
