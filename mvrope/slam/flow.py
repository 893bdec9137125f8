"""Dense correspondence between two images, pooled to the bundle-adjustment grid, with confidence.

The flow source sits behind :class:`FlowEstimator` so a learned model (RAFT-style, as in the paper
Sec. III-A and DROID-SLAM) can replace the classical one. :class:`DisFlowEstimator` uses OpenCV's
DIS optical flow (Kroeger et al., ECCV 2016) in both directions; its per-pixel confidence stands
in for the learned weights Sigma_ij of eq. (1): forward-backward consistency
exp(-|f(x) + b(x + f(x))|^2 / sigma^2), a photometric check (after the global exposure gain
between the two images, as an auto-exposure camera changes it), a texture term, and zero where the
target leaves the image. The exact flow the estimators are scored against is the generator's
(``sim.optical_flow``, written by ``mvrope generate --gt flow``).
"""

from __future__ import annotations

import functools
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Protocol

import cv2
import numpy as np

from mvrope.slam.grid import Grid

DIS_PRESETS = {"ultrafast": cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST, "fast": cv2.DISOPTICAL_FLOW_PRESET_FAST,
               "medium": cv2.DISOPTICAL_FLOW_PRESET_MEDIUM}
"""OpenCV's DIS presets by name (SlamConfig.track_flow_preset)."""

FB_SIGMA_PX = 0.75
"""Forward-backward inconsistency (full-res px) at which the confidence falls to 1/e; DIS at this
resolution is consistent to ~0.3 px where it is right, occlusions give several px."""
PHOTO_SIGMA_DN = 12.0
"""Colour difference (8-bit grey) at which the photometric confidence falls to 1/e: above the
shading change between views and the render noise, below an occluded or wrong match."""
EXPOSURE_MIN_DN = 8.0
"""Pixels darker than this (8-bit grey) do not count toward the exposure gain between two views
(auto-exposure scales the whole image; the photometric check compares i with j times that gain)."""
TEXTURE_GRAD_DN = 6.0
"""Mean Sobel gradient magnitude (8-bit grey per px) of a cell at which it counts as textured;
flow in cells with less is interpolated by DIS from its neighbours, not measured."""


@dataclass(frozen=True)
class FlowField:
    """Correspondence from the cells of image i to image j, on the grid.

    target_uv : (h, w, 2) float64 grid pixel coordinates in j where each cell of i lands
    weight : (h, w) float64 confidence in [0, 1] (0 = no measurement)
    """

    target_uv: np.ndarray
    weight: np.ndarray


class FlowEstimator(Protocol):
    """Flow between two RGB images (H, W, 3) uint8, both directions, pooled to ``grid``; and the
    full-resolution one-way flow between grey images that tracking uses."""

    def flow(self, gray_i: np.ndarray, gray_j: np.ndarray, init_ij: np.ndarray | None = None) -> np.ndarray:
        ...

    def estimate(self, rgb_i: np.ndarray, rgb_j: np.ndarray, grid: Grid, init_ij: np.ndarray | None = None,
                 init_ji: np.ndarray | None = None) -> tuple[FlowField, FlowField]:
        """init_ij / init_ji : optional (H, W, 2) full-resolution flows predicted from the current
        poses and depth (DROID-SLAM re-predicts the flow around the current reprojection)."""
        ...


def to_gray(rgb: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2GRAY)


@functools.lru_cache(maxsize=8)
def _pixel_grid(H: int, W: int, dtype: str):
    """(gx, gy) (H, W) pixel coordinates, cached read-only: every flow call at one size reuses them."""
    gx, gy = np.meshgrid(np.arange(W, dtype=dtype), np.arange(H, dtype=dtype))
    gx.setflags(write=False)
    gy.setflags(write=False)
    return gx, gy


def _sample_maps(flow: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(map_x, map_y) float32 (H, W): where x + flow(x) lands, for cv2.remap."""
    H, W = flow.shape[:2]
    gx, gy = _pixel_grid(H, W, "float32")
    return gx + flow[..., 0].astype(np.float32, copy=False), gy + flow[..., 1].astype(np.float32, copy=False)


def warp(image: np.ndarray, flow: np.ndarray, maps: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """Sample ``image`` (H, W[, C]) at x + flow(x), bilinear; NaN-free (edges replicated).
    ``maps`` : the flow's :func:`_sample_maps`, when the caller has them already."""
    map_x, map_y = maps if maps is not None else _sample_maps(flow)
    return cv2.remap(image, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def pixel_confidence(gray_i: np.ndarray, gray_j: np.ndarray, flow_ij: np.ndarray,
                     flow_ji: np.ndarray | None) -> np.ndarray:
    """(H, W) float32 confidence of the forward flow i->j (see the module docstring); without
    ``flow_ji`` only the photometric and bounds checks."""
    H, W = gray_i.shape
    maps = _sample_maps(flow_ij)
    tx, ty = maps
    inside = (tx >= 0) & (tx <= W - 1) & (ty >= 0) & (ty <= H - 1)
    gi, gj = gray_i.astype(np.float32), warp(gray_j.astype(np.float32), flow_ij, maps)
    lit = inside & (gi > EXPOSURE_MIN_DN) & (gj > EXPOSURE_MIN_DN)
    gain = float(gi[lit].sum() / gj[lit].sum()) if lit.any() else 1.0  # the exposure change between the views
    photo = gi - np.float32(gain) * gj
    exponent = photo * photo * np.float32(1.0 / PHOTO_SIGMA_DN ** 2)
    if flow_ji is not None:
        round_trip = flow_ij + warp(flow_ji, flow_ij, maps)
        # written out: numpy's sum over a last axis of 2 is ~20x slower than the two products
        dx, dy = round_trip[..., 0], round_trip[..., 1]
        exponent += (dx * dx + dy * dy) * np.float32(1.0 / FB_SIGMA_PX ** 2)
    exponent[~inside] = np.inf
    return np.exp(-exponent).astype(np.float32, copy=False)


def texture_weight(gray: np.ndarray, grid: Grid) -> np.ndarray:
    """(h, w) in [0, 1]: cell mean gradient magnitude over TEXTURE_GRAD_DN, capped at 1."""
    g = gray.astype(np.float32)
    mag = np.hypot(cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3), cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3)) / 8.0
    return np.minimum(grid.blocks(mag).mean(axis=2) / TEXTURE_GRAD_DN, 1.0).astype(np.float64)


def pool_flow(flow: np.ndarray, conf: np.ndarray, grid: Grid) -> FlowField:
    """Full-resolution flow (H, W, 2) px and confidence (H, W) -> FlowField on the grid: the
    confidence-weighted mean flow of each cell added to its centre, and the cell's mean confidence."""
    c = np.asarray(conf, dtype=np.float64)
    cmean = grid.block_mean(c)
    weighted = grid.block_mean(np.asarray(flow, dtype=np.float64) * c[..., None])
    mean_flow = weighted / np.maximum(cmean, 1e-12 / grid.factor ** 2)[..., None]
    target = grid.uv() + mean_flow / grid.factor
    return FlowField(target, cmean)


def _dis_flow(dis, gray_i: np.ndarray, gray_j: np.ndarray, init_ij: np.ndarray | None) -> np.ndarray:
    """DisFlowEstimator.flow with a given DIS instance."""
    if init_ij is None:
        return dis.calc(gray_i, gray_j, None)
    init = np.asarray(init_ij, dtype=np.float32)
    residual = dis.calc(gray_i, warp(gray_j, init), None)
    return residual + warp(init, residual)


class DisFlowEstimator:
    """OpenCV DIS flow in both directions with forward-backward, photometric and texture
    confidence. preset : cv2.DISOPTICAL_FLOW_PRESET_{ULTRAFAST, FAST, MEDIUM} of the keyframe
    edges; track_preset : that of the per-frame tracking flow (:meth:`flow`; None: ``preset``)."""

    def __init__(self, preset: int = cv2.DISOPTICAL_FLOW_PRESET_MEDIUM, track_preset: int | None = None):
        # one DIS instance per direction: the two directions of a pair run on two threads
        # (OpenCV releases the GIL; the results are the same as run one after the other)
        self._dis = cv2.DISOpticalFlow_create(preset)
        self._dis_back = cv2.DISOpticalFlow_create(preset)
        self._dis_track = self._dis if track_preset is None else cv2.DISOpticalFlow_create(track_preset)
        self._pool: ThreadPoolExecutor | None = None

    def _executor(self) -> ThreadPoolExecutor:
        if self._pool is None:
            self._pool = ThreadPoolExecutor(max_workers=2, thread_name_prefix="dis")
        return self._pool

    def flow(self, gray_i: np.ndarray, gray_j: np.ndarray, init_ij: np.ndarray | None = None) -> np.ndarray:
        """(H, W, 2) float32 flow i->j (px). With ``init_ij``, DIS measures only the residual r
        between i and j warped by the prediction, and f(x) = r(x) + init(x + r(x)), so large
        motions and repeated texture do not alias."""
        return _dis_flow(self._dis_track, gray_i, gray_j, init_ij)

    def _both_flows(self, gi: np.ndarray, gj: np.ndarray, init_ij, init_ji):
        back = self._executor().submit(_dis_flow, self._dis_back, gj, gi, init_ji)
        f_ij = _dis_flow(self._dis, gi, gj, init_ij)
        return f_ij, back.result()

    def full_resolution(self, rgb_i: np.ndarray, rgb_j: np.ndarray, init_ij: np.ndarray | None = None,
                        init_ji: np.ndarray | None = None):
        """(flow_ij, flow_ji, conf_ij, conf_ji) at full resolution (px, confidence in [0, 1])."""
        gi, gj = to_gray(rgb_i), to_gray(rgb_j)
        f_ij, f_ji = self._both_flows(gi, gj, init_ij, init_ji)
        back = self._executor().submit(pixel_confidence, gj, gi, f_ji, f_ij)
        c_ij = pixel_confidence(gi, gj, f_ij, f_ji)
        return f_ij, f_ji, c_ij, back.result()

    def estimate(self, rgb_i: np.ndarray, rgb_j: np.ndarray, grid: Grid, init_ij: np.ndarray | None = None,
                 init_ji: np.ndarray | None = None) -> tuple[FlowField, FlowField]:
        gi, gj = to_gray(rgb_i), to_gray(rgb_j)
        f_ij, f_ji = self._both_flows(gi, gj, init_ij, init_ji)
        back = self._executor().submit(_pooled_field, gj, gi, f_ji, f_ij, grid)
        return _pooled_field(gi, gj, f_ij, f_ji, grid), back.result()


def _pooled_field(gray_i: np.ndarray, gray_j: np.ndarray, flow_ij: np.ndarray, flow_ji: np.ndarray,
                  grid: Grid) -> FlowField:
    """Flow i->j pooled to the grid with its confidence times i's texture weight."""
    pooled = pool_flow(flow_ij, pixel_confidence(gray_i, gray_j, flow_ij, flow_ji), grid)
    return FlowField(pooled.target_uv, pooled.weight * texture_weight(gray_i, grid))


def induced_flow(K: np.ndarray, inv_depth_i: np.ndarray, T_cam_world_i: np.ndarray,
                 T_cam_world_j: np.ndarray) -> np.ndarray:
    """(H, W, 2) float32 flow i->j (px) that inverse depth (H, W) 1/m of i and the poses predict;
    zero where the point falls behind j."""
    H, W = inv_depth_i.shape
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    u = np.arange(W, dtype=np.float64)[None, :]
    v = np.arange(H, dtype=np.float64)[:, None]
    rx, ry = (u - cx) / fx, (v - cy) / fy          # rays (rx, ry, 1), broadcast over rows/columns
    G = T_cam_world_j @ np.linalg.inv(T_cam_world_i)
    R, t = G[:3, :3], G[:3, 3]
    d = np.asarray(inv_depth_i, dtype=np.float64)
    X, Y, Z = ((R[k, 0] * rx + R[k, 1] * ry + R[k, 2]) + t[k] * d for k in range(3))
    ok = Z > 1e-6
    Z = np.where(ok, Z, 1.0)
    flow = np.empty((H, W, 2), np.float32)
    flow[..., 0] = np.where(ok, fx * X / Z + cx - u, 0.0)
    flow[..., 1] = np.where(ok, fy * Y / Z + cy - v, 0.0)
    return flow


def endpoint_errors(flow: np.ndarray, flow_true: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """End-point errors |flow - flow_true| (px) at the valid pixels, (N,)."""
    return np.linalg.norm(flow - flow_true, axis=-1)[valid]
