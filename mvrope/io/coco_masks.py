"""Instance masks in COCO's terms (pycocotools): run-length encoding and boxes.

``encode_rle`` is ``pycocotools.mask.encode`` of a Fortran-ordered uint8 mask with its counts as
an ASCII string (what COCO's JSON files hold); ``mask_bbox`` is COCO's [x, y, width, height] in
pixels of the mask's tight box (pixel edges: a single pixel at column c has x = c, width 1).
"""

from __future__ import annotations

import numpy as np


def encode_rle(mask: np.ndarray) -> dict:
    """(H, W) bool -> {"size": [H, W], "counts": str}: the compressed RLE of COCO's JSON files."""
    from pycocotools import mask as mask_utils

    rle = mask_utils.encode(np.asfortranarray(mask.astype(np.uint8)))
    rle["counts"] = rle["counts"].decode("ascii")
    return rle


def mask_bbox(mask: np.ndarray) -> list[float]:
    """(H, W) bool -> [x, y, width, height] (px) of its tight box; zeros for an empty mask."""
    rows, cols = np.flatnonzero(mask.any(1)), np.flatnonzero(mask.any(0))
    if rows.size == 0:
        return [0.0, 0.0, 0.0, 0.0]
    return [float(cols[0]), float(rows[0]), float(cols[-1] - cols[0] + 1), float(rows[-1] - rows[0] + 1)]
