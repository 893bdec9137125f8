"""The reduced-resolution grid the dense bundle adjustment works on (DROID-SLAM's 1/8 maps).

Grid cell (u, v) covers full-resolution pixels [8u, 8u + 8) x [8v, 8v + 8); its point sits at the
block centre, full-resolution (8u + 3.5, 8v + 3.5), so the grid intrinsics are fx' = fx / 8 and
cx' = (cx - 3.5) / 8 (OpenCV convention: pixel centres at integer coordinates). Sensor depth and
flow are pooled over the same blocks, so every quantity refers to the same point.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mvrope.types import Intrinsics

GRID_FACTOR = 8
"""DROID-SLAM's feature resolution: 1/8 of the image."""
MAX_GRID_WIDTH = 48
"""Widest BA grid (cells) :func:`auto_grid_factor` allows: DROID-SLAM's 1/8 of the 320-384 px
images it runs on. The SLAM's thresholds in grid px (motion filter, frame distances) were set on
320x240 images' 40 x 30 grids, so a larger image gets a coarser cell in pixels and the same grid."""


def auto_grid_factor(width_px: int) -> int:
    """Pixels per cell side: 8, doubled until the grid is at most MAX_GRID_WIDTH cells wide
    (8 up to 384 px, 16 up to 768 px: 640x480 -> 40 x 30 cells)."""
    factor = GRID_FACTOR
    while width_px / factor > MAX_GRID_WIDTH:
        factor *= 2
    return factor


@dataclass(frozen=True)
class Grid:
    """h, w : grid size (cells); factor : full-resolution pixels per cell side;
    fx, fy, cx, cy : intrinsics in grid pixels."""

    h: int
    w: int
    factor: int
    fx: float
    fy: float
    cx: float
    cy: float

    @classmethod
    def from_intrinsics(cls, intrinsics: Intrinsics, factor: int = GRID_FACTOR) -> "Grid":
        off = (factor - 1) / 2
        return cls(intrinsics.height // factor, intrinsics.width // factor, factor,
                   intrinsics.fx / factor, intrinsics.fy / factor,
                   (intrinsics.cx - off) / factor, (intrinsics.cy - off) / factor)

    @property
    def n(self) -> int:
        return self.h * self.w

    def uv(self) -> np.ndarray:
        """(h, w, 2) float64 grid pixel coordinates (u, v) of the cells."""
        v, u = np.mgrid[0:self.h, 0:self.w].astype(np.float64)
        return np.stack([u, v], axis=-1)

    def rays(self) -> np.ndarray:
        """(h*w, 3) float64 normalised rays (x/z, y/z, 1) of the cells."""
        uv = self.uv().reshape(-1, 2)
        return np.stack([(uv[:, 0] - self.cx) / self.fx, (uv[:, 1] - self.cy) / self.fy,
                         np.ones(len(uv))], axis=1)

    def to_full(self, uv_grid: np.ndarray) -> np.ndarray:
        """Grid pixel coordinates -> full-resolution pixel coordinates."""
        return self.factor * np.asarray(uv_grid) + (self.factor - 1) / 2

    def to_grid(self, uv_full: np.ndarray) -> np.ndarray:
        """Full-resolution pixel coordinates -> grid pixel coordinates."""
        return (np.asarray(uv_full) - (self.factor - 1) / 2) / self.factor

    def blocks(self, image: np.ndarray) -> np.ndarray:
        """(H, W, ...) full-resolution array -> (h, w, factor*factor, ...) its cell blocks."""
        f = self.factor
        a = np.asarray(image)[: self.h * f, : self.w * f]
        rest = a.shape[2:]
        a = a.reshape(self.h, f, self.w, f, *rest).swapaxes(1, 2)
        return a.reshape(self.h, self.w, f * f, *rest)

    def block_mean(self, image: np.ndarray) -> np.ndarray:
        """(H, W) or (H, W, C<=4) float64 full-resolution array -> (h, w[, C]) the mean over each
        cell's block: OpenCV's area resize, which for an integer factor is exactly the block mean
        (4x faster than numpy's reduction over the block axes)."""
        import cv2

        f = self.factor
        a = np.ascontiguousarray(np.asarray(image, dtype=np.float64)[: self.h * f, : self.w * f])
        if a.ndim == 2 or (a.ndim == 3 and a.shape[2] <= 4):
            out = cv2.resize(a, (self.w, self.h), interpolation=cv2.INTER_AREA)
            return out.reshape((self.h, self.w) + a.shape[2:])
        return self.blocks(a).mean(axis=2)

    def upsample(self, grid_map: np.ndarray, height: int, width: int) -> np.ndarray:
        """(h, w) grid map -> (height, width) by bilinear interpolation at the pixel centres."""
        import cv2

        # map each full-res pixel to grid coordinates and sample bilinearly (edges clamped)
        x = self.to_grid(np.arange(width, dtype=np.float32))
        y = self.to_grid(np.arange(height, dtype=np.float32))
        mx, my = np.meshgrid(x.astype(np.float32), y.astype(np.float32))
        return cv2.remap(np.asarray(grid_map, dtype=np.float32), mx, my, cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_REPLICATE)


@dataclass(frozen=True)
class FlowView:
    """The images the flow is measured on: the input downsampled by an integer ``factor`` (area
    average over factor x factor blocks, after cropping the image to a multiple of it), with the
    matching ``intrinsics`` (pixel centres map x' = (x + 0.5) / factor - 0.5) and ``grid``, whose
    cells are the BA grid's cells: the same (h, w) and the same grid intrinsics, each cell
    grid.factor / factor flow pixels wide. factor 1 is the full-resolution image itself."""

    factor: int
    intrinsics: Intrinsics
    grid: Grid

    @classmethod
    def for_grid(cls, intrinsics: Intrinsics, grid: Grid, factor: int = 1) -> "FlowView":
        if factor < 1 or grid.factor % factor:
            raise ValueError(f"flow downsampling {factor} must divide the grid factor {grid.factor}")
        small = Intrinsics(intrinsics.fx / factor, intrinsics.fy / factor, (intrinsics.cx + 0.5) / factor - 0.5,
                           (intrinsics.cy + 0.5) / factor - 0.5, intrinsics.width // factor,
                           intrinsics.height // factor)
        flow_grid = Grid.from_intrinsics(small, grid.factor // factor)
        same = (flow_grid.h, flow_grid.w) == (grid.h, grid.w) and np.allclose(
            [flow_grid.fx, flow_grid.fy, flow_grid.cx, flow_grid.cy], [grid.fx, grid.fy, grid.cx, grid.cy])
        assert same, (flow_grid, grid)  # exact by construction; guards the formulas above
        return cls(factor, small, flow_grid)

    @property
    def K(self) -> np.ndarray:
        return self.intrinsics.K

    def image(self, image: np.ndarray) -> np.ndarray:
        """(H, W[, C]) full-resolution image -> (H // factor, W // factor[, C]) area average."""
        if self.factor == 1:
            return image
        import cv2

        f, h, w = self.factor, self.intrinsics.height, self.intrinsics.width
        return cv2.resize(np.ascontiguousarray(image[: h * f, : w * f]), (w, h), interpolation=cv2.INTER_AREA)

    def full_depth(self, depth_m: np.ndarray, height: int, width: int) -> np.ndarray:
        """Depth (m, 0 = none) at this view's resolution -> (height, width), each pixel the value of
        the view pixel it falls in (no interpolation across holes); 0 beyond the cropped part."""
        if self.factor == 1:
            return depth_m
        f = self.factor
        out = np.zeros((height, width), dtype=depth_m.dtype)
        up = np.repeat(np.repeat(depth_m, f, axis=0), f, axis=1)
        out[: up.shape[0], : up.shape[1]] = up[:height, :width]
        return out

    def depth(self, depth_m: np.ndarray) -> np.ndarray:
        """(H, W) depth (0 = none) -> flow resolution, the centre-most pixel of each block (no
        averaging across depth edges or holes)."""
        if self.factor == 1:
            return depth_m
        f, h, w = self.factor, self.intrinsics.height, self.intrinsics.width
        return depth_m[f // 2: h * f: f, f // 2: w * f: f][:h, :w]
