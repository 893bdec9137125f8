"""Two-view keyframe depth (mvrope.slam.two_view_depth): rectification of a general pose pair,
the exact map back to camera a's original pixels, refusal of forward motion, partner choice and
fusion, and object depth on a generated sequence with ground-truth poses."""

import tomllib

import cv2
import numpy as np
import pytest

from mvrope.io.readers import read_sequence
from mvrope.slam.two_view_depth import (PartnerConfig, TwoViewDepthConfig, TwoViewGeometryError, choose_partner,
                                        choose_partners, depth_from_rectified, fuse_two_view_depths, original_depth,
                                        rectification_maps, rectified_pixels, rectify_pair, two_view_depth)
from sim.config import PRESET_DIR, scene_config_from_dict
from sim.generator import generate_sequence
from sinusoid_texture import sinusoid_texture

H, W = 150, 200
FX, FY, CX, CY = 190.0, 180.0, 97.3, 77.1
"""fx != fy, cx != cy, H != W: the rectified camera and the back-mapping must keep them apart."""
K = np.array([[FX, 0.0, CX], [0.0, FY, CY], [0.0, 0.0, 1.0]])

EXACT_PX = 1e-6
"""Closed-form pixel positions agree to round-off."""
EXACT_REL = 1e-5
"""Back-mapped float32 depth of a closed-form disparity agrees to float32 round-off."""
MAP_PX = 0.02
"""OpenCV's float rectification maps against our formula (float32 maps, bilinear lookup)."""
DISPARITY_TOL_PX = 0.1
"""Median depth error of a textured plane, in px of rectified disparity (z^2 / (f b) per px):
the matcher's sub-pixel accuracy (mvrope.slam.stereo_depth's own test uses 0.1 px), which the
rectification's resampling and the back-mapping must not spoil."""
DISPARITY_P90_PX = 0.5
"""90th percentile of that error: no pixel off by a whole quantisation step of SGBM's integer
search in bulk."""
MIN_COVERAGE = 0.85
"""Share of camera a's pixels that b sees (away from the unseen strip) that a textured plane
must cover with depth."""
MAX_UNSEEN_WITH_DEPTH = 0.01
"""Share of the pixels camera b does not see that may still get depth: a match must land inside
b's image, so only a wrong match can (measured: none)."""
DEPTH_M = 0.01
"""Issue 6: median absolute keyframe depth error on objects below 1 cm."""
MIN_OBJECT_COVERAGE = 0.6
"""Share of object pixels with two-view depth on the generated sequence (measured 0.75-0.85 with
ground-truth poses; the rest is unmatched textureless faces and the strip only camera a sees)."""


def pose(rotvec, centre_b_in_a) -> np.ndarray:
    """T_b_a of a camera b turned by rotvec (rad) relative to a, with its centre at centre_b_in_a
    (m, camera a's frame)."""
    R = cv2.Rodrigues(np.asarray(rotvec, np.float64))[0]
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = -R @ np.asarray(centre_b_in_a, np.float64)
    return T


# general pairs: rotation and some forward motion, the baseline to the right, left, down and up
PAIRS = {
    "right": pose([0.02, -0.04, 0.015], [0.06, 0.01, 0.02]),
    "left": pose([-0.01, 0.05, -0.02], [-0.055, -0.008, 0.015]),
    "down": pose([0.03, 0.01, 0.01], [0.008, 0.06, -0.018]),
    "up": pose([-0.035, 0.015, -0.01], [-0.01, -0.058, 0.012]),
}


def pixel_grid():
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    return u, v


def rays(u, v):
    return np.linalg.solve(K, np.stack([u, v, np.ones_like(u)]).reshape(3, -1))


def plane_texture(s: np.ndarray, t: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Texture at plane coordinates (s, t) (m): wavelengths of 25 to 110 mm, 6 to 30 px at the
    plane's 0.7 m."""
    return sinusoid_texture(s, t, rng, (0.025, 0.11))


# the plane n . X = PLANE_D in camera a's frame, tilted, spanned by E1, E2 from its foot point
PLANE_N = np.array([0.15, -0.25, -1.0]) / np.linalg.norm([0.15, -0.25, -1.0])
PLANE_D = -0.7
E1 = np.cross(PLANE_N, [0.0, 1.0, 0.0])
E1 /= np.linalg.norm(E1)
E2 = np.cross(PLANE_N, E1)


def render_plane(T_cam_a: np.ndarray, seed: int) -> np.ndarray:
    """(H, W, 3) uint8 view of the textured plane by a camera at T_cam_a (maps a's frame into the
    camera's): each pixel's plane coordinates are the inverse of the homography
    K [R e1, R e2, R p0 + t] from plane coordinates (s, t, 1) to pixels."""
    p0 = PLANE_D * PLANE_N
    R, t = T_cam_a[:3, :3], T_cam_a[:3, 3]
    H_img_plane = K @ np.column_stack([R @ E1, R @ E2, R @ p0 + t])
    u, v = pixel_grid()
    st = np.linalg.solve(H_img_plane, np.stack([u, v, np.ones_like(u)]).reshape(3, -1))
    s, tt = (st[0] / st[2]).reshape(H, W), (st[1] / st[2]).reshape(H, W)
    return plane_texture(s, tt, np.random.default_rng(seed))


def plane_depth_a(u, v) -> np.ndarray:
    """(H, W) depth (m) along camera a's z axis of the plane: z = d / (n . K^-1 (u, v, 1))."""
    return (PLANE_D / (PLANE_N @ rays(u, v))).reshape(u.shape)


@pytest.mark.parametrize("name", list(PAIRS))
def test_rectified_pair_is_parallel_with_b_at_plus_x_and_shares_rows(name):
    T_b_a = PAIRS[name]
    rect = rectify_pair(K, T_b_a, (W, H))
    rng = np.random.default_rng(1)
    X_a = np.stack([rng.uniform(-0.3, 0.3, 200), rng.uniform(-0.25, 0.25, 200), rng.uniform(0.5, 2.0, 200)])
    X_ra = rect.R_recta_a @ X_a
    X_rb = rect.R_rectb_b @ (T_b_a[:3, :3] @ X_a + T_b_a[:3, 3:])
    pa, pb = rect.K_rect @ X_ra, rect.K_rect @ X_rb
    pa, pb = pa[:2] / pa[2], pb[:2] / pb[2]
    assert np.allclose(X_ra[2], X_rb[2], atol=EXACT_PX)                  # parallel cameras
    assert np.allclose(pa[1], pb[1], atol=EXACT_PX)                      # same row
    disparity = rect.f_rect_px * rect.baseline_m / X_ra[2]
    assert np.allclose(pa[0] - pb[0], disparity, atol=EXACT_PX)          # b at +x: x_b = x_a - f b / z
    assert rect.baseline_m == pytest.approx(np.linalg.norm(T_b_a[:3, 3]))


@pytest.mark.parametrize("name", list(PAIRS))
def test_back_mapping_of_a_point_cloud_gives_its_pixels_and_depths_in_camera_a(name):
    rect = rectify_pair(K, PAIRS[name], (W, H))
    rng = np.random.default_rng(2)
    X_a = np.stack([rng.uniform(-0.3, 0.3, 300), rng.uniform(-0.25, 0.25, 300), rng.uniform(0.4, 2.0, 300)])
    uv = K @ X_a
    u, v = uv[0] / uv[2], uv[1] / uv[2]
    x_r, y_r = rectified_pixels(K, rect, u, v)
    X_ra = rect.R_recta_a @ X_a
    p = rect.K_rect @ X_ra
    assert np.allclose(x_r, p[0] / p[2], atol=EXACT_PX) and np.allclose(y_r, p[1] / p[2], atol=EXACT_PX)
    assert np.allclose(original_depth(K, rect, u, v, X_ra[2]), X_a[2], rtol=EXACT_REL)
    # OpenCV's rectification map sends the rectified pixel back to the original one
    map_x, map_y = rectification_maps(K, rect, "a")
    inside = (u > 0) & (u < W - 1) & (v > 0) & (v < H - 1)
    xy = np.stack([x_r[inside], y_r[inside]], 1).astype(np.float32).reshape(-1, 1, 2)
    back_u = cv2.remap(map_x, xy[..., 0], xy[..., 1], cv2.INTER_LINEAR).ravel()
    back_v = cv2.remap(map_y, xy[..., 0], xy[..., 1], cv2.INTER_LINEAR).ravel()
    assert np.abs(back_u - u[inside]).max() < MAP_PX and np.abs(back_v - v[inside]).max() < MAP_PX


def rectified_plane_disparity(rect, n, d):
    """(H_r, W_r) exact rectified disparity (px) of the plane n . X = d (camera a's frame)."""
    W_r, H_r = rect.size_wh
    v, u = np.mgrid[0:H_r, 0:W_r].astype(np.float64)
    ray_r = np.linalg.solve(rect.K_rect, np.stack([u, v, np.ones_like(u)]).reshape(3, -1))
    n_r = rect.R_recta_a @ n                                 # the plane in the rectified frame
    z_r = (d / (n_r @ ray_r)) * ray_r[2]
    return (rect.f_rect_px * rect.baseline_m / z_r).reshape(H_r, W_r)


@pytest.mark.parametrize("name", list(PAIRS))
def test_back_mapped_plane_disparity_gives_the_plane_depth_at_every_original_pixel(name):
    # a plane's disparity is affine in the rectified pixel, so bilinear sampling is exact
    rect = rectify_pair(K, PAIRS[name], (W, H))
    depth = depth_from_rectified(K, rect, rectified_plane_disparity(rect, PLANE_N, PLANE_D), (H, W))
    u, v = pixel_grid()
    assert np.all(depth > 0)
    assert np.allclose(depth, plane_depth_a(u, v), rtol=EXACT_REL)


def test_back_mapping_across_a_depth_step_takes_one_side_never_a_blend():
    rect = rectify_pair(K, PAIRS["right"], (W, H))
    near = rectified_plane_disparity(rect, PLANE_N, 0.8 * PLANE_D)
    far = rectified_plane_disparity(rect, PLANE_N, PLANE_D)
    W_r, _ = rect.size_wh
    step = np.where(np.arange(W_r)[None, :] < W_r // 2, near, far)
    depth = depth_from_rectified(K, rect, step, (H, W))
    u, v = pixel_grid()
    z_far = plane_depth_a(u, v)
    rel = np.minimum(np.abs(depth / (0.8 * z_far) - 1), np.abs(depth / z_far - 1))
    # the nearest rectified pixel is at most ~0.7 px away, where the plane's disparity differs by
    # its slope (< 0.05 px per px here) out of ~20 px: well under 1 %; a blend is 10 % off
    assert np.all(depth > 0) and rel.max() < 0.01


@pytest.mark.parametrize("name", list(PAIRS))
def test_textured_plane_seen_from_a_general_pose_pair_recovers_its_depth_in_camera_a(name):
    T_b_a = PAIRS[name]
    rgb_a, rgb_b = render_plane(np.eye(4), seed=5), render_plane(T_b_a, seed=5)
    depth = two_view_depth(rgb_a, rgb_b, K, T_b_a)
    assert depth.shape == (H, W) and depth.dtype == np.float32
    u, v = pixel_grid()
    z = plane_depth_a(u, v)
    X_b = T_b_a[:3, :3] @ (rays(u, v) * z.reshape(1, -1)) + T_b_a[:3, 3:]
    p = K @ X_b
    margin = TwoViewDepthConfig().b_margin_px
    seen = ((p[0] / p[2] >= margin) & (p[0] / p[2] <= W - 1 - margin)
            & (p[1] / p[2] >= margin) & (p[1] / p[2] <= H - 1 - margin)).reshape(H, W)
    ok = seen & (depth > 0)
    rect = rectify_pair(K, T_b_a, (W, H))
    error_px = np.abs(depth[ok] - z[ok]) * rect.f_rect_px * rect.baseline_m / z[ok] ** 2
    print(f"{name}: coverage {ok.sum() / seen.sum():.3f}, median {np.median(error_px):.3f} px, "
          f"p90 {np.quantile(error_px, 0.9):.3f} px, "
          f"median depth error {1000 * np.median(np.abs(depth[ok] - z[ok])):.2f} mm")
    assert ok.sum() >= MIN_COVERAGE * seen.sum()
    assert np.median(error_px) < DISPARITY_TOL_PX
    assert np.quantile(error_px, 0.9) < DISPARITY_P90_PX
    x_b, y_b = (p[0] / p[2]).reshape(H, W), (p[1] / p[2]).reshape(H, W)
    unseen = (x_b < -0.5) | (x_b > W - 0.5) | (y_b < -0.5) | (y_b > H - 0.5)
    print(f"{name}: {np.mean(depth[unseen] > 0):.3f} of the {unseen.sum()} pixels b does not see have depth")
    assert np.mean(depth[unseen] > 0) <= MAX_UNSEEN_WITH_DEPTH


@pytest.mark.parametrize("centre_b", [[0.0, 0.0, 0.08], [0.01, -0.005, -0.06], [0.03, 0.0, 0.07]])
def test_forward_motion_is_refused(centre_b):
    T_b_a = pose([0.0, 0.01, 0.0], centre_b)
    with pytest.raises(TwoViewGeometryError):
        rectify_pair(K, T_b_a, (W, H))
    with pytest.raises(TwoViewGeometryError):
        two_view_depth(np.zeros((H, W, 3), np.uint8), np.zeros((H, W, 3), np.uint8), K, T_b_a)
    T_world_b = np.linalg.inv(T_b_a)                          # camera a at the world origin
    assert choose_partner(np.eye(4), [T_world_b], 0.7) is None


def test_no_baseline_is_refused():
    with pytest.raises(TwoViewGeometryError):
        rectify_pair(K, pose([0.0, 0.05, 0.0], [0.0, 0.0, 0.0]), (W, H))


def test_partner_is_the_sideways_candidate_whose_baseline_ratio_is_closest_to_the_target():
    depth = 0.7
    config = PartnerConfig(target_ratio=0.1)
    candidates = [np.linalg.inv(pose([0.0, 0.0, 0.0], c)) for c in (
        [0.0, 0.0, 0.07],            # forward, at the target ratio: refused
        [0.035, 0.0, 0.0],           # ratio 0.05
        [-0.065, 0.01, 0.01],        # ratio ~0.095, to the left: the best
        [0.12, 0.0, 0.0],            # ratio 0.17
        [0.3, 0.0, 0.0],             # ratio 0.43: beyond max_ratio
    )]
    assert choose_partner(np.eye(4), candidates, depth, config) == 2
    assert choose_partners(np.eye(4), candidates, depth, config) == (2, 3)
    # the same, seen from a keyframe a elsewhere in the world
    T_world_a = pose([0.3, -0.2, 0.1], [0.5, 0.2, -0.1])
    moved = [T_world_a @ T for T in candidates]
    assert choose_partner(T_world_a, moved, depth, config) == 2
    assert choose_partner(T_world_a, moved[:1], depth, config) is None


def test_fusion_averages_agreeing_maps_drops_disagreeing_pixels_and_keeps_single_ones():
    a = np.array([[1.0, 1.0, 0.0, 0.0, 2.0]], np.float32)
    b = np.array([[1.01, 1.2, 0.8, 0.0, 0.0]], np.float32)
    fused = fuse_two_view_depths([a, b], rel_tol=0.01)
    assert np.allclose(fused, [[1.005, 0.0, 0.8, 0.0, 2.0]], rtol=1e-6)
    c = np.array([[0.0, 1.19, 0.0, 0.0, 0.0]], np.float32)   # a third map sides with b
    assert fuse_two_view_depths([a, b, c], rel_tol=0.01)[0, 1] == pytest.approx(1.195, rel=1e-6)


# ------------------------------------------------------------- generated sequence, true poses
FRAMES = 40
SWEEP_DEG = 120.0 * FRAMES / 300
"""The small preset's 120 deg orbit at the issue's 300-frame rate (0.4 deg per frame)."""
KEYFRAMES = (4, 20, 36)


@pytest.fixture(scope="module")
def sequence(tmp_path_factory):
    d = tomllib.loads((PRESET_DIR / "small.toml").read_text())
    d["frames"], d["seed"] = FRAMES, 0
    d["camera"].update(width=320, height=240, sweep_deg=SWEEP_DEG)
    d["sensors"] = {"depth": "ideal"}
    out = tmp_path_factory.mktemp("twoview") / "seq"
    generate_sequence(scene_config_from_dict(d), out)
    return read_sequence(out)


def test_two_view_depth_with_true_poses_meets_the_object_depth_target(sequence):
    K_seq = sequence.intrinsics.K
    errors, coverage = [], []
    for a in KEYFRAMES:
        fa = sequence.frame(a)
        others = [i for i in range(len(sequence)) if i != a]
        median_depth = float(np.median(fa.depth_gt_m[fa.depth_gt_m > 0]))
        j = choose_partner(sequence.T_world_cam[a], [sequence.T_world_cam[i] for i in others], median_depth)
        assert j is not None
        b = others[j]
        T_b_a = np.linalg.inv(sequence.T_world_cam[b]) @ sequence.T_world_cam[a]
        depth = two_view_depth(fa.color_rgb, sequence.frame(b).color_rgb, K_seq, T_b_a)
        obj = (fa.mask != 255) & (fa.depth_gt_m > 0)
        ok = obj & (depth > 0)
        errors.append(np.abs(depth[ok] - fa.depth_gt_m[ok]))
        coverage.append(ok.sum() / obj.sum())
        print(f"keyframe {a}, partner {b} ({1000 * np.linalg.norm(T_b_a[:3, 3]):.0f} mm): object depth median "
              f"{1000 * np.median(errors[-1]):.2f} mm, coverage {coverage[-1]:.2f}")
    median = float(np.median(np.concatenate(errors)))
    print(f"object depth median error {1000 * median:.2f} mm, coverage {np.mean(coverage):.2f}")
    assert median < DEPTH_M
    assert np.mean(coverage) > MIN_OBJECT_COVERAGE
