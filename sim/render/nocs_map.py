"""Exact NOCS maps and mug-handle visibility from depth, instance ids and object poses.

For a pixel (u, v) of instance k with depth z: p_cam = z K^-1 [u, v, 1]^T,
canonical = (T_cam_obj_k^-1 p_cam) / scale_k, NOCS = canonical + 0.5 (../shared/CONTRACT.md).
Computing it from geometry instead of rendering NOCS colours avoids the 8-bit, blended colour
buffer of the GPU and makes NOCS, depth and mask agree pixel for pixel.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from mvrope.geometry.transforms import invert_transform
from mvrope.io.nocs_coord import encode_coord_rgb
from mvrope.types import BACKGROUND_ID


@dataclass(frozen=True)
class ObjectPixels:
    """The object pixels of one frame, in a sparse form, grouped by instance id (ascending).

    rows, cols : (M,) int pixel coordinates; inst_ids : (M,) uint8;
    canonical : (M, 3) float32 canonical coordinates (NOCS - 0.5) of each pixel's surface point;
    blocks : inst_id -> (start, end), the contiguous run of that instance's pixels
    """

    rows: np.ndarray
    cols: np.ndarray
    inst_ids: np.ndarray
    canonical: np.ndarray
    blocks: dict[int, tuple[int, int]]

    def visible_ids(self) -> list[int]:
        """Instance ids with at least one pixel, ascending."""
        return list(self.blocks)

    def canonical_of(self, inst_id: int) -> np.ndarray:
        """(N, 3) canonical coordinates of the pixels of ``inst_id`` (a view, no copy)."""
        start, end = self.blocks.get(inst_id, (0, 0))
        return self.canonical[start:end]


def object_pixels_canonical(depth_m: np.ndarray, inst_ids: np.ndarray, K: np.ndarray,
                            T_cam_obj: dict[int, np.ndarray], scale_m: dict[int, float],
                            rays: np.ndarray | None = None) -> ObjectPixels:
    """Canonical coordinates of every object pixel with depth, grouped by instance id.

    depth_m : (H, W) z-depth (m), 0 = none; inst_ids : (H, W) uint8, 255 = background; K : 3x3;
    T_cam_obj : inst_id -> (4, 4) object-to-camera pose; scale_m : inst_id -> box diagonal (m);
    rays : (H, W, 2) normalised pinhole coordinates of each pixel's ray, for a distorted image
        (:class:`sim.render.lens_warp.LensWarp`); then q = z [x, y, 1] and K is not used.
    Pixels are sorted by id (a stable radix sort of uint8) so each instance's points are one
    contiguous block, mapped by one affine transform of q = z [u, v, 1]:
    canonical = (R K^-1 q + t) / scale with [R | t] = T_cam_obj^-1, evaluated by ``cv2.transform``
    in float32 (single-threaded, no temporaries; a BLAS matmul here would start OpenBLAS threads
    that fight the rasteriser for the two cores). float32's relative error of 1e-7 is 3e-5 of an
    8-bit NOCS step, and the rendered depth is float32 anyway.
    """
    H, W = inst_ids.shape
    flat_ids = inst_ids.ravel()
    flat_depth = depth_m.ravel()
    on_object = flat_ids != BACKGROUND_ID
    on_object &= flat_depth > 0
    index = np.flatnonzero(on_object)
    ids = flat_ids[index]
    order = np.argsort(ids, kind="stable")
    index, ids = index[order], ids[order]
    rows, cols = np.divmod(index, W)
    z = flat_depth[index].astype(np.float32, copy=False)
    q = np.empty((index.size, 3), dtype=np.float32)
    if rays is None:
        np.multiply(cols, z, out=q[:, 0], dtype=np.float32, casting="unsafe")
        np.multiply(rows, z, out=q[:, 1], dtype=np.float32, casting="unsafe")
        K_inv = np.linalg.inv(np.asarray(K, dtype=np.float64))
    else:
        xy = rays.reshape(-1, 2)[index]
        np.multiply(xy[:, 0], z, out=q[:, 0], dtype=np.float32, casting="unsafe")
        np.multiply(xy[:, 1], z, out=q[:, 1], dtype=np.float32, casting="unsafe")
        K_inv = np.eye(3)
    q[:, 2] = z
    canonical = np.empty_like(q)
    counts = np.bincount(ids, minlength=256)
    blocks = {}
    start = 0
    for inst_id in np.flatnonzero(counts).tolist():
        end = start + int(counts[inst_id])
        A = invert_transform(T_cam_obj[inst_id])[:3] / scale_m[inst_id]
        M = np.concatenate([A[:, :3] @ K_inv, A[:, 3:]], axis=1)
        cv2.transform(q[start:end].reshape(-1, 1, 3), M, dst=canonical[start:end].reshape(-1, 1, 3))
        blocks[inst_id] = (start, end)
        start = end
    return ObjectPixels(rows, cols, ids, canonical, blocks)


def coord_image(pixels: ObjectPixels, height: int, width: int, rng: np.random.Generator) -> np.ndarray:
    """The NOCS data sets' 8-bit coord image (R = x, G = y, B = 1 - z of NOCS, times 255),
    rounded with a uniform dither drawn from ``rng`` (see ``mvrope.io.nocs_coord.encode_coord_rgb``)."""
    out = np.zeros((height, width, 3), dtype=np.uint8)
    dither = rng.random(pixels.canonical.shape, dtype=np.float32)
    dither -= np.float32(0.5)
    rgb = np.ascontiguousarray(encode_coord_rgb(pixels.canonical, dither))
    # one 3-byte item per pixel: numpy scatters whole pixels ~2x faster than (M, 3) rows
    np.put(out.view("V3").reshape(-1), pixels.rows * width + pixels.cols, rgb.view("V3").reshape(-1))
    return out


def handle_pixel_count(pixels: ObjectPixels, inst_id: int, handle_region: np.ndarray) -> int:
    """Number of pixels of ``inst_id`` whose canonical point lies inside ``handle_region`` [min, max]."""
    pts = pixels.canonical_of(inst_id)
    inside = np.all((pts >= handle_region[0]) & (pts <= handle_region[1]), axis=1)
    return int(inside.sum())
