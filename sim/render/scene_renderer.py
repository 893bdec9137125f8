"""Render a settled scene with pyrender: colour, depth and instance ids in ONE pass.

Instance ids travel in the alpha channel: every object's material has alpha = inst_id / 255 and
opaque blending (pyrender's OPAQUE mode writes alpha unblended), the table, floor and distractors
have alpha 1 (id 255 = background). With single-sample framebuffers (see ``pyrender_compat``)
each pixel's colour, depth and id come from the same surface, so the NOCS map computed from depth,
ids and poses (``sim.render.nocs_map``) is exact.

Per frame, pyrender only holds the GL objects: ``sim.render.draw_list`` issues the draws and
``sim.render.framebuffer`` reads colour, ids and depth back (pyrender's own per-frame Python and
readback cost ~4 ms more per frame on the 2-core machine of issue 2).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import trimesh

from mvrope.geometry.transforms import invert_transform
from mvrope.types import Intrinsics
from scenes.scene import Material, Scene, SceneObject
from scenes.textures import make_texture
from sim.render.draw_list import StaticDrawList
from sim.render.framebuffer import linear_depth_m, read_rgba_depth
from sim.render.gl_camera import gl_pose_from_cv, make_opencv_camera, opencv_projection_matrix
from sim.render.normals_pass import NormalsPass
from sim.render.pyrender_compat import freeze_lights, import_pyrender, open_offscreen_renderer

SMOOTH_CATEGORIES = frozenset({"bottle", "bowl", "can", "mug"})
"""Surfaces of revolution get smooth normals; boxy categories keep their sharp edges."""
FLOOR_SIZE_M = 12.0


@dataclass(frozen=True)
class RenderedFrame:
    """One rendered view.

    color_rgb : (H, W, 3) uint8, after the lens blur
    depth_m : (H, W) float32, z-depth along the optical axis (m), 0 where nothing was hit
    inst_ids : (H, W) uint8, object instance id, 255 on table, floor, distractors and sky
    """

    color_rgb: np.ndarray
    depth_m: np.ndarray
    inst_ids: np.ndarray


def _pyrender_material(pyrender, material: Material, alpha: float, texture=None):
    return pyrender.MetallicRoughnessMaterial(
        baseColorFactor=[*(float(c) for c in material.base_color_rgb), float(alpha)],
        metallicFactor=float(material.metallic), roughnessFactor=float(material.roughness),
        baseColorTexture=texture, alphaMode="OPAQUE", doubleSided=False)


def _textured_quad(pyrender, size_xy: tuple[float, float], z: float, image: np.ndarray, tile_m: float,
                   alpha: float):
    """A quad at height z facing +z, centred on the origin, with ``image`` tiled every tile_m."""
    hx, hy = size_xy[0] / 2, size_xy[1] / 2
    positions = np.array([[-hx, -hy, z], [hx, -hy, z], [hx, hy, z], [-hx, hy, z]], dtype=np.float32)
    uv = (positions[:, :2] / tile_m).astype(np.float32)
    normals = np.tile(np.array([0.0, 0.0, 1.0], dtype=np.float32), (4, 1))
    sampler = pyrender.Sampler(magFilter=pyrender.GLTF.LINEAR, minFilter=pyrender.GLTF.LINEAR_MIPMAP_LINEAR,
                               wrapS=pyrender.GLTF.REPEAT, wrapT=pyrender.GLTF.REPEAT)
    texture = pyrender.Texture(source=image, source_channels="RGB", sampler=sampler)
    white = Material((1.0, 1.0, 1.0), metallic=0.0, roughness=0.7)
    primitive = pyrender.Primitive(positions=positions, normals=normals, texcoord_0=uv,
                                   indices=np.array([[0, 1, 2], [0, 2, 3]], dtype=np.uint32),
                                   material=_pyrender_material(pyrender, white, alpha, texture))
    return pyrender.Mesh([primitive])


def _repeat_texture(pyrender, image_rgb: np.ndarray):
    sampler = pyrender.Sampler(magFilter=pyrender.GLTF.LINEAR, minFilter=pyrender.GLTF.LINEAR_MIPMAP_LINEAR,
                               wrapS=pyrender.GLTF.REPEAT, wrapT=pyrender.GLTF.REPEAT)
    return pyrender.Texture(source=image_rgb, source_channels="RGB", sampler=sampler)


def _textured_object_mesh(pyrender, obj: SceneObject, material, smooth: bool):
    """An object's mesh carrying the texture's per-corner UVs, with smooth or face normals and the
    asset's vertex colours unless the texture drops them.

    Smooth meshes get one vertex per distinct (mesh vertex, UV) pair, so only the seam and the
    poles of a cylindrical projection are duplicated (measured: ~3 ms less vertex work per 640x480
    view than one vertex per corner); faceted ones one vertex per face corner (face normals)."""
    mesh = obj.asset.mesh
    faces = np.asarray(mesh.faces)
    uv = obj.texture.uv.reshape(-1, 2)
    corner_vertex = faces.ravel()
    indices = None
    if smooth:
        keys = np.empty(len(corner_vertex), dtype=[("vertex", "<i8"), ("u", "<f4"), ("v", "<f4")])
        keys["vertex"], keys["u"], keys["v"] = corner_vertex, uv[:, 0], uv[:, 1]
        _, first, inverse = np.unique(keys.view("V16"), return_index=True, return_inverse=True)
        corner_vertex, uv = corner_vertex[first], uv[first]
        indices = inverse.reshape(-1, 3).astype(np.uint32)
        normals = np.asarray(mesh.vertex_normals)[corner_vertex]
    else:
        normals = np.repeat(np.asarray(mesh.face_normals), 3, axis=0)
    positions = (obj.scale_m * np.asarray(mesh.vertices)[corner_vertex]).astype(np.float32)
    colors = None
    if obj.texture.keep_vertex_colors and mesh.visual.kind == "vertex":
        colors = (np.asarray(mesh.visual.vertex_colors)[corner_vertex] / 255.0).astype(np.float32)
    primitive = pyrender.Primitive(positions=positions, normals=normals.astype(np.float32), texcoord_0=uv,
                                   color_0=colors, indices=indices, material=material)
    return pyrender.Mesh([primitive])


class RenderContext:
    """One offscreen OpenGL context that many :class:`SceneRenderer` s use in turn, so that a
    data set of many scenes opens one context and compiles its shader programs once.
    Use as a context manager; the renderers that borrow it must not outlive it."""

    def __init__(self, width: int, height: int):
        self.width, self.height = width, height
        self.offscreen = open_offscreen_renderer(width, height)

    def close(self):
        if self.offscreen is not None:
            self.offscreen.delete()
            self.offscreen = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _draw_rank(node) -> int:
    """Draw order for the depth test to reject hidden fragments before they are shaded.

    pyrender sorts opaque meshes back to front and treats meshes with alpha < 1 (here: every
    object, whose alpha carries its id) as transparent, drawn last; that shades the whole table
    and floor under every object. All meshes here are opaque, so draw the objects (and
    distractors), nearest first, then the table top, the slab under it (whose top face the table
    top hides; drawn first, it would be shaded in full and then overdrawn) and the floor
    (measured: ~1.4x faster lit passes).
    """
    return {"table_top": 1, "table_slab": 2, "floor": 3}.get(node.name, 0)


class SceneRenderer:
    """Renders one scene from many camera poses. Objects stay where ``T_world_obj`` puts them.

    Parameters
    ----------
    scene : the scene (materials, table, lights)
    T_world_obj : inst_id -> (4, 4) object pose (settled)
    T_world_distractor : poses of ``scene.distractors`` in order
    intrinsics : the camera (OpenCV convention)
    blur_sigma_px : Gaussian lens blur of the colour image (px); 0 disables it
    """

    def __init__(self, scene: Scene, T_world_obj: dict[int, np.ndarray],
                 T_world_distractor: tuple[np.ndarray, ...], intrinsics: Intrinsics,
                 blur_sigma_px: float = 0.6, znear_m: float = 0.02, zfar_m: float = 20.0,
                 floor_rng: np.random.Generator | None = None, context: RenderContext | None = None):
        pyrender = import_pyrender()
        self._pyrender = pyrender
        self.intrinsics = intrinsics
        self.blur_sigma_px = blur_sigma_px
        self._scene = pyrender.Scene(bg_color=[*scene.background_rgb, 1.0],
                                     ambient_light=list(scene.ambient_rgb))
        for obj in scene.objects:
            material = _pyrender_material(pyrender, obj.material, obj.inst_id / 255.0,
                                          None if obj.texture is None else _repeat_texture(pyrender,
                                                                                           obj.texture.image_rgb))
            smooth = obj.asset.category in SMOOTH_CATEGORIES
            if obj.texture is None:
                mesh = obj.asset.mesh.copy()
                mesh.apply_scale(obj.scale_m)
                pm = pyrender.Mesh.from_trimesh(mesh, material=material, smooth=smooth)
            else:
                pm = _textured_object_mesh(pyrender, obj, material, smooth)
            self._scene.add(pm, pose=T_world_obj[obj.inst_id], name=f"object_{obj.inst_id}")
        for i, (d, T) in enumerate(zip(scene.distractors, T_world_distractor)):
            pm = pyrender.Mesh.from_trimesh(d.mesh, material=_pyrender_material(pyrender, d.material, 1.0),
                                            smooth=False)
            self._scene.add(pm, pose=T, name=f"distractor_{i}")
        self._add_table(scene, floor_rng if floor_rng is not None else np.random.default_rng(0))
        for light in scene.lights:
            color = list(light.color_rgb)
            if light.kind == "directional":
                node = pyrender.DirectionalLight(color=color, intensity=light.intensity)
            elif light.kind == "point":
                node = pyrender.PointLight(color=color, intensity=light.intensity)
            else:
                node = pyrender.SpotLight(color=color, intensity=light.intensity)
            self._scene.add(node, pose=light.T_world_light)
        self._camera_node = self._scene.add(make_opencv_camera(intrinsics, znear_m, zfar_m), pose=np.eye(4))
        if context is not None and (context.width, context.height) != (intrinsics.width, intrinsics.height):
            raise ValueError(f"render context is {context.width}x{context.height}, the camera "
                             f"{intrinsics.width}x{intrinsics.height}")
        self._context = context
        self._renderer = context.offscreen if context is not None else open_offscreen_renderer(
            intrinsics.width, intrinsics.height)
        self._renderer._renderer._sorted_mesh_nodes = self._front_to_back
        kinds = [light.kind for light in scene.lights]
        n_directional, n_point = kinds.count("directional"), kinds.count("point")
        freeze_lights(self._renderer, n_directional, n_point, len(kinds) - n_directional - n_point)
        # one pyrender pass uploads meshes and textures, compiles the programs and binds the
        # lights; every later frame is drawn by the draw list (``sim.render.draw_list``)
        self._renderer.render(self._scene, flags=pyrender.RenderFlags.RGBA)
        self._draw_list = StaticDrawList(self._renderer._renderer, self._scene, _draw_rank)
        self._normals_pass: NormalsPass | None = None

    def _front_to_back(self, scene):
        """pyrender's draw order for this scene: the draw list's (see ``_draw_rank``)."""
        cam = scene.get_pose(scene.main_camera_node)[:3, 3]
        return sorted(scene.mesh_nodes, key=lambda n: (_draw_rank(n),
                                                       float(np.linalg.norm(scene.get_pose(n)[:3, 3] - cam))))

    def _add_table(self, scene: Scene, floor_rng: np.random.Generator):
        pyrender = self._pyrender
        table = scene.table
        if table.visible:
            self._add_table_meshes(table)
        floor = make_texture("checker" if floor_rng.uniform() < 0.3 else "marble", floor_rng)
        if scene.floor_visible:
            self._scene.add(_textured_quad(pyrender, (FLOOR_SIZE_M, FLOOR_SIZE_M), -scene.floor_depth_m, floor,
                                           0.8, 1.0), name="floor")

    def _add_table_meshes(self, table):
        pyrender = self._pyrender
        self._scene.add(_textured_quad(pyrender, table.size_xy_m, 0.0, table.texture_rgb,
                                       table.texture_tile_m, 1.0), name="table_top")
        slab = trimesh.creation.box(extents=[table.size_xy_m[0], table.size_xy_m[1], table.thickness_m])
        slab.apply_translation([0.0, 0.0, -table.thickness_m / 2 - 1e-4])
        edge_colour = Material(tuple(float(c) for c in table.texture_rgb.reshape(-1, 3).mean(0) / 255 * 0.7))
        self._scene.add(pyrender.Mesh.from_trimesh(slab, material=_pyrender_material(pyrender, edge_colour, 1.0),
                                                   smooth=False), name="table_slab")

    def render(self, T_world_cam: np.ndarray, intrinsics: Intrinsics | None = None,
               background_rgb: np.ndarray | None = None) -> RenderedFrame:
        """Render the view of an OpenCV camera at T_world_cam (camera-to-world, 4x4).

        intrinsics : this view's camera (same image size), default the renderer's;
        background_rgb : (H, W, 3) uint8 image put, before the lens blur, where nothing was drawn
            (depth 0), in place of the scene's background colour
        """
        self._submit(T_world_cam, intrinsics)
        return self._convert(*self._read(with_depth=True), background_rgb)

    def render_color(self, T_world_cam: np.ndarray) -> np.ndarray:
        """Only the (H, W, 3) uint8 colour image (after the lens blur) of the view at T_world_cam:
        what a stereo right view needs; skips reading and converting depth and ids."""
        self._submit(T_world_cam)
        rgba, _ = self._read(with_depth=False)
        return self._color(cv2.flip(rgba, 0))

    def render_normals(self, T_world_cam: np.ndarray, intrinsics: Intrinsics | None = None) -> np.ndarray:
        """(H, W, 3) float32 unit surface normals in the OpenCV camera frame of the view at
        T_world_cam, 0 where nothing was drawn: the surfaces :meth:`render` shades, pixel for pixel
        (``sim.render.normals_pass``)."""
        T_world_gl, P = self._view(T_world_cam, intrinsics)
        if self._normals_pass is None:
            self._normals_pass = NormalsPass(self._draw_list, self.intrinsics.width, self.intrinsics.height)
        R_cv_world = np.asarray(T_world_cam, dtype=np.float64)[:3, :3].T
        return self._normals_pass.render(invert_transform(T_world_gl), P, R_cv_world)

    def _view(self, T_world_cam: np.ndarray, intrinsics: Intrinsics | None) -> tuple[np.ndarray, np.ndarray]:
        """(pyrender camera pose, projection) of one view; makes the context current."""
        T_world_gl = gl_pose_from_cv(np.asarray(T_world_cam, dtype=np.float64))
        self._scene.set_pose(self._camera_node, T_world_gl)  # for pyrender passes on this scene
        self._renderer._platform.make_current()
        camera = self._camera_node.camera
        if intrinsics is None:
            return T_world_gl, camera.get_projection_matrix()
        if (intrinsics.width, intrinsics.height) != (self.intrinsics.width, self.intrinsics.height):
            raise ValueError("a view's intrinsics must keep the renderer's image size")
        return T_world_gl, opencv_projection_matrix(intrinsics, camera.znear, camera.zfar)

    def _submit(self, T_world_cam: np.ndarray, intrinsics: Intrinsics | None = None) -> None:
        """Queue the drawing of one view (returns before the rasteriser has finished)."""
        T_world_gl, P = self._view(T_world_cam, intrinsics)
        self._draw_list.draw(self._renderer._renderer._main_fb_ms, self.intrinsics.width, self.intrinsics.height,
                             self._scene.bg_color, invert_transform(T_world_gl), P, T_world_gl[:3, 3])

    def _read(self, with_depth: bool) -> tuple[np.ndarray, np.ndarray | None]:
        """The raw buffers of the view ``_submit`` queued (its context is still current)."""
        return read_rgba_depth(self._renderer._renderer, self.intrinsics.width, self.intrinsics.height,
                               with_depth)

    def _color(self, rgba: np.ndarray) -> np.ndarray:
        color = cv2.cvtColor(rgba, cv2.COLOR_RGBA2RGB)
        if self.blur_sigma_px > 0:
            color = cv2.GaussianBlur(color, (0, 0), self.blur_sigma_px, borderType=cv2.BORDER_REPLICATE)
        return color

    def _convert(self, rgba_bottom_up: np.ndarray, window_depth: np.ndarray,
                 background_rgb: np.ndarray | None = None) -> RenderedFrame:
        rgba = cv2.flip(rgba_bottom_up, 0)
        camera = self._camera_node.camera
        depth_m = linear_depth_m(window_depth, camera.znear, camera.zfar)
        inst_ids = cv2.extractChannel(rgba, 3)
        if background_rgb is not None:
            empty = depth_m == 0
            rgba[..., :3][empty] = background_rgb[empty]
        return RenderedFrame(color_rgb=self._color(rgba), inst_ids=inst_ids, depth_m=depth_m)

    def close(self):
        if self._normals_pass is not None and self._renderer is not None:
            self._renderer._platform.make_current()
            self._normals_pass.delete()
            self._normals_pass = None
        if self._renderer is not None and self._context is None:
            self._renderer.delete()
        self._renderer = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
