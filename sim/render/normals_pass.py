"""Surface normals of a rendered view, in the OpenCV camera frame (issue 18, geometry ground truth).

A second, unlit pass over the draw list's geometry (``sim.render.draw_list``) into a float32
framebuffer of its own: each fragment writes its interpolated vertex normal (the one the lit pass
shades with: smooth on surfaces of revolution, the face normal on faceted meshes, the table, the
floor and distractors) turned into the OpenCV camera frame (x right, y down, z forward). The vertex
shader computes ``gl_Position`` as pyrender's ``mesh.vert`` does (``P * V * M * position``; its
instance matrix is the identity here), so the pass covers the same pixels with the same surfaces as
the lit pass's depth. Back faces (drawn only for double-sided materials) get their normal flipped,
so that every normal faces the camera's side of its surface.
"""

from __future__ import annotations

import ctypes

import numpy as np
from OpenGL.GL import (GL_BACK, GL_BLEND, GL_COLOR_ATTACHMENT0, GL_COLOR_BUFFER_BIT, GL_CULL_FACE,
                       GL_DEPTH_ATTACHMENT, GL_DEPTH_BUFFER_BIT, GL_DEPTH_COMPONENT24, GL_DEPTH_TEST,
                       GL_DRAW_FRAMEBUFFER, GL_FALSE, GL_FILL, GL_FLOAT, GL_FRAGMENT_SHADER, GL_FRAMEBUFFER,
                       GL_FRAMEBUFFER_COMPLETE, GL_FRONT_AND_BACK, GL_LESS, GL_READ_FRAMEBUFFER, GL_RENDERBUFFER,
                       GL_RGBA, GL_RGBA32F, GL_TRUE, GL_UNSIGNED_INT, GL_VERTEX_SHADER, glBindFramebuffer,
                       glBindRenderbuffer, glBindVertexArray, glCheckFramebufferStatus, glClear, glClearColor,
                       glCullFace, glDeleteFramebuffers, glDeleteProgram, glDeleteRenderbuffers, glDepthFunc,
                       glDepthMask, glDepthRange, glDisable, glDrawArraysInstanced, glDrawElementsInstanced,
                       glEnable, glFramebufferRenderbuffer, glGenFramebuffers, glGenRenderbuffers,
                       glGetUniformLocation, glPolygonMode, glReadPixels, glRenderbufferStorage,
                       glUniformMatrix3fv, glUniformMatrix4fv, glUseProgram, glViewport)
from OpenGL.GL.shaders import compileProgram, compileShader

from mvrope.errors import RenderBackendError

_TRIANGLES = 4  # GL_TRIANGLES

_VERTEX_SHADER = """
#version 330 core
layout(location = 0) in vec3 position;
layout(location = 1) in vec3 normal;
uniform mat4 M;
uniform mat4 V;
uniform mat4 P;
uniform mat3 R_cv_world;
out vec3 normal_cv;
void main()
{
    gl_Position = P * V * M * vec4(position, 1);
    normal_cv = R_cv_world * (transpose(inverse(mat3(M))) * normal);
}
"""

_FRAGMENT_SHADER = """
#version 330 core
in vec3 normal_cv;
out vec4 frag_normal;
void main()
{
    vec3 n = normalize(normal_cv);
    frag_normal = vec4(gl_FrontFacing ? n : -n, 1.0);
}
"""


def _gl_matrix(T: np.ndarray) -> np.ndarray:
    """A matrix as OpenGL reads it without transposition: float32, column-major."""
    return np.ascontiguousarray(np.asarray(T, dtype=np.float64).T, dtype=np.float32)


class NormalsPass:
    """The normals pass of one draw list (``StaticDrawList``) at one image size; the GL context the
    draw list was built in must be current for every call. Call :meth:`delete` before the context
    goes."""

    def __init__(self, draw_list, width: int, height: int):
        self.width, self.height = width, height
        self._geometry = draw_list.geometry()
        self._program = compileProgram(compileShader(_VERTEX_SHADER, GL_VERTEX_SHADER),
                                       compileShader(_FRAGMENT_SHADER, GL_FRAGMENT_SHADER))
        self._locations = tuple(glGetUniformLocation(self._program, n) for n in ("M", "V", "P", "R_cv_world"))
        self._framebuffer = glGenFramebuffers(1)
        self._colour, self._depth = glGenRenderbuffers(2)
        glBindRenderbuffer(GL_RENDERBUFFER, self._colour)
        glRenderbufferStorage(GL_RENDERBUFFER, GL_RGBA32F, width, height)
        glBindRenderbuffer(GL_RENDERBUFFER, self._depth)
        glRenderbufferStorage(GL_RENDERBUFFER, GL_DEPTH_COMPONENT24, width, height)
        glBindRenderbuffer(GL_RENDERBUFFER, 0)
        glBindFramebuffer(GL_FRAMEBUFFER, self._framebuffer)
        glFramebufferRenderbuffer(GL_FRAMEBUFFER, GL_COLOR_ATTACHMENT0, GL_RENDERBUFFER, self._colour)
        glFramebufferRenderbuffer(GL_FRAMEBUFFER, GL_DEPTH_ATTACHMENT, GL_RENDERBUFFER, self._depth)
        status = glCheckFramebufferStatus(GL_FRAMEBUFFER)
        glBindFramebuffer(GL_FRAMEBUFFER, 0)
        if status != GL_FRAMEBUFFER_COMPLETE:
            self.delete()
            raise RenderBackendError(f"the normals framebuffer is incomplete (status {status:#x}): "
                                     "this OpenGL driver has no float32 colour renderbuffers")

    def render(self, T_gl_cam_world: np.ndarray, P: np.ndarray, R_cv_world: np.ndarray) -> np.ndarray:
        """(H, W, 3) float32 unit normals in the OpenCV camera frame, top-down rows, 0 where nothing
        was drawn, of the view with view matrix ``T_gl_cam_world`` (world -> OpenGL camera),
        projection ``P`` and ``R_cv_world`` (3x3, world -> OpenCV camera rotation)."""
        glBindFramebuffer(GL_DRAW_FRAMEBUFFER, self._framebuffer)
        glViewport(0, 0, self.width, self.height)
        glEnable(GL_DEPTH_TEST)
        glDepthMask(GL_TRUE)
        glDepthFunc(GL_LESS)
        glDepthRange(0.0, 1.0)
        glDisable(GL_BLEND)
        glPolygonMode(GL_FRONT_AND_BACK, GL_FILL)
        glCullFace(GL_BACK)
        glClearColor(0.0, 0.0, 0.0, 0.0)
        glClear(GL_COLOR_BUFFER_BIT | GL_DEPTH_BUFFER_BIT)
        glUseProgram(self._program)
        loc_M, loc_V, loc_P, loc_R = self._locations
        glUniformMatrix4fv(loc_V, 1, GL_FALSE, _gl_matrix(T_gl_cam_world))
        glUniformMatrix4fv(loc_P, 1, GL_FALSE, _gl_matrix(P))
        glUniformMatrix3fv(loc_R, 1, GL_FALSE, _gl_matrix(R_cv_world))
        for g in self._geometry:
            glUniformMatrix4fv(loc_M, 1, GL_FALSE, g.M_gl)
            if g.double_sided:
                glDisable(GL_CULL_FACE)
            else:
                glEnable(GL_CULL_FACE)
            glBindVertexArray(g.vertex_array)
            if g.indexed:
                glDrawElementsInstanced(_TRIANGLES, g.count, GL_UNSIGNED_INT, ctypes.c_void_p(0), 1)
            else:
                glDrawArraysInstanced(_TRIANGLES, 0, g.count, 1)
        glBindVertexArray(0)
        glUseProgram(0)
        glBindFramebuffer(GL_READ_FRAMEBUFFER, self._framebuffer)
        rgba = np.empty((self.height, self.width, 4), dtype=np.float32)
        glReadPixels(0, 0, self.width, self.height, GL_RGBA, GL_FLOAT, rgba)
        glBindFramebuffer(GL_FRAMEBUFFER, 0)
        normals = rgba[::-1, :, :3].copy()
        normals[rgba[::-1, :, 3] == 0] = 0.0
        return normals

    def delete(self) -> None:
        if self._framebuffer is not None:
            glDeleteFramebuffers(1, [self._framebuffer])
            glDeleteRenderbuffers(2, [self._colour, self._depth])
            glDeleteProgram(self._program)
            self._framebuffer = None
