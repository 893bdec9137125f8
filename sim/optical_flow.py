"""Exact optical flow between two views of a static scene, from depth and camera poses (issue 18).

A pixel p of view a with z-depth z sees the camera-frame point X_a = z [ray(p), 1] (ray: the
normalised pinhole coordinates of p's ray: K^-1 p for a pinhole camera, the lens's undistortion
otherwise); in view b it is X_b = T_cam_b_world T_world_cam_a X_a, seen at pixel
p' = project(X_b) (through the lens where there is one). The flow is p' - p. Objects stay where
they settled, so this is the whole image motion, and it agrees with the renderer's own
projection up to its float32 vertex maths.

Where the point goes in view b:
- VISIBLE: p' lies in b's image and b's depth there agrees with X_b's z (the depth test below);
- OCCLUDED: p' lies in the image but b sees something nearer (or farther: X_b's surface turned
  away from b) there;
- OUT_OF_VIEW: p' lies outside b's image or behind its camera;
- NO_SURFACE: p has no depth (nothing was rendered there).

The depth test compares X_b's z with the depth of the four pixels around p' (b's pixel centres
at integer coordinates): visible if one of them is within ``max(DEPTH_TOL_M, DEPTH_TOL_REL z)``.
A surface seen at a grazing angle changes depth from pixel to pixel; the relative term (1 %)
keeps it visible up to ~80 deg from the view direction at 600 px focal length; occluders closer
than that to what they hide are taken for the surface.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mvrope.geometry.lens_distortion import LensDistortion
from mvrope.geometry.transforms import invert_transform

NO_SURFACE, VISIBLE, OCCLUDED, OUT_OF_VIEW = 0, 1, 2, 3
DEPTH_TOL_M = 0.002
"""Absolute depth tolerance (m): a few times the rasteriser's and the resampling's depth error."""
DEPTH_TOL_REL = 0.01
"""Relative depth tolerance: the depth step between neighbouring pixels of a surface at ~80 deg."""


@dataclass(frozen=True)
class FlowCamera:
    """The projection of a view: K (3x3) and image size, optionally a lens.

    rays : (H, W, 2) normalised pinhole coordinates of each pixel's ray (None: K^-1 p)
    lens : the distortion that ``project`` applies (None: a pinhole camera)
    """

    K: np.ndarray
    width: int
    height: int
    lens: LensDistortion | None = None
    rays: np.ndarray | None = None

    def __post_init__(self):
        if (self.lens is None) != (self.rays is None):
            raise ValueError("a lens needs its pixel rays, and rays need their lens")

    def pixel_rays(self) -> np.ndarray:
        """(H, W, 2) float64 normalised coordinates of every pixel centre's ray."""
        if self.rays is not None:
            return np.asarray(self.rays, dtype=np.float64)
        u, v = np.meshgrid(np.arange(self.width, dtype=np.float64), np.arange(self.height, dtype=np.float64))
        K = self.K
        x = (u - K[0, 2] - K[0, 1] * (v - K[1, 2]) / K[1, 1]) / K[0, 0]
        return np.stack([x, (v - K[1, 2]) / K[1, 1]], axis=-1)

    def project(self, xy: np.ndarray) -> np.ndarray:
        """(N, 2) normalised coordinates -> (N, 2) pixels."""
        if self.lens is not None:
            return self.lens.project(xy, self.K)
        K = self.K
        return np.stack([K[0, 0] * xy[:, 0] + K[0, 1] * xy[:, 1] + K[0, 2], K[1, 1] * xy[:, 1] + K[1, 2]], axis=1)


@dataclass(frozen=True)
class FlowField:
    """Flow from view a to view b.

    flow_px : (H, W, 2) float32 (du, dv) pixels of a to where the same point is in b; 0 where
        there is no surface (set also where the point is occluded or out of view)
    state : (H, W) uint8 NO_SURFACE, VISIBLE, OCCLUDED or OUT_OF_VIEW
    """

    flow_px: np.ndarray
    state: np.ndarray

    @property
    def valid(self) -> np.ndarray:
        """(H, W) bool: the point is visible in b (the flow can be checked in the images)."""
        return self.state == VISIBLE


def _depth_agrees(depth_b_m: np.ndarray, u_b: np.ndarray, v_b: np.ndarray, z_b: np.ndarray) -> np.ndarray:
    """(H, W) bool: one of the four pixels of ``depth_b_m`` around each (u_b, v_b) is within
    tolerance of ``z_b`` (all (H, W); positions outside the image are clamped, the caller masks them)."""
    h, w = depth_b_m.shape
    u0 = np.clip(np.floor(u_b), -1, w - 1).astype(np.int64)
    v0 = np.clip(np.floor(v_b), -1, h - 1).astype(np.int64)
    tol = np.maximum(DEPTH_TOL_M, DEPTH_TOL_REL * z_b)
    agrees = np.zeros(z_b.shape, dtype=bool)
    for du in (0, 1):
        for dv in (0, 1):
            d = depth_b_m[np.clip(v0 + dv, 0, h - 1), np.clip(u0 + du, 0, w - 1)]
            agrees |= (d > 0) & (np.abs(d - z_b) <= tol)
    return agrees


def optical_flow(depth_a_m: np.ndarray, depth_b_m: np.ndarray, T_world_cam_a: np.ndarray,
                 T_world_cam_b: np.ndarray, camera: FlowCamera) -> FlowField:
    """The flow of every pixel of view a into view b (same camera), with where each point goes.

    depth_a_m, depth_b_m : (H, W) z-depth (m) of the two views, 0 where nothing was rendered;
    T_world_cam_a, T_world_cam_b : (4, 4) camera-to-world poses (OpenCV camera frames).
    Whole-image arithmetic in float64 (~30 ms for 640 x 480 on one core).
    """
    h, w = depth_a_m.shape
    if depth_b_m.shape != (h, w) or (camera.height, camera.width) != (h, w):
        raise ValueError(f"depth maps {depth_a_m.shape} and {depth_b_m.shape} and camera "
                         f"{camera.height}x{camera.width} must match")
    rays = camera.pixel_rays()
    z = depth_a_m.astype(np.float64)
    x, y = rays[..., 0] * z, rays[..., 1] * z
    T_b_a = invert_transform(np.asarray(T_world_cam_b, dtype=np.float64)) @ np.asarray(T_world_cam_a, dtype=np.float64)
    R, t = T_b_a[:3, :3], T_b_a[:3, 3]
    X_b, Y_b, Z_b = (R[k, 0] * x + R[k, 1] * y + R[k, 2] * z + t[k] for k in range(3))
    has_surface = z > 0
    in_front = has_surface & (Z_b > 1e-6)
    safe_z = np.where(in_front, Z_b, 1.0)
    xn, yn = X_b / safe_z, Y_b / safe_z
    if camera.lens is None:
        K = camera.K
        u_b = K[0, 0] * xn + K[0, 1] * yn + K[0, 2]
        v_b = K[1, 1] * yn + K[1, 2]
    else:
        uv = camera.project(np.stack([xn[in_front], yn[in_front]], axis=1))
        u_b, v_b = np.zeros((h, w)), np.zeros((h, w))
        u_b[in_front], v_b[in_front] = uv[:, 0], uv[:, 1]
    inside = in_front & (u_b >= -0.5) & (u_b < w - 0.5) & (v_b >= -0.5) & (v_b < h - 0.5)
    visible = inside & _depth_agrees(depth_b_m, u_b, v_b, Z_b)
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    flow = np.zeros((h, w, 2), dtype=np.float32)
    flow[..., 0] = np.where(in_front, u_b - u, 0.0)
    flow[..., 1] = np.where(in_front, v_b - v, 0.0)
    state = np.where(~has_surface, NO_SURFACE,
                     np.where(~inside, OUT_OF_VIEW, np.where(visible, VISIBLE, OCCLUDED))).astype(np.uint8)
    return FlowField(flow, state)
