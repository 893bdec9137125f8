"""Read colour, ids and depth straight from pyrender's framebuffer, with vectorised conversions.

pyrender's own readback resolves its (here single-sampled, see ``pyrender_compat``) framebuffer
with two blits, reads into fresh buffers and linearises depth with boolean-mask indexing
(~2 ms of a frame); reading the draw framebuffer into preallocated arrays and converting with
whole-array operations gives the same values (bit for bit) in a fraction of that.
"""

from __future__ import annotations

import numpy as np
from OpenGL.GL import (GL_DEPTH_COMPONENT, GL_FLOAT, GL_READ_FRAMEBUFFER, GL_RGBA, GL_UNSIGNED_BYTE,
                       glBindFramebuffer, glReadPixels)


def read_rgba_depth(renderer, width: int, height: int, with_depth: bool = True
                    ) -> tuple[np.ndarray, np.ndarray | None]:
    """Raw buffers of pyrender ``renderer``'s (a ``pyrender.Renderer``) last forward pass, rows
    bottom-up as OpenGL stores them: ((H, W, 4) uint8 RGBA, (H, W) float32 window depth in
    [0, 1] or None). The context must be current; reading waits for the rasteriser to finish."""
    glBindFramebuffer(GL_READ_FRAMEBUFFER, renderer._main_fb_ms)  # single-sampled: nothing to resolve
    rgba = np.empty((height, width, 4), dtype=np.uint8)
    glReadPixels(0, 0, width, height, GL_RGBA, GL_UNSIGNED_BYTE, rgba)
    depth = None
    if with_depth:
        depth = np.empty((height, width), dtype=np.float32)
        glReadPixels(0, 0, width, height, GL_DEPTH_COMPONENT, GL_FLOAT, depth)
    return rgba, depth


def linear_depth_m(window_depth: np.ndarray, znear_m: float, zfar_m: float) -> np.ndarray:
    """(H, W) float32 window depth (bottom-up rows, 1 = nothing drawn) -> (H, W) float32 z-depth (m),
    top-down rows, 0 where nothing was drawn.

    Inverts the perspective projection of ``gl_camera.opencv_projection_matrix``:
    z = 2 n f / (f + n - z_ndc (f - n)) with z_ndc = 2 d - 1, in pyrender's order of float32
    operations, so that the result equals pyrender's own readback bit for bit.
    """
    d = window_depth[::-1]
    z = np.multiply(d, np.float32(2.0))
    z -= np.float32(1.0)
    z *= np.float32(zfar_m - znear_m)
    np.subtract(np.float32(zfar_m + znear_m), z, out=z)
    np.divide(np.float32(2.0 * znear_m * zfar_m), z, out=z)
    z[d == 1.0] = 0.0
    return z
