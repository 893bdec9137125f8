"""The one place that makes pyrender 0.1.45 work headless with numpy 2 and exact pixels.

Import ``pyrender`` through :func:`import_pyrender`, never directly, so that:

- ``PYOPENGL_PLATFORM`` defaults to ``egl`` (headless Mesa EGL; works with pyrender's PyOpenGL==3.1.0
  pin) unless the user chose a platform; OSMesa needs PyOpenGL>=3.1.7, which conflicts with that pin.
- ``np.infty`` (removed in numpy 2, still used by pyrender for bounds and shadows) exists.
- closing one EGL renderer leaves the others working (see ``_share_egl_display``).
- the main framebuffer is single-sampled: pyrender always renders with 4x MSAA, which blends
  edge pixels, so instance ids read back from the frame would mix at object borders. With one sample
  per pixel every pixel shows exactly one surface, which exact ground truth needs; the colour image
  gets its anti-aliasing from the camera model (a lens blur) instead.
- the lit passes use our own cheaper fragment shader (``shaders/lit_fast.frag``), and
  :func:`freeze_lights` compiles a scene's light counts into it.
- lights are bound in a fixed order (``_order_lights``): pyrender iterates a set of light nodes,
  whose order follows the nodes' memory addresses, and the shader sums the lights in that order,
  so two renderers of one scene in one process gave colours one grey level apart on a few pixels.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from mvrope.errors import RenderBackendError

_pyrender = None


FAST_LIT_SHADER = Path(__file__).resolve().parent / "shaders" / "lit_fast.frag"


def _use_fast_lit_shader() -> None:
    """Lit passes use ``shaders/lit_fast.frag`` (Lambert + normalised Blinn-Phong, our own)
    instead of pyrender's PBR ``mesh.frag``, which costs llvmpipe most of a frame."""
    from pyrender.shader_program import ShaderProgramCache

    original = ShaderProgramCache.get_program
    if getattr(original, "_mvrope_fast", False):
        return

    def get_program(self, vertex_shader, fragment_shader, geometry_shader=None, defines=None):
        if fragment_shader == "mesh.frag":
            fragment_shader = str(FAST_LIT_SHADER)  # os.path.join keeps an absolute path as is
            defines = {**(defines or {}), **getattr(self, "_mvrope_light_defines", {})}  # freeze_lights
        return original(self, vertex_shader, fragment_shader, geometry_shader, defines)

    get_program._mvrope_fast = True
    ShaderProgramCache.get_program = get_program


def _share_egl_display() -> None:
    """Deleting a pyrender EGL renderer terminates the EGL display, which every renderer of the
    process shares, and so breaks all the others; terminate it with the last live renderer only."""
    from pyrender.platforms.egl import EGLPlatform

    init_context, delete_context = EGLPlatform.init_context, EGLPlatform.delete_context
    live = set()

    def init_and_count(self):
        init_context(self)
        live.add(id(self))

    def delete_last_terminates(self):
        live.discard(id(self))
        if not live or self._egl_display is None:
            delete_context(self)
            return
        from OpenGL.EGL import eglDestroyContext

        if self._egl_context is not None:
            eglDestroyContext(self._egl_display, self._egl_context)
            self._egl_context = None
        self._egl_display = None

    EGLPlatform.init_context = init_and_count
    EGLPlatform.delete_context = delete_last_terminates


def _light_order_key(node):
    """Kind, then name, then pose: the same for the same scene whatever the nodes' addresses."""
    return (type(node.light).__name__, node.name or "", tuple(np.round(np.asarray(node.matrix).ravel(), 12)))


def _order_lights(pyrender) -> None:
    """Scene.light_nodes as a list in a fixed order (see the module docstring); pyrender only
    iterates it and takes its length."""
    def light_nodes(scene):
        return sorted(scene.point_light_nodes | scene.spot_light_nodes | scene.directional_light_nodes,
                      key=_light_order_key)

    pyrender.Scene.light_nodes = property(light_nodes)


def import_pyrender():
    """Return the patched ``pyrender`` module (imported once)."""
    global _pyrender
    if _pyrender is not None:
        return _pyrender
    if not os.environ.get("DISPLAY"):
        os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
    if not hasattr(np, "infty"):
        np.infty = np.inf  # numpy 2 removed the alias; pyrender 0.1.45 still uses it
    try:
        import pyrender
        import pyrender.renderer as pyrender_renderer
    except Exception as exc:  # ImportError, or OpenGL failing to find its platform library
        raise RenderBackendError(
            f"cannot import pyrender with PYOPENGL_PLATFORM={os.environ.get('PYOPENGL_PLATFORM')}: "
            f"{exc} (install Mesa EGL: run scripts/setup.sh)") from exc

    multisample = pyrender_renderer.glRenderbufferStorageMultisample

    def single_sample_storage(target, _samples, internal_format, width, height):
        multisample(target, 0, internal_format, width, height)

    pyrender_renderer.glRenderbufferStorageMultisample = single_sample_storage
    _use_fast_lit_shader()
    _order_lights(pyrender)
    if os.environ.get("PYOPENGL_PLATFORM") == "egl":
        _share_egl_display()
    _pyrender = pyrender
    return pyrender


def open_offscreen_renderer(width: int, height: int):
    """A pyrender OffscreenRenderer, or a RenderBackendError saying what to install."""
    pyrender = import_pyrender()
    try:
        return pyrender.OffscreenRenderer(width, height)
    except Exception as exc:  # EGL/OpenGL raise many types: missing library, no device, bad display
        platform = os.environ.get("PYOPENGL_PLATFORM", "the default platform")
        raise RenderBackendError(
            f"cannot open an OpenGL context through {platform}: {type(exc).__name__}: {exc}; headless "
            f"rendering needs Mesa's EGL (scripts/setup.sh installs libegl1 libegl-mesa0 libgl1-mesa-dri)"
        ) from exc


def freeze_lights(renderer, n_directional: int, n_point: int, n_spot: int) -> None:
    """Promise ``renderer`` (an OffscreenRenderer) that its scene's lights never change.

    - The lit shader is compiled for exactly these light counts: constant loop bounds let
      llvmpipe unroll the light loops (see ``shaders/lit_fast.frag``).
    - Each shader program gets the light uniforms once, instead of pyrender setting all of them
      again for every mesh of every frame (~1 ms of Python per frame). GL programs keep their
      uniform values, and with at most ``MAX_N_LIGHTS`` lights of a kind pyrender binds every
      light for every mesh, so the values never differ between meshes.
    """
    from pyrender.constants import MAX_N_LIGHTS

    counts = (n_directional, n_point, n_spot)
    gl_renderer = renderer._renderer
    gl_renderer._program_cache._mvrope_light_defines = dict(zip(
        ("FIXED_N_DIRECTIONAL", "FIXED_N_POINT", "FIXED_N_SPOT"), (min(n, MAX_N_LIGHTS) for n in counts)))
    if max(counts) > MAX_N_LIGHTS:
        return  # pyrender then binds each mesh's nearest lights: per mesh, not once
    # a renderer reused for another scene (``scene_renderer.RenderContext``) binds that scene's
    # lights again: wrap pyrender's own binding, not the previous scene's wrapper
    bind_lighting = getattr(gl_renderer, "_mvrope_bind_lighting", gl_renderer._bind_lighting)
    gl_renderer._mvrope_bind_lighting = bind_lighting
    lit_programs = set()

    def bind_lighting_once(scene, program, node, flags):
        if program not in lit_programs:
            bind_lighting(scene, program, node, flags)
            lit_programs.add(program)

    gl_renderer._bind_lighting = bind_lighting_once
