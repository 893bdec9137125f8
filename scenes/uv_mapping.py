"""Texture coordinates for procedural meshes, by projection in the object's canonical frame.

The procedural assets carry no UVs. Two projections cover the six categories:

- cylindrical (surfaces of revolution about y: bottle, bowl, can, mug): u = azimuth / 2 pi,
  v = y + 0.5, so a label wraps once around the body and spans the canonical height;
- box (camera, laptop): each face is projected along the canonical axis closest to its normal.

UVs are per face corner, (F, 3, 2), so that faces across the cylinder's seam (u jumps from ~1 to
~0) get their own corner coordinates instead of interpolating through the whole texture.
"""

from __future__ import annotations

import numpy as np
import trimesh

CYLINDRICAL_CATEGORIES = frozenset({"bottle", "bowl", "can", "mug"})


def cylindrical_uv(mesh: trimesh.Trimesh) -> np.ndarray:
    """(F, 3, 2) float32 UVs: u = atan2(-z, x) / 2 pi in [0, 1) (seam-fixed per face), v = y + 0.5."""
    corners = np.asarray(mesh.vertices)[np.asarray(mesh.faces)]  # (F, 3, 3)
    u = np.arctan2(-corners[..., 2], corners[..., 0]) / (2 * np.pi) % 1.0
    on_axis = np.hypot(corners[..., 0], corners[..., 2]) < 1e-9  # a pole: no azimuth of its own
    off = np.where(on_axis, np.nan, u)
    # a face that straddles the seam has corners near 0 and near 1: lift the small ones by one turn
    straddles = (np.nanmax(off, axis=1, initial=0.0) - np.nanmin(off, axis=1, initial=1.0)) > 0.5
    u = np.where(straddles[:, None] & (u < 0.5), u + 1.0, u)
    # a pole corner takes the mean azimuth of its face's other corners
    others = np.where(on_axis, 0.0, u).sum(axis=1) / np.maximum((~on_axis).sum(axis=1), 1)
    u = np.where(on_axis, others[:, None], u)
    v = corners[..., 1] + 0.5
    return np.stack([u, v], axis=-1).astype(np.float32)


def box_uv(mesh: trimesh.Trimesh) -> np.ndarray:
    """(F, 3, 2) float32 UVs: each face projected along its dominant canonical normal axis
    (coordinates + 0.5, so one texture tile spans the canonical box)."""
    corners = np.asarray(mesh.vertices)[np.asarray(mesh.faces)]
    axis = np.argmax(np.abs(np.asarray(mesh.face_normals)), axis=1)  # (F,)
    keep = np.array([[1, 2], [0, 2], [0, 1]])[axis]  # the two axes across each face
    uv = np.take_along_axis(corners, np.repeat(keep[:, None, :], 3, axis=1), axis=2)
    return (uv + 0.5).astype(np.float32)


def project_uv(category: str, mesh: trimesh.Trimesh) -> np.ndarray:
    """The projection that suits ``category`` (see the module docstring)."""
    return cylindrical_uv(mesh) if category in CYLINDRICAL_CATEGORIES else box_uv(mesh)
