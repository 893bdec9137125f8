"""Ground truth for optical flow and surface normals (issue 18): exact flow from depth and poses,
its occlusion states, the normals pass against the depth's own geometry, and their PNG encodings."""

import cv2
import numpy as np
import pytest
from scipy.ndimage import map_coordinates

from mvrope.errors import InputFileError
from mvrope.geometry.transforms import invert_transform
from mvrope.io.flow_png import (MAX_FLOW_PX, encode_flow_png, encode_normals_png, read_flow_png,
                                read_normals_png)
from mvrope.types import Intrinsics
from sim.config import scene_config_from_dict
from sim.generator import prepare_scene
from sim.optical_flow import NO_SURFACE, OCCLUDED, OUT_OF_VIEW, VISIBLE, FlowCamera, optical_flow
from sim.render.lens_warp import LensWarp
from sim.render.scene_renderer import SceneRenderer
from sim.sensors.camera_model import CAMERA_PRESETS
from tiny_scene import tiny_scene_toml

CAMERA = Intrinsics(280.0, 276.0, 161.5, 118.25, 320, 240)  # fx != fy, off-centre principal point
FLOW_TOL_PX = 0.05
"""The issue's bound. Measured: 0.006 px worst on flat faces of the pinhole camera (float32 depth
and vertex maths), 0.027 px at the 99th percentile through the D435 lens (its depth is the nearest
canvas pixel's)."""
NORMAL_TOL_DEG = 1.0
"""The issue's bound on flat faces. Measured: 0.017 deg at the 99th percentile (the depth buffer's
float32 steps over a 5-pixel stencil)."""


def rendered_views(frames=(5, 6), lens=None):
    """A settled scene of seed 3 and the float renders (depth, ids, colour without lens blur,
    normals) of two of its frames; with ``lens``, resampled into the distorted image (then also
    the pinhole canvas's depth and the warp: (camera, views, canvas depths, warp))."""
    config = scene_config_from_dict({"seed": 3, "frames": 30, "render": {"blur_sigma_px": 0.0},
                                     "camera": {"width": CAMERA.width, "height": CAMERA.height, "fx": CAMERA.fx,
                                                "fy": CAMERA.fy, "cx": CAMERA.cx, "cy": CAMERA.cy}}, "test")
    settled = prepare_scene(config)
    warp = None if lens is None else LensWarp.build(CAMERA, lens)
    render_camera = CAMERA if warp is None else warp.canvas
    views, canvas_depths = [], []
    with SceneRenderer(settled.scene, settled.physics.T_world_obj, settled.physics.T_world_distractor,
                       render_camera, blur_sigma_px=0.0) as renderer:
        for index in frames:
            T = settled.T_world_cam[index]
            frame = renderer.render(T)
            normals = renderer.render_normals(T)
            canvas_depths.append(frame.depth_m)
            if warp is not None:
                frame = type(frame)(warp.color(frame.color_rgb), warp.nearest(frame.depth_m),
                                    warp.nearest(frame.inst_ids, 255))
                normals = warp.nearest(normals)
            views.append((T, frame, normals))
    camera = (FlowCamera(CAMERA.K, CAMERA.width, CAMERA.height) if warp is None
              else FlowCamera(CAMERA.K, CAMERA.width, CAMERA.height, lens, warp.rays))
    return (camera, views) if warp is None else (camera, views, canvas_depths, warp)


@pytest.fixture(scope="module")
def pinhole_views():
    return rendered_views()


def flat_target(depth_b, normals_b, uv):
    """(N,) bool: the four pixels of view b around each ``uv`` lie on one flat face (rendered
    normals equal to 1e-4, depth within 1 %: no step between parallel faces, such as a laptop's base
    over the table, between them), where bilinear interpolation of inverse depth (affine in the pixel
    coordinates on a plane) is exact."""
    u0, v0 = np.floor(uv[:, 0]).astype(int), np.floor(uv[:, 1]).astype(int)
    h, w = depth_b.shape
    ok = (u0 >= 0) & (v0 >= 0) & (u0 + 1 < w) & (v0 + 1 < h)
    u0, v0 = np.clip(u0, 0, w - 2), np.clip(v0, 0, h - 2)
    corners = [(v0, u0), (v0, u0 + 1), (v0 + 1, u0), (v0 + 1, u0 + 1)]
    quad = np.stack([depth_b[c] for c in corners], axis=1)
    n = np.stack([normals_b[c] for c in corners], axis=1)  # (N, 4, 3)
    same_normal = np.abs(n - n[:, :1]).max((1, 2)) < 1e-4
    return ok & same_normal & (quad.min(1) > 0) & (quad.max(1) - quad.min(1) < 0.01 * quad.min(1))


def reprojection_error(camera, T_a, T_b, depth_b, normals_b, flow):
    """Each visible pixel p of a goes to p' = p + flow in b; back-projected there with b's depth
    (bilinear in inverse depth) and b's pose and projected into a again, it must come back to p:
    (errors px, fraction of the visible pixels whose target is on a flat face)."""
    v, u = np.nonzero(flow.valid)
    target = np.stack([u, v], axis=1) + flow.flow_px[v, u].astype(np.float64)
    flat = flat_target(depth_b, normals_b, target)
    target, u, v = target[flat], u[flat], v[flat]
    inverse_depth = np.where(depth_b > 0, 1.0 / np.maximum(depth_b, 1e-9), 0.0)
    z_b = 1.0 / map_coordinates(inverse_depth, [target[:, 1], target[:, 0]], order=1)
    rays_b = np.stack([map_coordinates(camera.pixel_rays()[..., k], [target[:, 1], target[:, 0]], order=1)
                       for k in range(2)], axis=1)
    X_b = np.concatenate([rays_b * z_b[:, None], z_b[:, None]], axis=1)
    T_a_b = invert_transform(T_a) @ T_b
    X_a = X_b @ T_a_b[:3, :3].T + T_a_b[:3, 3]
    back = camera.project(X_a[:, :2] / X_a[:, 2:3])
    return np.linalg.norm(back - np.stack([u, v], axis=1), axis=1), flat.mean()


def test_flow_takes_every_visible_pixel_to_the_same_world_point_in_the_next_frame(pinhole_views):
    camera, ((T_a, a, _), (T_b, b, normals_b)) = pinhole_views
    flow = optical_flow(a.depth_m, b.depth_m, T_a, T_b, camera)
    err, flat = reprojection_error(camera, T_a, T_b, b.depth_m, normals_b, flow)
    print(f"flow round trip: median {np.median(err):.5f}, p99.9 {np.percentile(err, 99.9):.4f}, max {err.max():.4f} "
          f"px over {flat:.1%} of {flow.valid.sum()} visible pixels (flat faces); mean |flow| "
          f"{np.linalg.norm(flow.flow_px[flow.valid], axis=1).mean():.2f} px")
    assert flat > 0.6 and flow.valid.mean() > 0.9
    assert np.percentile(err, 99.9) < FLOW_TOL_PX
    assert np.linalg.norm(flow.flow_px[flow.valid], axis=1).mean() > 2.0  # the camera moved


def test_flow_warps_the_next_rendered_image_onto_this_one(pinhole_views):
    # The renderer's own projection of the textured scene: frame b's colour sampled at p + flow
    # must be frame a's colour at p (view-dependent specular light and bilinear sampling are what
    # is left: 0.4 DN median measured on stereo pairs, tests/sim/test_sensors_generate.py).
    camera, ((T_a, a, _), (T_b, b, _)) = pinhole_views
    flow = optical_flow(a.depth_m, b.depth_m, T_a, T_b, camera)
    u, v = np.meshgrid(np.arange(CAMERA.width, dtype=np.float32), np.arange(CAMERA.height, dtype=np.float32))
    warped = cv2.remap(b.color_rgb, u + flow.flow_px[..., 0], v + flow.flow_px[..., 1], cv2.INTER_LINEAR)
    valid = cv2.erode(flow.valid.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    diff = np.abs(warped.astype(float) - a.color_rgb.astype(float)).mean(2)[valid]
    shuffled = np.abs(np.roll(warped, 7, axis=1).astype(float) - a.color_rgb.astype(float)).mean(2)[valid]
    print(f"photometric residual: median {np.median(diff):.2f} DN, p90 {np.percentile(diff, 90):.2f} DN; "
          f"7 px off: median {np.median(shuffled):.2f}")
    assert np.median(diff) < 1.0 and np.percentile(diff, 90) < 4.0
    assert np.median(shuffled) > 3 * np.median(diff) + 1.0  # the texture would show a wrong flow


def test_visible_points_land_on_the_same_object_and_occluded_ones_behind_something(pinhole_views):
    camera, ((T_a, a, _), (T_b, b, _)) = pinhole_views
    flow = optical_flow(a.depth_m, b.depth_m, T_a, T_b, camera)
    assert set(np.unique(flow.state)) <= {NO_SURFACE, VISIBLE, OCCLUDED, OUT_OF_VIEW}
    assert np.array_equal(flow.state == NO_SURFACE, a.depth_m == 0)
    v, u = np.nonzero(flow.state != NO_SURFACE)
    target = np.rint(np.stack([u, v], axis=1) + flow.flow_px[v, u]).astype(int)
    inside = (target[:, 0] >= 0) & (target[:, 0] < CAMERA.width) & (target[:, 1] >= 0) & (target[:, 1] < CAMERA.height)
    assert np.array_equal(inside, flow.state[v, u] != OUT_OF_VIEW)
    tu, tv = np.clip(target[:, 0], 0, CAMERA.width - 1), np.clip(target[:, 1], 0, CAMERA.height - 1)
    same_id = b.inst_ids[tv, tu] == a.inst_ids[v, u]
    state = flow.state[v, u]
    print(f"states: {np.bincount(flow.state.ravel(), minlength=4)}; same id where visible "
          f"{same_id[state == VISIBLE].mean():.4f}, where occluded {same_id[state == OCCLUDED].mean():.3f}")
    assert same_id[state == VISIBLE].mean() > 0.995  # a rounding to the neighbour at silhouettes
    assert (state == OCCLUDED).sum() > 50  # this pair has objects moving across the table
    # An occluded point's target shows a different surface: nearer than the point in b
    T_b_a = invert_transform(T_b) @ T_a
    rays = camera.pixel_rays()[v, u]
    X_b = np.concatenate([rays * a.depth_m[v, u, None], a.depth_m[v, u, None]], axis=1) @ T_b_a[:3, :3].T + T_b_a[:3, 3]
    occluded = state == OCCLUDED
    assert np.mean(b.depth_m[tv, tu][occluded] < X_b[occluded, 2] - 0.002) > 0.9


def test_flow_of_a_plane_behind_a_square_is_the_closed_form_parallax():
    # A fronto-parallel plane at 2 m and a square at 1 m in front of it, the camera moved 4 cm along
    # x: flow is -fx t / z on each (-5.6 and -11.2 px), and the plane's pixels that the square covers
    # in the second view (those 5.6 px to the square's left, now behind it) are occluded.
    h, w, t_m = CAMERA.height, CAMERA.width, 0.04
    depth = np.full((h, w), 2.0, np.float32)
    depth[80:160, 120:200] = 1.0
    T_b = np.eye(4)
    T_b[0, 3] = t_m
    # the second view's depth, drawn from the same geometry: the square moves 11.2 px, the plane 5.6 px
    u = np.arange(w)
    depth_b = np.full((h, w), 2.0, np.float32)
    square_b = (u >= 120 - CAMERA.fx * t_m / 1.0 - 0.5) & (u < 200 - CAMERA.fx * t_m / 1.0 - 0.5)
    depth_b[80:160][:, square_b] = 1.0
    flow = optical_flow(depth, depth_b, np.eye(4), T_b, FlowCamera(CAMERA.K, w, h))
    square = depth == 1.0
    assert np.allclose(flow.flow_px[square, 0], -CAMERA.fx * t_m / 1.0, atol=1e-4)
    assert np.allclose(flow.flow_px[~square, 0], -CAMERA.fx * t_m / 2.0, atol=1e-4)
    assert np.allclose(flow.flow_px[..., 1], 0.0, atol=1e-4)
    target_u = u[None, :] + flow.flow_px[..., 0]
    rows = np.arange(h)[:, None]
    # one pixel in from the square's edges in b: the depth test takes any of the four pixels around a target
    behind = (~square) & (rows > 80) & (rows < 159) & (target_u >= 120 - 11.2 - 0.5 + 1) & (target_u < 200 - 11.2 - 0.5 - 1)
    assert np.all(flow.state[behind] == OCCLUDED)
    assert np.all(flow.state[square] == VISIBLE)
    leaves = target_u < -0.5
    assert np.array_equal(flow.state == OUT_OF_VIEW, leaves)


def test_flow_through_a_lens_is_exact_in_the_distorted_images():
    # The distorted image's depth is its canvas's nearest pixel (sim.render.lens_warp), so the check
    # goes through the pinhole canvas: p + flow in the distorted image b, along its ray onto b's
    # canvas, back-projected with the canvas's (exact) inverse depth, projected into a again through
    # the lens. What is left is a's depth taken from the nearest canvas pixel (a point a fraction of
    # a pixel along the surface) seen from a camera that moved a few centimetres.
    lens = CAMERA_PRESETS["d435"].lens
    camera, ((T_a, a, _), (T_b, b, _)), (_, canvas_depth_b), warp = rendered_views(lens=lens)
    flow = optical_flow(a.depth_m, b.depth_m, T_a, T_b, camera)
    v, u = np.nonzero(flow.valid)
    target = np.stack([u, v], axis=1) + flow.flow_px[v, u].astype(np.float64)
    rays_b = lens.undistort(target, CAMERA.K)
    canvas_uv = np.stack([warp.canvas.fx * rays_b[:, 0] + warp.canvas.cx,
                          warp.canvas.fy * rays_b[:, 1] + warp.canvas.cy], axis=1)
    canvas_normals = np.zeros(canvas_depth_b.shape + (3,))
    canvas_normals[..., 2] = 1.0  # flatness from the canvas depth alone: see below
    flat = flat_target(canvas_depth_b, canvas_normals, canvas_uv)
    inverse_depth = np.where(canvas_depth_b > 0, 1.0 / np.maximum(canvas_depth_b, 1e-9), 0.0)
    z_b = 1.0 / map_coordinates(inverse_depth, [canvas_uv[flat, 1], canvas_uv[flat, 0]], order=1)
    X_b = np.concatenate([rays_b[flat] * z_b[:, None], z_b[:, None]], axis=1)
    T_a_b = invert_transform(T_a) @ T_b
    X_a = X_b @ T_a_b[:3, :3].T + T_a_b[:3, 3]
    err = np.linalg.norm(camera.project(X_a[:, :2] / X_a[:, 2:3]) - np.stack([u, v], axis=1)[flat], axis=1)
    print(f"through the D435 lens: median {np.median(err):.5f}, p99 {np.percentile(err, 99):.4f} px over {flat.mean():.1%}")
    assert flat.mean() > 0.6 and np.percentile(err, 99) < FLOW_TOL_PX
    # the pinhole model would be off by the lens: the same depth without it lands elsewhere
    pinhole = optical_flow(a.depth_m, b.depth_m, T_a, T_b, FlowCamera(CAMERA.K, CAMERA.width, CAMERA.height))
    both = flow.valid & pinhole.valid
    assert np.abs(flow.flow_px[both] - pinhole.flow_px[both]).max() > 0.2


def finite_difference_normals(depth_m, camera, step=2):
    """(H, W, 3) normals of the back-projected depth by central differences ``step`` px apart,
    facing the camera; NaN at the border."""
    rays = camera.pixel_rays()
    X = np.concatenate([rays * depth_m[..., None], depth_m[..., None]], axis=2).astype(np.float64)
    du = np.full_like(X, np.nan)
    dv = np.full_like(X, np.nan)
    du[:, step:-step] = X[:, 2 * step:] - X[:, :-2 * step]
    dv[step:-step] = X[2 * step:] - X[:-2 * step]
    n = np.cross(dv, du)  # image x right, y down: dv x du faces the camera (-z) on a fronto-parallel plane
    n /= np.linalg.norm(n, axis=2, keepdims=True)
    return n


def test_normals_pass_agrees_with_the_depth_on_flat_faces(pinhole_views):
    camera, ((T_a, a, normals), _) = pinhole_views
    has = np.linalg.norm(normals, axis=2) > 0
    assert np.array_equal(has, a.depth_m > 0)  # the pass covers what the lit pass drew
    assert np.allclose(np.linalg.norm(normals[has], axis=1), 1.0, atol=1e-5)
    fd = finite_difference_normals(a.depth_m, camera)
    # flat faces: where the rendered normal is the same over the 5 x 5 window and one id covers it
    n_min = np.stack([cv2.erode(normals[..., k], np.ones((5, 5))) for k in range(3)], axis=2)
    n_max = np.stack([cv2.dilate(normals[..., k], np.ones((5, 5))) for k in range(3)], axis=2)
    ids = a.inst_ids.astype(np.float32)
    one_id = cv2.erode(ids, np.ones((5, 5))) == cv2.dilate(ids, np.ones((5, 5)))
    # ... and the depth is one plane over the stencil: inverse depth (affine in u, v on a plane) has
    # no second difference: a distractor's top over the table (both id 255, facing up) has one, and
    # so has a laptop's keyboard standing 0.3 mm proud of its base (5e-4 of the inverse depth at
    # 0.6 m); the depth buffer's float32 steps are ~2e-5 of it at 5 m
    inverse = np.where(a.depth_m > 0, 1.0 / np.maximum(a.depth_m, 1e-9), 0.0).astype(np.float64)
    second = np.full(inverse.shape, np.inf)
    second[2:-2, 2:-2] = np.maximum(np.abs(inverse[2:-2, 4:] - 2 * inverse[2:-2, 2:-2] + inverse[2:-2, :-4]),
                                    np.abs(inverse[4:, 2:-2] - 2 * inverse[2:-2, 2:-2] + inverse[:-4, 2:-2]))
    planar = second < 1e-4 * inverse
    flat = has & one_id & planar & (np.abs(n_max - n_min).max(2) < 1e-4) & np.isfinite(fd).all(2)
    angle = np.degrees(np.arccos(np.clip((fd[flat] * normals[flat]).sum(1), -1, 1)))
    on_objects = flat & (a.inst_ids != 255)
    print(f"flat-face normals vs depth differences: median {np.median(angle):.3f}, p99 {np.percentile(angle, 99):.3f} "
          f"deg over {flat.sum()} px ({on_objects.sum()} on objects)")
    assert flat.sum() > 0.3 * has.sum() and on_objects.sum() > 300
    assert np.percentile(angle, 99) < NORMAL_TOL_DEG
    # the table top faces world +z
    up_cam = T_a[:3, :3].T @ np.array([0.0, 0.0, 1.0])
    table = flat & (a.inst_ids == 255) & ((normals @ up_cam) > 0.99)
    assert table.sum() > 0.2 * has.sum()
    # every normal faces the camera's side of its surface (a smooth normal may turn slightly away at a silhouette)
    X = np.concatenate([camera.pixel_rays() * a.depth_m[..., None], a.depth_m[..., None]], axis=2)
    facing = (normals[has] * X[has]).sum(1) / np.linalg.norm(X[has], axis=1)
    assert np.mean(facing < 0) > 0.995


def test_flow_and_normals_pngs_round_trip_at_their_resolution(tmp_path):
    rng = np.random.default_rng(5)
    flow = rng.uniform(-300, 300, (24, 32, 2)).astype(np.float32)
    valid = rng.random((24, 32)) < 0.7
    (tmp_path / "f.png").write_bytes(encode_flow_png(flow, valid))
    back, back_valid = read_flow_png(tmp_path / "f.png")
    assert np.array_equal(back_valid, valid) and np.abs(back - flow).max() <= 0.5 / 64 + 1e-6
    with pytest.raises(ValueError, match="exceeds"):
        encode_flow_png(np.full((2, 2, 2), MAX_FLOW_PX + 1, np.float32), np.ones((2, 2), bool))
    far = np.full((2, 2, 2), 1e6, np.float32)  # not visible: clipped to the range
    (tmp_path / "far.png").write_bytes(encode_flow_png(far, np.zeros((2, 2), bool)))
    assert np.allclose(read_flow_png(tmp_path / "far.png")[0], (65535 - 2 ** 15) / 64)
    n = rng.normal(size=(24, 32, 3))
    n /= np.linalg.norm(n, axis=2, keepdims=True)
    n[0, :5] = 0.0
    n[1, 0] = (-1.0, 0.0, 0.0)
    (tmp_path / "n.png").write_bytes(encode_normals_png(n.astype(np.float32)))
    back_n = read_normals_png(tmp_path / "n.png")
    assert np.all(back_n[0, :5] == 0) and np.abs(back_n - n).max() < 2e-5
    (tmp_path / "bad.png").write_bytes(b"not a png")
    with pytest.raises(InputFileError, match="bad.png"):
        read_flow_png(tmp_path / "bad.png")
    with pytest.raises(InputFileError, match="missing"):
        read_normals_png(tmp_path / "none.png")


GT_SCENE_TOML = tiny_scene_toml(21, 24, extra='[render]\nground_truth = ["flow", "normals"]\n')


@pytest.mark.parametrize("camera", ["ideal", "d435"])
def test_generate_writes_flow_and_normals_that_agree_with_its_own_maps(tmp_path, camera):
    import json

    from mvrope.cli import main as mvrope_main
    from mvrope.io.sequence_folder import SequenceFolder

    (tmp_path / "scene.toml").write_text(GT_SCENE_TOML)
    out = tmp_path / "seq"
    assert mvrope_main(["generate", "--out", str(out), "--scene", str(tmp_path / "scene.toml"), "--camera", camera,
                        "--no-progress"]) == 0
    meta = json.loads((out / "sequence.json").read_text())
    assert set(meta["ground_truth"]) == {"flow", "normals"}
    seq = SequenceFolder(out, undistort=False)  # the files describe the images as recorded
    n = len(seq)
    _, first_valid = read_flow_png(out / "0000_flow_bwd.png")
    _, last_valid = read_flow_png(out / f"{n - 1:04d}_flow_fwd.png")
    assert not first_valid.any() and not last_valid.any()  # no frame before the first, none after the last
    for i in (0, 11, n - 2):
        a, b = seq.frame(i), seq.frame(i + 1)
        fwd, fwd_valid = read_flow_png(out / f"{i:04d}_flow_fwd.png")
        bwd, bwd_valid = read_flow_png(out / f"{i + 1:04d}_flow_bwd.png")
        assert fwd_valid.mean() > 0.8 and bwd_valid.mean() > 0.8
        v, u = np.nonzero(fwd_valid)
        exact = np.stack([u, v], 1) + fwd[v, u]
        target = np.rint(exact).astype(int)
        tu, tv = np.clip(target[:, 0], 0, 159), np.clip(target[:, 1], 0, 119)
        same_id = b.mask[tv, tu] == a.mask[v, u]
        # a point rounded onto another instance lies at a silhouette of b: next to another id
        ids = b.mask.astype(np.float32)
        edge = cv2.dilate(ids, np.ones((3, 3))) != cv2.erode(ids, np.ones((3, 3)))
        # forward then backward flow come back to the start (backward flow sampled bilinearly where
        # its four pixels around the target are valid, within 0.5 px of each other and of the point's
        # own instance: one surface)
        back = np.stack([cv2.remap(bwd[..., k], exact[:, 0].astype(np.float32).reshape(-1, 1),
                                   exact[:, 1].astype(np.float32).reshape(-1, 1), cv2.INTER_LINEAR).ravel()
                         for k in range(2)], axis=1)
        u0 = np.clip(np.floor(exact[:, 0]).astype(int), 0, 158)
        v0 = np.clip(np.floor(exact[:, 1]).astype(int), 0, 118)
        corners = [(v0, u0), (v0, u0 + 1), (v0 + 1, u0), (v0 + 1, u0 + 1)]
        quad = np.stack([bwd[c] for c in corners], axis=1)
        one_surface = np.all([b.mask[c] == a.mask[v, u] for c in corners], axis=0)  # not across a silhouette
        on_grid = (exact[:, 0] >= 0) & (exact[:, 0] <= 159) & (exact[:, 1] >= 0) & (exact[:, 1] <= 119)
        smooth = (np.all([bwd_valid[c] for c in corners], axis=0) & (np.ptp(quad, axis=1).max(1) < 0.5)
                  & one_surface & on_grid)
        round_trip = np.linalg.norm(fwd[v, u] + back, axis=1)[smooth]
        assert smooth.mean() > 0.8
        print(f"{camera} frame {i}: same id {same_id.mean():.4f} (others all at silhouettes: "
              f"{edge[tv, tu][~same_id].all()}), forward + backward median {np.median(round_trip):.4f} px, "
              f"p95 {np.percentile(round_trip, 95):.4f} px")
        assert same_id.mean() > 0.97 and edge[tv, tu][~same_id].all()
        assert np.percentile(round_trip, 95) < 0.05
        normals = read_normals_png(out / f"{i:04d}_normals.png")
        has = np.any(normals != 0, axis=2)
        assert np.array_equal(has, a.depth_gt_m > 0)
        assert np.allclose(np.linalg.norm(normals[has], axis=1), 1.0, atol=1e-4)
        up = seq.T_world_cam[i][:3, :3].T @ np.array([0.0, 0.0, 1.0])
        assert np.mean((normals[has & (a.mask == 255)] @ up) > 0.999) > 0.5  # the table top faces up


def test_sequences_without_the_option_have_no_extra_files_and_bad_values_are_one_line_errors(tmp_path, capsys):
    from mvrope.cli import main as mvrope_main

    (tmp_path / "scene.toml").write_text(GT_SCENE_TOML.replace('ground_truth = ["flow", "normals"]', ""))
    out = tmp_path / "seq"
    assert mvrope_main(["generate", "--out", str(out), "--scene", str(tmp_path / "scene.toml"), "--no-progress"]) == 0
    assert not list(out.glob("*_flow_*")) and not list(out.glob("*_normals.png"))
    assert "ground_truth" not in (out / "sequence.json").read_text()
    code = mvrope_main(["generate", "--out", str(tmp_path / "bad"), "--scene", str(tmp_path / "scene.toml"),
                        "--gt", "flow,depth", "--no-progress"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and "ground_truth" in err and len(err.splitlines()) == 1
    assert not (tmp_path / "bad").exists()
