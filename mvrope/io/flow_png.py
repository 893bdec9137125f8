"""Optical flow and surface normals as 16-bit PNGs (the ground truth of ``--gt flow,normals``).

Flow: the KITTI 2015 encoding, which flow tools read as it is (RAFT's and PWC-Net's
``readFlowKITTI``): channels R, G, B of a 16-bit RGB PNG hold ``u = (R - 2^15) / 64``,
``v = (G - 2^15) / 64`` pixels and ``valid = B``: 1 where the point is visible in the other frame,
0 where it is occluded there, leaves its image or there is no surface (the flow is still written
where the point is occluded or leaves the image, so ``B`` and the flow together tell the cases
apart; the frame's ``depth_gt`` tells where there is no surface). Resolution 1/64 px, range
+-512 px: a valid pixel's larger flow is refused, not clipped; where the point is not visible in
the other frame (e.g. it passes close to that camera) the flow is clipped to the range.

Normals: unit vectors in the OpenCV camera frame (x right, y down, z forward; a surface facing the
camera has n_z < 0) as ``n = C / 32767.5 - 1`` of a 16-bit RGB PNG's channels (x, y, z), so
``(0, 0, 0)`` marks pixels without a surface (it decodes to a vector of length sqrt(3), which no
normal has). Resolution 3e-5 (0.002 deg).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from mvrope.errors import InputFileError

FLOW_SCALE = 64.0
FLOW_OFFSET = 2 ** 15
MAX_FLOW_PX = (65535 - FLOW_OFFSET) / FLOW_SCALE
NORMAL_SCALE = 32767.5


def _png_rgb16(image_rgb: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(image_rgb[..., ::-1]), [cv2.IMWRITE_PNG_COMPRESSION, 1])
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()


def _read_rgb16(path: Path, what: str) -> np.ndarray:
    path = Path(path)
    if not path.is_file():
        raise InputFileError(path, f"missing ({what})")
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise InputFileError(path, f"not a readable PNG ({what})")
    if image.dtype != np.uint16 or image.ndim != 3 or image.shape[2] != 3:
        raise InputFileError(path, f"expected a 16-bit RGB PNG ({what}), got {image.dtype} {image.shape}")
    return image[..., ::-1]


def encode_flow_png(flow_px: np.ndarray, valid: np.ndarray) -> bytes:
    """(H, W, 2) float flow (px) and (H, W) bool validity -> PNG bytes (KITTI encoding)."""
    largest = np.abs(flow_px[valid]).max(initial=0.0)
    if largest > MAX_FLOW_PX:
        raise ValueError(f"flow of {largest:.1f} px exceeds the encoding's +-{MAX_FLOW_PX:.0f} px")
    coded = np.empty(flow_px.shape[:2] + (3,), dtype=np.uint16)
    scaled = np.rint(flow_px.astype(np.float64) * FLOW_SCALE + FLOW_OFFSET)
    coded[..., :2] = np.clip(scaled, 0, 65535).astype(np.uint16)
    coded[..., 2] = valid.astype(np.uint16)
    return _png_rgb16(coded)


def read_flow_png(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """A flow PNG -> ((H, W, 2) float32 flow in px, (H, W) bool valid)."""
    coded = _read_rgb16(Path(path), "KITTI-encoded optical flow")
    flow = (coded[..., :2].astype(np.float32) - FLOW_OFFSET) / np.float32(FLOW_SCALE)
    return flow, coded[..., 2] > 0


def encode_normals_png(normals: np.ndarray) -> bytes:
    """(H, W, 3) float unit normals (0 where there is no surface) -> PNG bytes."""
    has_surface = np.any(normals != 0, axis=2)
    coded = np.rint((np.clip(normals.astype(np.float64), -1.0, 1.0) + 1.0) * NORMAL_SCALE).astype(np.uint16)
    coded[~has_surface] = 0
    return _png_rgb16(coded)


def read_normals_png(path: str | Path) -> np.ndarray:
    """A normals PNG -> (H, W, 3) float32 unit normals in the camera frame, 0 where there is no surface."""
    coded = _read_rgb16(Path(path), "surface normals")
    normals = coded.astype(np.float32) / np.float32(NORMAL_SCALE) - np.float32(1.0)
    normals[~np.any(coded != 0, axis=2)] = 0.0
    return normals
