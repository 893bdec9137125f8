"""What a built scene holds: objects with metric size and pose, the table, lights, camera.

A :class:`Scene` says *what* is there; ``sim/`` turns it into physics, pixels and sensor readings.
World frame: z up, table top at z = 0 (../shared/CONTRACT.md).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import trimesh

from scenes.asset import ObjectAsset


@dataclass(frozen=True)
class Material:
    """A PBR material (glTF metallic-roughness). base_color_rgb in [0, 1], linear."""

    base_color_rgb: tuple[float, float, float]
    metallic: float = 0.0
    roughness: float = 0.6


@dataclass(frozen=True)
class SurfaceTexture:
    """A colour texture on an object, mapped by per-face-corner UVs (``scenes.uv_mapping``).

    image_rgb : (h, w, 3) uint8, multiplies the material's base colour (and vertex colours);
        sampled with wrap-around, so UVs outside [0, 1] tile it
    uv : (F, 3, 2) float32 texture coordinates of each corner of each face of the asset's mesh
    keep_vertex_colors : whether the asset's vertex colours still multiply the colour
    """

    image_rgb: np.ndarray
    uv: np.ndarray
    keep_vertex_colors: bool = True


@dataclass(frozen=True)
class SceneObject:
    """One object instance in the scene.

    inst_id : instance id written to the mask (1..254)
    asset : canonical-frame geometry
    scale_m : metric length of the canonical box diagonal (m); metric point = scale_m * canonical
    T_world_obj : (4, 4) float64 rigid pose of the canonical frame in the world
    material : surface appearance
    texture : optional colour texture on top of the material (None: material and vertex colours)
    """

    inst_id: int
    asset: ObjectAsset
    scale_m: float
    T_world_obj: np.ndarray
    material: Material
    texture: SurfaceTexture | None = None

    def __post_init__(self):
        if not 1 <= self.inst_id <= 254:
            raise ValueError(f"inst_id must be in 1..254, got {self.inst_id}")
        if not self.scale_m > 0:
            raise ValueError(f"scale_m must be positive, got {self.scale_m}")

    @property
    def metric_extents(self) -> np.ndarray:
        """(3,) metric box extents (m) along the canonical axes."""
        return self.scale_m * self.asset.nocs_extents


@dataclass(frozen=True)
class Table:
    """A box-shaped table whose top face is the world plane z = 0, centred on the origin.

    size_xy_m : (2,) top face size (m); thickness_m : slab thickness (m);
    texture_rgb : (H, W, 3) uint8 image tiled over the top; texture_tile_m : tile size (m);
    visible : False keeps the table in the physics but leaves it out of the images
    """

    size_xy_m: tuple[float, float]
    thickness_m: float
    texture_rgb: np.ndarray
    texture_tile_m: float
    visible: bool = True


@dataclass(frozen=True)
class Light:
    """A light: kind "directional" | "point" | "spot", pose T_world_light (light looks down -z of
    its OpenGL frame, as pyrender's lights do), colour in [0, 1], intensity (pyrender units)."""

    kind: str
    T_world_light: np.ndarray
    color_rgb: tuple[float, float, float]
    intensity: float


@dataclass(frozen=True)
class Distractor:
    """Clutter that is not a NOCS instance (mask 255 on it): a mesh in metres, posed in the world."""

    mesh: trimesh.Trimesh
    T_world_mesh: np.ndarray
    material: Material


@dataclass(frozen=True)
class Scene:
    objects: tuple[SceneObject, ...]
    table: Table
    lights: tuple[Light, ...]
    distractors: tuple[Distractor, ...] = field(default_factory=tuple)
    ambient_rgb: tuple[float, float, float] = (0.3, 0.3, 0.3)
    background_rgb: tuple[float, float, float] = (0.5, 0.5, 0.5)
    floor_depth_m: float = 0.75
    """How far below the table top (z = 0) the floor is (m)."""
    floor_visible: bool = True
    """False leaves the floor out of the images (the background shows instead)."""
