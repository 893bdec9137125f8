"""The renderer's pixel convention is OpenCV's, to a tenth of a pixel (issue 2); its fast paths
(depth readback, compiled-in light counts, several renderers) give what pyrender gives."""

import numpy as np
import pytest
import trimesh
from scipy.ndimage import binary_erosion

from mvrope.geometry.camera import backproject_depth_map
from mvrope.geometry.transforms import make_transform, rotation_about_axis
from mvrope.types import Intrinsics
from sim.render.framebuffer import linear_depth_m
from sim.render.gl_camera import gl_pose_from_cv, make_opencv_camera, opencv_projection_matrix
from sim.render.pyrender_compat import freeze_lights, import_pyrender

PIXEL_TOL = 0.1
"""The issue's bound on where a point lands against where the intrinsics project it (px)."""

# fx != fy, cx, cy off-centre, W != H: catches swapped axes and half-pixel slips
INTR = Intrinsics(fx=520.0, fy=505.0, cx=331.7, cy=228.4, width=640, height=480)


def render(meshes_and_poses, T_world_cam=np.eye(4), intr=INTR):
    pyrender = import_pyrender()
    scene = pyrender.Scene(bg_color=[0, 0, 0, 1.0], ambient_light=[1, 1, 1])
    for k, (mesh, pose) in enumerate(meshes_and_poses, start=1):
        material = pyrender.MetallicRoughnessMaterial(baseColorFactor=[1.0, 1.0, 1.0, k / 255.0])
        scene.add(pyrender.Mesh.from_trimesh(mesh, material=material), pose=pose)
    scene.add(make_opencv_camera(intr), pose=gl_pose_from_cv(T_world_cam))
    renderer = pyrender.OffscreenRenderer(intr.width, intr.height)
    try:
        rgba, depth = renderer.render(scene, flags=pyrender.RenderFlags.RGBA)
    finally:
        renderer.delete()
    return rgba[..., 3], depth


@pytest.mark.parametrize("point", [(0.0, 0.0, 1.0), (0.15, 0.08, 0.9), (-0.25, -0.12, 1.3)])
def test_small_object_lands_on_the_pixel_the_intrinsics_give(point):
    # A small sphere: its silhouette centroid is the projection of its centre up to a perspective
    # bias of order (r/z)^2 * offset (< 0.01 px here) and the sampling noise of ~1500 pixels.
    sphere = trimesh.creation.icosphere(subdivisions=5, radius=0.02 * point[2])
    ids, _ = render([(sphere, make_transform(np.eye(3), point))])
    rows, cols = np.nonzero(ids == 1)
    x, y, z = point
    expected = np.array([INTR.fx * x / z + INTR.cx, INTR.fy * y / z + INTR.cy])
    got = np.array([cols.mean(), rows.mean()])
    assert np.all(np.abs(got - expected) < PIXEL_TOL), (got, expected)


def _plane_depth_rows(tilt_axis):
    """Rows (dz/du, dz/dv) and residuals (rendered - model) over a plane tilted about tilt_axis."""
    R = rotation_about_axis(tilt_axis, np.radians(50))
    plane = trimesh.creation.box(extents=[3.0, 3.0, 0.001])
    pose = make_transform(R, [0.0, 0.0, 1.5])
    _, depth = render([(plane, pose)])
    n = R[:, 2]
    d = n @ pose[:3, 3] - 0.0005  # the box's camera-facing face
    H, W = depth.shape
    u, v = np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float))
    rays = np.stack([(u - INTR.cx) / INTR.fx, (v - INTR.cy) / INTR.fy, np.ones_like(u)], axis=-1)
    z_model = d / (rays @ n)
    on_face = (depth > 0) & (np.abs(depth - z_model) < 0.01)  # leaves out the slab's side faces
    on_face = binary_erosion(on_face, iterations=3)  # and the pixels along the plane's rim
    assert on_face.mean() > 0.5  # the plane fills most of the view
    dz_dv, dz_du = np.gradient(z_model)
    return np.stack([dz_du[on_face], dz_dv[on_face]], axis=1), depth[on_face] - z_model[on_face]


def test_depth_of_tilted_planes_matches_the_pinhole_model_at_pixel_centres():
    # z(u, v) of a plane n . p = d is d / (n . K^-1 [u, v, 1]); a sub-pixel slip of the raster
    # grid shows up as a depth error of (dz/du, dz/dv) . slip (~1-4 mm per pixel here). One plane
    # only sees the slip along its gradient, so two planes tilted about x and y fix both axes.
    A1, r1 = _plane_depth_rows([1.0, 0.0, 0.0])
    A2, r2 = _plane_depth_rows([0.0, 1.0, 0.0])
    A, r = np.concatenate([A1, A2]), np.concatenate([r1, r2])
    assert np.linalg.cond(A) < 100
    slip, *_ = np.linalg.lstsq(A, r, rcond=None)
    assert np.all(np.abs(slip) < PIXEL_TOL), slip
    # 24-bit z-buffer with znear 0.02 m resolves ~7e-6 m at 1.5 m
    assert np.median(np.abs(r)) < 2e-5


def test_backprojected_rendered_depth_lies_on_the_rendered_surface():
    sphere = trimesh.creation.icosphere(subdivisions=5, radius=0.2)
    centre = np.array([0.05, -0.03, 1.1])
    ids, depth = render([(sphere, make_transform(np.eye(3), centre))])
    points = backproject_depth_map(INTR.K, depth)[ids == 1]
    radii = np.linalg.norm(points - centre, axis=1)
    # icosphere(5) facets deviate from the true sphere by up to r (1 - cos(theta/2)) ~ 0.2 mm
    assert np.all(np.abs(radii - 0.2) < 5e-4)


def test_instance_ids_are_exact_at_object_borders():
    # Single-sample rendering: every pixel is one id or background, never a blend.
    a = trimesh.creation.box(extents=[0.2, 0.2, 0.2])
    b = trimesh.creation.icosphere(subdivisions=3, radius=0.1)
    ids, _ = render([(a, make_transform(rotation_about_axis([0, 1, 1], 0.7), [0.05, 0, 1.0])),
                     (b, make_transform(np.eye(3), [-0.1, 0.05, 0.9]))])
    assert set(np.unique(ids).tolist()) == {1, 2, 255}


WINDOW_DEPTH_REL_TOL = 2e-5
"""float32 window depth near 1 resolves 6e-8, i.e. a relative depth step of z / znear * 6e-8
(4.5e-6 at 1.5 m with znear 0.02 m); 2e-5 bounds it over the 0.1-5 m range tested."""
LIT_LSB_TOL = 1
"""Compiled-in light counts reorder float operations in the shader: at most one 8-bit step."""
LIT_CHANGED_FRACTION_TOL = 1e-3
"""... and on almost no pixels (measured: a few pixels of a 640x480 frame)."""


def test_linear_depth_inverts_the_projection_and_flips_rows_to_top_down():
    znear, zfar = 0.02, 20.0
    P = opencv_projection_matrix(INTR, znear, zfar)
    z = np.linspace(0.1, 5.0, 48, dtype=np.float64).reshape(6, 8)
    z_ndc = (P[2, 2] * -z + P[2, 3]) / z  # eye-space point (0, 0, -z): w = z
    window = (0.5 * z_ndc + 0.5).astype(np.float32)
    window[-1, 0] = 1.0  # nothing drawn at the bottom-left pixel of the GL buffer
    got = linear_depth_m(window, znear, zfar)
    assert got.dtype == np.float32 and got[0, 0] == 0.0  # ... which is the top-left of the image
    expected = z[::-1]
    on = got > 0
    assert on.sum() == z.size - 1
    assert np.all(np.abs(got[on] - expected[on]) < WINDOW_DEPTH_REL_TOL * expected[on])


def _lit_scene(pyrender):
    scene = pyrender.Scene(bg_color=[0.1, 0.1, 0.1, 1.0], ambient_light=[0.2, 0.2, 0.2])
    material = pyrender.MetallicRoughnessMaterial(baseColorFactor=[0.8, 0.5, 0.3, 1.0], metallicFactor=0.3,
                                                  roughnessFactor=0.4)
    scene.add(pyrender.Mesh.from_trimesh(trimesh.creation.icosphere(subdivisions=4, radius=0.3),
                                         material=material), pose=make_transform(np.eye(3), [0.05, 0.0, 1.2]))
    down = make_transform(rotation_about_axis([1.0, 0.0, 0.0], np.pi), [0.0, 0.0, 0.0])  # looks down +z
    scene.add(pyrender.DirectionalLight(color=[1.0, 1.0, 0.9], intensity=2.0), pose=down)
    scene.add(pyrender.PointLight(color=[1.0, 0.9, 0.8], intensity=1.5), pose=make_transform(np.eye(3), [0.5, -0.4, 0.3]))
    scene.add(pyrender.PointLight(color=[0.7, 0.8, 1.0], intensity=1.0), pose=make_transform(np.eye(3), [-0.6, 0.2, 0.5]))
    scene.add(pyrender.SpotLight(color=[1.0, 1.0, 1.0], intensity=3.0, outerConeAngle=0.6), pose=down)
    scene.add(make_opencv_camera(INTR), pose=gl_pose_from_cv(np.eye(4)))
    return scene


def test_frozen_light_counts_render_the_same_lit_image():
    # 1 directional, 2 point and 1 spot light: each loop of the shader is exercised
    pyrender = import_pyrender()
    images = []
    for freeze in (False, True):
        renderer = pyrender.OffscreenRenderer(INTR.width, INTR.height)
        if freeze:
            freeze_lights(renderer, 1, 2, 1)
        try:
            for _ in range(2):  # the second frame uses the light uniforms bound once, in the first
                color, _ = renderer.render(_lit_scene(pyrender))
        finally:
            renderer.delete()
        images.append(color.astype(int))
    diff = np.abs(images[0] - images[1])
    assert images[0].std() > 20  # lit, shaded: not a flat image
    assert diff.max() <= LIT_LSB_TOL and np.mean(diff > 0) < LIT_CHANGED_FRACTION_TOL


def test_closing_one_renderer_leaves_another_working():
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.1)
    pyrender = import_pyrender()
    first = pyrender.OffscreenRenderer(INTR.width, INTR.height)
    try:
        ids, _ = render([(sphere, make_transform(np.eye(3), [0.0, 0.0, 1.0]))])  # opens and deletes a second
        assert np.any(ids == 1)
        scene = pyrender.Scene(ambient_light=[1, 1, 1])
        scene.add(pyrender.Mesh.from_trimesh(sphere), pose=make_transform(np.eye(3), [0.0, 0.0, 1.0]))
        scene.add(make_opencv_camera(INTR), pose=gl_pose_from_cv(np.eye(4)))
        _, depth = first.render(scene)
        assert np.isclose(depth[INTR.height // 2, INTR.width // 2], 0.9, atol=0.01)
    finally:
        first.delete()


def test_lights_are_bound_in_the_same_order_whatever_order_the_scene_holds_them():
    # pyrender sums the lights in the order Scene.light_nodes gives; a set's order follows memory
    # addresses, which made two renderers of one scene differ by a grey level on a few pixels.
    pyrender = import_pyrender()
    poses = [make_transform(rotation_about_axis([1, 0, 0], a), [x, 0.2, 1.0])
             for a, x in ((0.3, -0.5), (-0.2, 0.4), (0.1, 0.0))]
    kinds = [pyrender.PointLight, pyrender.PointLight, pyrender.DirectionalLight]
    orders = []
    for order in ((0, 1, 2), (2, 1, 0), (1, 2, 0)):
        scene = pyrender.Scene()
        for k in order:
            scene.add(kinds[k](color=[1.0, 1.0, 1.0], intensity=2.0), pose=poses[k])
        orders.append([(type(n.light).__name__, tuple(np.asarray(n.matrix)[:3, 3])) for n in scene.light_nodes])
    assert orders[0] == orders[1] == orders[2] and len(orders[0]) == 3
