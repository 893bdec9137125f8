"""The lit pass of a static pyrender scene, drawn without pyrender's per-frame Python.

pyrender's forward pass looks every uniform up by name, rebinds every light and material and
re-checks the scene for new meshes and textures, for every mesh of every frame (~3 ms of Python
per frame here, more on a busy machine). Once a first pyrender render has uploaded the meshes,
compiled the programs and bound the lights (programs keep their uniform values, see
``pyrender_compat.freeze_lights``), a scene whose meshes, materials and lights never change needs
only: per program the camera, per mesh its model matrix and material. :class:`StaticDrawList`
issues exactly those calls, with the uniform locations looked up once.

Supported is what ``sim.render.scene_renderer`` builds: opaque metallic-roughness materials with
at most a base colour texture, triangles, no instancing. Anything else is refused at construction.
"""

from __future__ import annotations

import ctypes
from dataclasses import dataclass

import numpy as np
from OpenGL.GL import (GL_BACK, GL_BLEND, GL_COLOR_BUFFER_BIT, GL_CULL_FACE, GL_DEPTH_BUFFER_BIT, GL_DEPTH_TEST,
                       GL_DRAW_FRAMEBUFFER, GL_FALSE, GL_FILL, GL_FRONT_AND_BACK, GL_LESS, GL_TEXTURE0, GL_TRUE,
                       GL_UNSIGNED_INT, glActiveTexture, glBindFramebuffer, glBindTexture, glBindVertexArray,
                       glClear, glClearColor, glCullFace, glDepthFunc, glDepthMask, glDepthRange, glDisable,
                       glDrawArraysInstanced, glDrawElementsInstanced, glEnable, glFlush, glGetUniformLocation,
                       glPolygonMode, glUniform1f, glUniform1i, glUniform3fv, glUniform4fv, glUniformMatrix4fv,
                       glUseProgram, glViewport)

from mvrope.errors import RenderBackendError

_TRIANGLES = 4  # pyrender.GLTF.TRIANGLES == GL_TRIANGLES


def _gl_matrix(T: np.ndarray) -> np.ndarray:
    """A 4x4 matrix as OpenGL reads it without transposition: float32, column-major."""
    return np.ascontiguousarray(np.asarray(T, dtype=np.float64).T, dtype=np.float32)


@dataclass(frozen=True)
class _Draw:
    """One primitive's draw call and the uniforms it sets (locations in its program)."""

    program_id: int
    vertex_array: int
    count: int
    indexed: bool
    double_sided: bool
    texture: object | None  # pyrender.Texture or None
    M_gl: np.ndarray
    base_color: np.ndarray
    metallic: float
    roughness: float
    emissive: np.ndarray
    locations: tuple[int, int, int, int, int, int]  # M, base colour, metallic, roughness, emissive, texture


class StaticDrawList:
    """The draw calls of every visible primitive of ``scene`` (a pyrender.Scene), for
    ``gl_renderer`` (a pyrender.Renderer that has rendered ``scene`` once, with lighting).

    ``rank(node)`` orders the draws: ascending rank, then nearest node origin first.
    """

    def __init__(self, gl_renderer, scene, rank):
        import pyrender
        from pyrender.constants import ProgramFlags, RenderFlags, TexFlags

        flags = RenderFlags.RGBA | RenderFlags.OFFSCREEN
        draws, ranks, origins, camera_locations = [], [], [], {}
        for node in sorted(scene.mesh_nodes, key=lambda n: n.name or ""):
            if not node.mesh.is_visible:
                continue
            pose = scene.get_pose(node)
            for primitive in node.mesh.primitives:
                material = primitive.material
                if not (isinstance(material, pyrender.MetallicRoughnessMaterial) and material.alphaMode == "OPAQUE"
                        and material.tex_flags & ~TexFlags.BASE_COLOR == 0 and primitive.mode == _TRIANGLES
                        and primitive.poses is None and primitive._vaid is not None):
                    raise RenderBackendError(f"mesh node {node.name!r}: not a static opaque triangle mesh with at "
                                             f"most a base colour texture, or not uploaded yet")
                program = gl_renderer._get_primitive_program(primitive, flags, ProgramFlags.USE_MATERIAL)
                pid = program._program_id
                if pid not in camera_locations:
                    camera_locations[pid] = tuple(glGetUniformLocation(pid, name) for name in ("V", "P", "cam_pos"))
                names = ("M", "material.base_color_factor", "material.metallic_factor",
                         "material.roughness_factor", "material.emissive_factor", "material.base_color_texture")
                has_texture = bool(material.tex_flags & TexFlags.BASE_COLOR)
                draws.append(_Draw(
                    program_id=pid, vertex_array=primitive._vaid,
                    count=primitive.indices.size if primitive.indices is not None else len(primitive.positions),
                    indexed=primitive.indices is not None, double_sided=bool(material.doubleSided),
                    texture=material.baseColorTexture if has_texture else None, M_gl=_gl_matrix(pose),
                    base_color=np.asarray(material.baseColorFactor, dtype=np.float32),
                    metallic=float(material.metallicFactor), roughness=float(material.roughnessFactor),
                    emissive=np.asarray(material.emissiveFactor, dtype=np.float32),
                    locations=tuple(glGetUniformLocation(pid, name) for name in names)))
                ranks.append(rank(node))
                origins.append(pose[:3, 3])
        self._draws = draws
        self._ranks = np.asarray(ranks, dtype=np.float64)
        self._origins = np.asarray(origins, dtype=np.float64).reshape(-1, 3)
        self._camera_locations = camera_locations

    def geometry(self) -> tuple["_Draw", ...]:
        """Every draw (vertex array, element count, model matrix, sidedness), for passes with
        programs of their own (``sim.render.normals_pass``)."""
        return tuple(self._draws)

    def draw(self, framebuffer: int, width: int, height: int, bg_rgba, T_gl_cam_world: np.ndarray,
             P: np.ndarray, cam_position_world: np.ndarray) -> None:
        """Clear ``framebuffer`` to ``bg_rgba`` and draw the scene seen through view matrix
        ``T_gl_cam_world`` (world -> OpenGL camera) and projection ``P``; the context must be
        current. Returns once the draws are queued (glFlush), before the rasteriser finishes."""
        glBindFramebuffer(GL_DRAW_FRAMEBUFFER, framebuffer)
        glViewport(0, 0, width, height)
        glEnable(GL_DEPTH_TEST)
        glDepthMask(GL_TRUE)
        glDepthFunc(GL_LESS)
        glDepthRange(0.0, 1.0)
        glDisable(GL_BLEND)  # opaque: the alpha channel (instance ids) is written as is
        glPolygonMode(GL_FRONT_AND_BACK, GL_FILL)
        glCullFace(GL_BACK)
        glClearColor(*bg_rgba)
        glClear(GL_COLOR_BUFFER_BIT | GL_DEPTH_BUFFER_BIT)
        V_gl, P_gl = _gl_matrix(T_gl_cam_world), _gl_matrix(P)
        cam = np.asarray(cam_position_world, dtype=np.float32)
        distance = np.linalg.norm(self._origins - np.asarray(cam_position_world, dtype=np.float64), axis=1)
        current_program = None
        for k in np.lexsort((distance, self._ranks)).tolist():
            d = self._draws[k]
            if d.program_id != current_program:
                current_program = d.program_id
                glUseProgram(current_program)
                loc_V, loc_P, loc_cam = self._camera_locations[current_program]
                glUniformMatrix4fv(loc_V, 1, GL_FALSE, V_gl)
                glUniformMatrix4fv(loc_P, 1, GL_FALSE, P_gl)
                glUniform3fv(loc_cam, 1, cam)
            loc_M, loc_base, loc_metal, loc_rough, loc_emissive, loc_texture = d.locations
            glUniformMatrix4fv(loc_M, 1, GL_FALSE, d.M_gl)
            glUniform4fv(loc_base, 1, d.base_color)
            glUniform1f(loc_metal, d.metallic)
            glUniform1f(loc_rough, d.roughness)
            glUniform3fv(loc_emissive, 1, d.emissive)
            if d.texture is not None:
                glActiveTexture(GL_TEXTURE0)
                glBindTexture(d.texture.tex_type, d.texture._texid)
                glUniform1i(loc_texture, 0)
            if d.double_sided:
                glDisable(GL_CULL_FACE)
            else:
                glEnable(GL_CULL_FACE)
            glBindVertexArray(d.vertex_array)
            if d.indexed:
                glDrawElementsInstanced(_TRIANGLES, d.count, GL_UNSIGNED_INT, ctypes.c_void_p(0), 1)
            else:
                glDrawArraysInstanced(_TRIANGLES, 0, d.count, 1)
        glBindVertexArray(0)
        glUseProgram(0)
        glFlush()
