"""Distorted images from pinhole renders (issue 15, lens distortion).

The rasteriser draws pinhole images only. A lens's image is resampled from a pinhole render on a
larger *canvas*: the same focal lengths as the camera, sized to hold the undistorted position of
every pixel of the distorted image (plus a margin for bilinear sampling). Each distorted pixel
(u, v) looks along the ray (x, y) = undistort(u, v) (OpenCV, :mod:`mvrope.geometry.lens_distortion`)
and takes the canvas pixel ``K_canvas [x, y, 1]``: bilinear for colour, nearest for depth,
instance ids and everything else that must not mix neighbours. z-depth is a property of the
surface point in the camera frame, not of the projection, so resampled depth stays exact.
``cv2.remap`` rounds bilinear sample positions to 1/32 px (its fixed-point weights): the distorted
image's geometry is exact to that (tests/sim/test_lens_distortion.py measures 0.04 px worst).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from mvrope.geometry.lens_distortion import LensDistortion, check_lens, image_border_pixels, pixel_rays
from mvrope.types import Intrinsics

CANVAS_MARGIN_PX = 2
"""Canvas pixels beyond the outermost sample (bilinear needs one neighbour; one more for rounding)."""


@dataclass(frozen=True)
class LensWarp:
    """The resampling from a pinhole canvas to the distorted image of one lens and camera.

    intrinsics : the distorted camera's K and image size; lens : its distortion;
    canvas : the pinhole camera (same fx, fy, larger image) that is rendered;
    rays : (H, W, 2) float32 normalised pinhole coordinates of each distorted pixel's ray;
    map_x, map_y : (H, W) float32 canvas pixel of each distorted pixel (``cv2.remap`` maps)
    """

    intrinsics: Intrinsics
    lens: LensDistortion
    canvas: Intrinsics
    rays: np.ndarray
    map_x: np.ndarray
    map_y: np.ndarray

    @classmethod
    def build(cls, intrinsics: Intrinsics, lens: LensDistortion) -> "LensWarp":
        """The warp of ``lens`` on ``intrinsics``; ValueError (one line) for a lens that folds the image."""
        I = intrinsics
        check_lens(lens, I.K, I.width, I.height)
        border = lens.undistort(image_border_pixels(I.width, I.height), I.K)
        u = I.fx * border[:, 0]
        v = I.fy * border[:, 1]
        left = math.floor(u.min()) - CANVAS_MARGIN_PX
        top = math.floor(v.min()) - CANVAS_MARGIN_PX
        width = math.ceil(u.max()) + CANVAS_MARGIN_PX - left + 1
        height = math.ceil(v.max()) + CANVAS_MARGIN_PX - top + 1
        canvas = Intrinsics(I.fx, I.fy, float(-left), float(-top), int(width), int(height))
        rays = pixel_rays(lens, I.K, I.width, I.height)
        map_x = (canvas.fx * rays[..., 0] + canvas.cx).astype(np.float32)
        map_y = (canvas.fy * rays[..., 1] + canvas.cy).astype(np.float32)
        return cls(I, lens, canvas, rays.astype(np.float32), map_x, map_y)

    def color(self, canvas_rgb: np.ndarray) -> np.ndarray:
        """(Hc, Wc, 3) uint8 canvas colour -> (H, W, 3) uint8 distorted image (bilinear)."""
        return cv2.remap(canvas_rgb, self.map_x, self.map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)

    def nearest(self, canvas_image: np.ndarray, border_value: float = 0) -> np.ndarray:
        """A canvas image of any dtype (depth, ids, coords) -> the distorted image (nearest pixel)."""
        return cv2.remap(canvas_image, self.map_x, self.map_y, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT,
                         borderValue=border_value)
