"""Scenes with everything a pose predictor must not rely on drawn at random (domain randomisation).

What is randomised, per scene: which pool models and how many (``scenes.asset_pool``; each model
has one metric size), layout and tipping, albedo (category-typical or anything), roughness and metallic,
a procedural surface texture (``scenes.object_textures``, UVs from ``scenes.uv_mapping``) and
whether the asset's own part colours stay, distractors, table and floor textures and whether they
are seen at all, the number of lights, their colour temperature, intensity and direction, and
the ambient level. Camera views are drawn per image (``sim.view_sampling``).
Each of these has its own random stream of the scene's seed sequence.
"""

from __future__ import annotations

import colorsys
import dataclasses
from dataclasses import dataclass

import numpy as np

from mvrope.types import CATEGORIES
from scenes.asset_pool import AssetPool
from scenes.build import TIPPABLE_CATEGORIES
from scenes.clutter import sample_distractor_mesh
from scenes.config import TABLE_TEXTURES, LightingConfig
from scenes.layout import Footprint, place_footprints, resting_rotation
from scenes.lighting import sample_lights
from scenes.materials import sample_distractor_material, sample_material
from scenes.object_textures import sample_object_texture
from scenes.scene import Distractor, Material, Scene, SceneObject, SurfaceTexture, Table
from scenes.textures import make_texture
from scenes.uv_mapping import project_uv


@dataclass(frozen=True)
class DomainRandomization:
    """Ranges ([min, max], drawn uniformly) and probabilities of the randomised scene content."""

    objects: tuple[int, int] = (3, 8)
    categories: tuple[str, ...] = CATEGORIES
    area_m: tuple[float, float] = (0.8, 0.6)
    min_gap_m: float = 0.005
    tipped_fraction: float = 0.15
    distractors: tuple[int, int] = (0, 4)
    category_look_fraction: float = 0.5
    """share of objects with a category-typical material (``scenes.materials``); others: any albedo"""
    metallic: tuple[float, float] = (0.0, 0.9)
    roughness: tuple[float, float] = (0.08, 0.95)
    textured_fraction: float = 0.75
    keep_part_colours_fraction: float = 0.5
    texture_repeats: tuple[float, float] = (1.0, 4.0)
    """tiles of a (non-label) texture across the canonical box"""
    fill_lights: tuple[int, int] = (0, 3)
    key_intensity: tuple[float, float] = (1.0, 6.0)
    key_elevation_deg: tuple[float, float] = (10.0, 85.0)
    fill_intensity: tuple[float, float] = (0.3, 4.0)
    ambient: tuple[float, float] = (0.05, 0.5)
    colour_temperature_k: tuple[float, float] = (2500.0, 9000.0)
    table_visible_fraction: float = 0.85
    floor_visible_fraction: float = 0.5
    table_tile_m: tuple[float, float] = (0.15, 0.8)

    def to_dict(self) -> dict:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()}


def _stream(root: np.random.SeedSequence, name: str) -> np.random.Generator:
    key = int.from_bytes(name.encode(), "little") % (2**32)
    return np.random.default_rng(np.random.SeedSequence(root.entropy, spawn_key=(*root.spawn_key, key)))


def kelvin_rgb(temperature_k: float) -> tuple[float, float, float]:
    """Approximate sRGB colour (max channel 1) of a black body at ``temperature_k``
    (Tanner Helland's fit to Mitchell Charity's black-body table, 1000-40000 K)."""
    t = temperature_k / 100.0
    r = 255.0 if t <= 66 else 329.698727446 * (t - 60) ** -0.1332047592
    g = 99.4708025861 * np.log(t) - 161.1195681661 if t <= 66 else 288.1221695283 * (t - 60) ** -0.0755148492
    b = 255.0 if t >= 66 else (0.0 if t <= 19 else 138.5177312231 * np.log(t - 10) - 305.0447927307)
    rgb = np.clip([r, g, b], 0.0, 255.0) / 255.0
    return tuple(float(c) for c in rgb / rgb.max())


def _material(category: str, params: DomainRandomization, rng: np.random.Generator) -> Material:
    if rng.uniform() < params.category_look_fraction:
        return sample_material(category, rng)
    rgb = colorsys.hsv_to_rgb(rng.uniform(0, 1), rng.uniform(0, 1), rng.uniform(0.1, 1.0))
    return Material(tuple(float(c) for c in rgb), metallic=float(rng.uniform(*params.metallic)),
                    roughness=float(rng.uniform(*params.roughness)))


def _texture(asset, params: DomainRandomization, rng: np.random.Generator) -> SurfaceTexture | None:
    if rng.uniform() >= params.textured_fraction:
        return None
    kind, image = sample_object_texture(asset.category, rng)
    uv = project_uv(asset.category, asset.mesh)
    if kind != "label":
        uv = uv * np.float32(rng.uniform(*params.texture_repeats)) + rng.uniform(0, 1, 2).astype(np.float32)
    return SurfaceTexture(image, uv, keep_vertex_colors=bool(rng.uniform() < params.keep_part_colours_fraction))


def _lights(params: DomainRandomization, rng: np.random.Generator):
    config = LightingConfig(key_intensity=params.key_intensity, key_elevation_deg=params.key_elevation_deg,
                            fill_lights=int(rng.integers(params.fill_lights[0], params.fill_lights[1] + 1)),
                            fill_intensity=params.fill_intensity, ambient=params.ambient)
    lights, ambient = sample_lights(config, rng)
    lights = tuple(dataclasses.replace(light, color_rgb=kelvin_rgb(rng.uniform(*params.colour_temperature_k)))
                   for light in lights)
    return lights, ambient


def build_randomized_scene(params: DomainRandomization, pool: AssetPool,
                           seed_sequence: np.random.SeedSequence) -> Scene:
    """A scene of pool models with randomised appearance (see the module docstring), objects at
    their drop poses (not settled); every random draw comes from ``seed_sequence``."""
    pick, layout_rng = _stream(seed_sequence, "assets"), _stream(seed_sequence, "layout")
    look_rng, light_rng = _stream(seed_sequence, "materials"), _stream(seed_sequence, "lighting")
    clutter_rng, table_rng = _stream(seed_sequence, "clutter"), _stream(seed_sequence, "table")

    n = int(pick.integers(params.objects[0], params.objects[1] + 1))
    drawn = []
    for _ in range(n):
        category = params.categories[int(pick.integers(len(params.categories)))]
        k = int(pick.integers(pool.models_per_category))
        drawn.append((pool.get(category, k), pool.scale_m(category, k)))
    footprints = [Footprint(scale * np.concatenate([p.vertices for p in asset.collision_parts]),
                            resting_rotation(asset.category in TIPPABLE_CATEGORIES
                                             and layout_rng.uniform() < params.tipped_fraction))
                  for asset, scale in drawn]
    n_clutter = int(clutter_rng.integers(params.distractors[0], params.distractors[1] + 1))
    clutter_meshes = [sample_distractor_mesh(clutter_rng) for _ in range(n_clutter)]
    footprints += [Footprint(np.asarray(m.vertices), np.eye(3)) for m in clutter_meshes]
    poses = place_footprints(footprints, params.area_m, params.min_gap_m, layout_rng)

    objects = []
    for (asset, scale), T in zip(drawn, poses[:n]):
        if T is None:
            continue
        material = _material(asset.category, params, look_rng)
        objects.append(SceneObject(inst_id=len(objects) + 1, asset=asset, scale_m=scale, T_world_obj=T,
                                   material=material, texture=_texture(asset, params, look_rng)))
    distractors = tuple(Distractor(m, T, sample_distractor_material(look_rng))
                        for m, T in zip(clutter_meshes, poses[n:]) if T is not None)

    texture = TABLE_TEXTURES[int(table_rng.integers(len(TABLE_TEXTURES)))]
    table = Table(size_xy_m=(float(table_rng.uniform(1.0, 1.6)), float(table_rng.uniform(0.7, 1.2))),
                  thickness_m=0.03, texture_rgb=make_texture(texture, table_rng),
                  texture_tile_m=float(table_rng.uniform(*params.table_tile_m)),
                  visible=bool(table_rng.uniform() < params.table_visible_fraction))
    floor_visible = bool(table_rng.uniform() < params.floor_visible_fraction)
    lights, ambient = _lights(params, light_rng)
    background = tuple(float(c) for c in colorsys.hsv_to_rgb(light_rng.uniform(0, 1), light_rng.uniform(0, 0.5),
                                                              light_rng.uniform(0.1, 0.9)))
    return Scene(objects=tuple(objects), table=table, lights=lights, distractors=distractors,
                 ambient_rgb=ambient, background_rgb=background,
                 floor_depth_m=float(table_rng.uniform(0.6, 0.9)), floor_visible=floor_visible)
