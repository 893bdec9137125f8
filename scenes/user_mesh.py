"""Load a user's mesh file (OBJ, PLY, STL, GLB/glTF) as an object asset in the canonical frame.

The file's ``up`` axis is turned to canonical +y and its ``front`` axis to the category's
forward axis (``scenes.categories.FORWARD_AXES``); the mesh is then centred on its box and
scaled to box diagonal 1. The file's own size (box diagonal, in file units) is returned too,
so a caller can default the metric size to it. Collision pieces come from a convex
decomposition when CoACD or trimesh's V-HACD binding (vhacdx) is installed, else from the
mesh's convex hull.
"""

from __future__ import annotations

import hashlib
import io
import logging
import os
import re
from pathlib import Path

import numpy as np
import trimesh

from mvrope.errors import ConfigError, InputFileError
from mvrope.io.atomic import write_bytes_atomic
from scenes.asset import ObjectAsset
from scenes.categories import FORWARD_AXES, check_category

log = logging.getLogger(__name__)

SUPPORTED_SUFFIXES = (".obj", ".ply", ".stl", ".glb", ".gltf")

AXES: dict[str, np.ndarray] = {
    "+x": np.array([1.0, 0.0, 0.0]), "-x": np.array([-1.0, 0.0, 0.0]),
    "+y": np.array([0.0, 1.0, 0.0]), "-y": np.array([0.0, -1.0, 0.0]),
    "+z": np.array([0.0, 0.0, 1.0]), "-z": np.array([0.0, 0.0, -1.0]),
}

HANDLE_GAP = 0.02
"""Gap (fraction of the body diameter) between a user mug's body and its estimated handle box."""

_DEFAULT_GREY = np.array([180, 180, 180, 255], dtype=np.uint8)


def parse_axis(name: str, key: str) -> np.ndarray:
    """Unit vector of an axis string ("+x", "-x", "+y", "-y", "+z", "-z"); ConfigError otherwise."""
    if name not in AXES:
        raise ConfigError(f"{key}: axis must be one of {', '.join(AXES)}, got {name!r}")
    return AXES[name]


def rotation_file_to_canonical(up: str, front: str, forward: np.ndarray) -> np.ndarray:
    """3x3 rotation R_canon_file taking the file's ``up`` to +y and its ``front`` to ``forward``."""
    u, f = parse_axis(up, "up"), parse_axis(front, "front")
    if abs(float(u @ f)) > 0.0:
        raise ConfigError(f"up and front must be orthogonal axes, got up={up!r} front={front!r}")
    y = np.array([0.0, 1.0, 0.0])
    source = np.column_stack([f, u, np.cross(f, u)])
    target = np.column_stack([forward, y, np.cross(forward, y)])
    return target @ source.T


def safe_model_name(text: str) -> str:
    """``text`` as a model name: runs of characters other than letters, digits, ``_ . -`` become
    one ``_``. Meta lines are split on single spaces (the NOCS loader's ``line.split(' ')``) and the
    name is a file name under obj_models, so a mesh file "my mug.obj" must not give "my mug"."""
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", text) or "user_mesh"


def load_user_mesh(path, category: str, up: str = "+y", front: str = "+x",
                   model_name: str | None = None, decompose: bool = True) -> tuple[ObjectAsset, float]:
    """Read a mesh file as a canonical-frame asset; returns (asset, native box diagonal in file units).

    ``decompose``: collide by a convex decomposition (CoACD, cached on disk) so that a handle's
    hole or a bowl's cavity stays open to physics; False: by the mesh's convex hull.

    A multi-mesh file (a GLB or OBJ scene) is flattened into one mesh with its node transforms.
    ``model_name`` (default: the file's stem) passes through :func:`safe_model_name`.
    Raises ConfigError for an unknown category or bad axes, InputFileError for a missing,
    unreadable or empty file.
    """
    check_category(category)
    R_canon_file = rotation_file_to_canonical(up, front, FORWARD_AXES[category])
    path = Path(path)
    mesh = _read(path)
    lo, hi = mesh.bounds
    native_diagonal = float(np.linalg.norm(hi - lo))
    if not np.isfinite(native_diagonal) or native_diagonal <= 0.0:
        raise InputFileError(path, "mesh has no extent (all vertices at one point)")
    T = np.eye(4)
    T[:3, :3] = R_canon_file / native_diagonal
    T[:3, 3] = -R_canon_file @ (0.5 * (lo + hi)) / native_diagonal
    mesh.apply_transform(T)
    parts, decomposed = _collision_parts(mesh, path, decompose)
    region = _mug_handle_region(mesh) if category == "mug" else None
    name = safe_model_name(model_name or path.stem)
    params = {"user_mesh": True, "native_diagonal": native_diagonal, "faces": int(len(mesh.faces)),
              "convex_decomposition": decomposed}
    return ObjectAsset(category, name, mesh, parts, region, params), native_diagonal


def _read(path: Path) -> trimesh.Trimesh:
    """One triangle mesh (file units) with RGBA vertex colours where the file has colour."""
    if not path.is_file():
        raise InputFileError(path, "mesh file not found")
    if path.suffix.lower() not in SUPPORTED_SUFFIXES:
        raise InputFileError(path, f"unsupported mesh format {path.suffix!r}; use OBJ, PLY, STL or GLB")
    try:
        scene = trimesh.load_scene(str(path))
        meshes = [g for g in scene.dump() if isinstance(g, trimesh.Trimesh) and len(g.faces) > 0]
    except Exception as exc:  # trimesh raises many kinds on a malformed file
        first_line = (str(exc).strip().splitlines() or [""])[0]
        raise InputFileError(path, f"cannot read mesh ({type(exc).__name__}: {first_line})") from exc
    if not meshes:
        raise InputFileError(path, "file holds no triangles")
    colours = [_vertex_colours(m) for m in meshes]
    any_colour = any(c is not None for c in colours)
    plain = []
    for m, c in zip(meshes, colours):
        if any_colour and c is None:
            c = np.tile(_DEFAULT_GREY, (len(m.vertices), 1))
        plain.append(trimesh.Trimesh(m.vertices, m.faces, vertex_colors=c if any_colour else None,
                                     process=True))
    mesh = trimesh.util.concatenate(plain) if len(plain) > 1 else plain[0]
    if not np.all(np.isfinite(mesh.vertices)):
        raise InputFileError(path, "mesh has non-finite vertex coordinates")
    return mesh


def _vertex_colours(mesh: trimesh.Trimesh) -> np.ndarray | None:
    """(n, 4) opaque uint8 vertex colours from a mesh's vertex, face or texture colour, or None."""
    visual = mesh.visual
    if visual.kind is None:
        return None
    try:
        if visual.kind == "texture":
            visual = visual.to_color()
        colours = np.array(visual.vertex_colors, dtype=np.uint8)
    except Exception:  # a texture trimesh cannot sample: keep the shape, drop the colour
        log.warning("could not read the colours of a mesh; using grey")
        return None
    if colours.shape != (len(mesh.vertices), 4):
        return None
    colours[:, 3] = 255
    return colours


def _collision_parts(mesh: trimesh.Trimesh, path: Path,
                     decompose: bool) -> tuple[tuple[trimesh.Trimesh, ...], bool]:
    """Convex pieces covering the mesh, and whether they come from a convex decomposition."""
    pieces = (_decompose(mesh, path) or []) if decompose else []
    parts = [p for p in map(_solid_hull, pieces) if p is not None]
    if parts:
        return tuple(parts), True
    hull = _solid_hull(mesh.vertices)
    if hull is None:
        raise InputFileError(path, "mesh is flat: its convex hull has no volume")
    return (hull,), False


def _solid_hull(points: np.ndarray) -> trimesh.Trimesh | None:
    """Convex hull of points, or None when it has no volume (coplanar or too few points)."""
    try:
        with np.errstate(invalid="ignore", divide="ignore"):
            part = trimesh.convex.convex_hull(np.asarray(points, dtype=np.float64))
            solid = bool(part.volume > 0)
    except Exception:  # qhull refuses degenerate input
        return None
    return part if solid else None


COACD_SETTINGS = dict(threshold=0.1, max_convex_hull=16, preprocess_mode="off", resolution=1000,
                      mcts_iterations=60, mcts_max_depth=2, seed=0)
"""CoACD at a coarser concavity threshold than its default 0.05: 6-8 s for a 10k-face mug instead
of ~20 s, still separating a handle's hole from the body; seeded, so the result is reproducible."""


def decomposition_cache_dir() -> Path:
    """Where convex decompositions of user meshes are kept ($MVROPE_CACHE or ~/.cache/mvrope)."""
    root = os.environ.get("MVROPE_CACHE") or Path.home() / ".cache" / "mvrope"
    return Path(root) / "coacd"


def _decompose(mesh: trimesh.Trimesh, path: Path) -> list[np.ndarray] | None:
    """Vertex sets of a convex decomposition (CoACD, else V-HACD), or None when neither is installed.

    CoACD results are cached on disk by a hash of the canonical mesh and the settings, so a mesh
    used in many scenes is decomposed once.
    """
    try:
        import coacd
    except ImportError:
        coacd = None
    try:
        if coacd is not None:
            key = hashlib.sha256(np.ascontiguousarray(mesh.vertices, dtype=np.float64).tobytes()
                                 + np.ascontiguousarray(mesh.faces, dtype=np.int64).tobytes()
                                 + repr(sorted(COACD_SETTINGS.items())).encode()).hexdigest()
            cache = decomposition_cache_dir() / f"{key}.npz"
            if cache.is_file():
                with np.load(cache) as data:
                    return [data[k] for k in sorted(data.files, key=int)]
            coacd.set_log_level("error")
            parts = [np.asarray(v) for v, _ in coacd.run_coacd(coacd.Mesh(mesh.vertices, mesh.faces),
                                                               **COACD_SETTINGS)]
            buf = io.BytesIO()
            np.savez(buf, **{str(i): p for i, p in enumerate(parts)})
            write_bytes_atomic(cache, buf.getvalue())
            return parts
        return [np.asarray(p["vertices"]) for p in trimesh.decomposition.convex_decomposition(mesh)]
    except ImportError:
        log.info("%s: neither coacd nor vhacdx is installed; colliding with one convex hull", path)
    except OSError as exc:
        log.warning("%s: cannot use the decomposition cache (%s)", path, exc)
    except Exception as exc:  # a decomposer failing on odd input should not stop a scene
        log.warning("%s: convex decomposition failed (%s); colliding with one convex hull", path, exc)
    return None


def _mug_handle_region(mesh: trimesh.Trimesh) -> np.ndarray | None:
    """(2, 3) canonical box beyond a round body (diameter = z extent, handle to +x), or None.

    Assumes the body is round about a vertical axis and the handle points to +x, so the body
    spans x in [x_min, x_min + z extent]; None when nothing lies beyond that.
    """
    lo, hi = mesh.bounds
    body_diameter = hi[2] - lo[2]
    x0 = lo[0] + body_diameter * (1.0 + HANDLE_GAP)
    if not np.any(mesh.vertices[:, 0] > x0):
        return None
    return np.array([[x0, lo[1], lo[2]], [hi[0], hi[1], hi[2]]])
