"""Dense stereo depth (mvrope.slam.stereo_depth) and the stereo scale factor's keyframe measurement
(mvrope.slam.scale_stereo) on synthetic rectified pairs with known disparity: textured planes, a
uniformly coloured face in front of a textured background, and an image with nothing to match."""

import numpy as np
import pytest

from mvrope.slam.flow import to_gray
from mvrope.slam.grid import Grid
from mvrope.slam.scale_stereo import stereo_keyframe
from mvrope.slam.stereo_depth import (SOURCE_MEASURED, SOURCE_NONE, SOURCE_SURFACE, StereoDepthConfig,
                                      cross_checked, disparity_range_px, semi_global_disparity, stereo_depth)
from mvrope.types import Intrinsics
from sinusoid_texture import sinusoid_texture

H, W = 120, 168
FX, FY, CX, CY = 150.0, 140.0, 81.3, 58.7
"""fx != fy, cx != cy, H != W: the stereo code must use fx alone and no principal point."""
BASELINE_M = 0.12
AA_SAMPLES = 8
DISPARITY_TOL_PX = 0.1
"""Median disparity error on a band-limited texture: sub-pixel Lucas-Kanade on 8-bit images gets
to a few hundredths of a pixel. A tenth is what the issue's 1 cm at 0.7 m asks for."""
SURFACE_MEDIAN_TOL_PX = 0.4
"""Median disparity error inside a textureless face. Its plane comes only from its edges, and an
edge pixel mixes the face with a different patch of background in each view, which biases a
slanted face's edges by about 0.3 px (measured: 0.05 px fronto-parallel, 0.25-0.3 px slanted)."""
SURFACE_MAX_TOL_PX = 1.0
"""Largest disparity error inside the face. The background is 8 px or more behind it; a face that
took the background's disparity, or a plane through a wrongly measured edge, is off by several
pixels (measured: 0.12 px fronto-parallel, 0.7 px slanted)."""
MIN_COVERAGE = 0.9
"""Share of the pixels the right camera sees that a textured plane must cover with depth."""


def texture(x: np.ndarray, y: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Image texture at pixel coordinates: wavelengths of 6 to 30 px."""
    return sinusoid_texture(x, y, rng, (6.0, 30.0))


def pixel_grid():
    return np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))


def plane_pair(d0: float, dx: float, dy: float, seed: int):
    """(left, right, true disparity (H, W)) of a textured plane whose disparity is affine,
    d(x, y) = d0 + dx (x - W/2) + dy (y - H/2) (a plane's disparity is affine in the pixel).
    Right pixel x_r sees the left point x with x - d(x, y) = x_r."""
    x, y = pixel_grid()
    left = texture(x, y, np.random.default_rng(seed))
    # solve x (1 - dx) - d0 + dx W/2 - dy (y - H/2) = x_r for x
    xl = (x + d0 - dx * W / 2 + dy * (y - H / 2)) / (1.0 - dx)
    right = texture(xl, y, np.random.default_rng(seed))
    return left, right, d0 + dx * (x - W / 2) + dy * (y - H / 2)


def face_pair(face, d_back: float, box, seed: int):
    """(left, right, true disparity) of a uniformly coloured rectangle ``box`` = (x0, x1, y0, y1)
    (left-image coordinates, half-open) on a plane of affine disparity ``face`` = (d0, dx, dy) (as
    in plane_pair), in front of a textured fronto-parallel background at disparity d_back. Edge
    pixels mix the two colours by the share of the pixel the face covers (box-filtered along x,
    AA_SAMPLES samples), as a renderer's anti-aliasing does, so an edge's position is sub-pixel."""
    d0, dx, dy = face
    x, y = pixel_grid()
    colour = np.array([180.0, 60.0, 40.0])
    x0, x1, y0, y1 = box
    rows = (y >= y0) & (y < y1)
    offsets = (np.arange(AA_SAMPLES) + 0.5) / AA_SAMPLES - 0.5
    cover_left = np.mean([(x + o >= x0 - 0.5) & (x + o < x1 - 0.5) for o in offsets], axis=0) * rows
    xl = [(x + o + d0 - dx * W / 2 + dy * (y - H / 2)) / (1.0 - dx) for o in offsets]  # left x the face puts there
    cover_right = np.mean([(v >= x0 - 0.5) & (v < x1 - 0.5) for v in xl], axis=0) * rows
    left = texture(x, y, np.random.default_rng(seed)).astype(np.float64)
    right = texture(x + d_back, y, np.random.default_rng(seed)).astype(np.float64)
    left = cover_left[..., None] * colour + (1 - cover_left[..., None]) * left
    right = cover_right[..., None] * colour + (1 - cover_right[..., None]) * right
    face_disp = d0 + dx * (x - W / 2) + dy * (y - H / 2)
    true = np.where(cover_left >= 0.5, face_disp, d_back)
    return np.rint(left).astype(np.uint8), np.rint(right).astype(np.uint8), true


def seen_by_right(true_disp):
    x, _ = pixel_grid()
    return x - true_disp >= 0.0


@pytest.mark.parametrize("d0, dx, dy", [(20.0, 0.0, 0.0), (24.5, 0.04, -0.03), (9.3, -0.02, 0.05)])
def test_textured_plane_depth_is_f_b_over_disparity_within_a_tenth_of_a_pixel(d0, dx, dy):
    left, right, true = plane_pair(d0, dx, dy, seed=3)
    out = stereo_depth(left, right, FX, BASELINE_M)
    seen = seen_by_right(true)
    ok = seen & (out.disparity_px > 0)
    assert ok.sum() >= MIN_COVERAGE * seen.sum()
    assert np.median(np.abs(out.disparity_px[ok] - true[ok])) < DISPARITY_TOL_PX
    z_true = FX * BASELINE_M / true[ok]
    # z = f b / d, so a disparity error delta gives a depth error z^2 delta / (f b)
    assert np.median(np.abs(out.depth_m[ok] - z_true) / (z_true ** 2 / (FX * BASELINE_M))) < DISPARITY_TOL_PX
    assert np.allclose(out.depth_m[ok] * out.disparity_px[ok], FX * BASELINE_M, rtol=1e-5)


def test_left_border_columns_inside_the_disparity_range_are_matched():
    # OpenCV's SGBM leaves its first numDisparities columns unmatched unless the images are padded
    left, right, true = plane_pair(20.0, 0.0, 0.0, seed=5)
    num = disparity_range_px(FX, BASELINE_M, StereoDepthConfig().min_depth_m)
    assert num > 40
    disp = semi_global_disparity(to_gray(left), to_gray(right), num)
    strip = np.s_[:, 24:num]            # right of the unseen 20 px strip, left of numDisparities
    assert np.mean(disp[strip] > 0) > MIN_COVERAGE
    assert np.median(np.abs(disp[strip] - 20.0)) < 0.5


def test_pixels_the_right_camera_does_not_see_are_invalid():
    left, right, true = plane_pair(20.0, 0.0, 0.0, seed=7)
    out = stereo_depth(left, right, FX, BASELINE_M)
    unseen = ~seen_by_right(true)
    assert unseen.sum() == 20 * H
    assert np.all(out.depth_m[unseen] == 0) and np.all(out.source[unseen] == SOURCE_NONE)


@pytest.mark.parametrize("face", [(30.0, 0.0, 0.0), (29.0, 0.05, -0.04), (33.0, 0.0, 0.06)])
def test_textureless_face_gets_the_plane_of_its_edges_not_the_background_disparity(face):
    # the face's left edge is half-occluded in the left view (the background beside it is hidden
    # from the right camera), so only the cross-checked right view pins that side
    box = (70, 130, 30, 95)
    left, right, true = face_pair(face, d_back=18.0, box=box, seed=11)
    out = stereo_depth(left, right, FX, BASELINE_M)
    x0, x1, y0, y1 = box
    interior = np.zeros((H, W), bool)
    interior[y0 + 4:y1 - 4, x0 + 4:x1 - 4] = True
    assert np.all(out.source[interior] == SOURCE_SURFACE)
    err = np.abs(out.disparity_px[interior] - true[interior])
    assert np.median(err) < SURFACE_MEDIAN_TOL_PX and np.max(err) < SURFACE_MAX_TOL_PX
    # the background is measured where both cameras see it, away from the face's edges
    back = np.zeros((H, W), bool)
    back[:, 25:50] = True   # right of the unseen strip, left of the half-occluded one
    assert np.mean(out.source[back] == SOURCE_MEASURED) > MIN_COVERAGE
    assert np.median(np.abs(out.disparity_px[back] - 18.0)) < DISPARITY_TOL_PX


def test_the_right_view_overrides_the_left_where_it_sees_a_nearer_surface():
    disp_l = np.zeros((1, 12), np.float32)
    measured_l = np.zeros((1, 12), bool)
    disp_l[0, [6, 7, 8]] = [2.0, 2.0, 4.4]
    measured_l[0, [6, 7, 8]] = True
    disp_r = np.zeros((1, 12), np.float32)
    measured_r = np.zeros((1, 12), bool)
    # right pixels 2, 3, 4 at disparity 4.2 match left pixels 6, 7, 8; right 9 at 4 leaves the image
    disp_r[0, [2, 3, 4, 9]] = 4.2
    measured_r[0, [2, 3, 4, 9]] = True
    d, m = cross_checked(disp_l, measured_l, disp_r, measured_r)
    assert m[0].tolist() == [False] * 6 + [True] * 3 + [False] * 3
    # 6 and 7: the right view's nearer surface; 8: the two agree within a pixel, the left value stays
    assert d[0, 6:9].tolist() == pytest.approx([4.2, 4.2, 4.4])
    # a farther right-view value never replaces a left measurement
    d2, _ = cross_checked(disp_l + 3.0 * measured_l, measured_l, disp_r, measured_r)
    assert d2[0, 6:9].tolist() == pytest.approx([5.0, 5.0, 7.4])


def test_pair_with_nothing_to_match_gives_no_depth():
    grey = np.full((H, W, 3), 128, np.uint8)
    out = stereo_depth(grey, grey, FX, BASELINE_M)
    assert np.all(out.depth_m == 0) and np.all(out.source == SOURCE_NONE)


def test_disparity_range_reaches_the_nearest_depth_in_multiples_of_16():
    for fx, b, zmin in ((277.1, 0.12, 0.3), (150.0, 0.12, 0.3), (500.0, 0.05, 0.2)):
        n = disparity_range_px(fx, b, zmin)
        assert n % 16 == 0 and n >= fx * b / zmin > n - 16


def test_keyframe_targets_sit_f_b_over_z_to_the_left_on_the_grid():
    d0 = 20.0
    left, right, true = plane_pair(d0, 0.0, 0.0, seed=13)
    grid = Grid.from_intrinsics(Intrinsics(FX, FY, CX, CY, W, H))
    T_right_left = np.eye(4)
    T_right_left[0, 3] = -BASELINE_M
    K = Intrinsics(FX, FY, CX, CY, W, H).K
    kf = stereo_keyframe(left, right, K, grid, T_right_left)
    z = FX * BASELINE_M / d0
    ok = kf.weight > 0
    assert ok.mean() > 0.7   # the cells over the unseen 20 px strip have no measurement
    assert np.median(np.abs(kf.inv_depth[ok] * z - 1)) < DISPARITY_TOL_PX / d0
    uv = grid.uv().reshape(-1, 2)
    assert np.allclose(kf.target_uv[ok, 1], uv[ok, 1])
    assert np.allclose(kf.target_uv[ok, 0], uv[ok, 0] - grid.fx * BASELINE_M * kf.inv_depth[ok])
    assert np.median(np.abs(uv[ok, 0] - kf.target_uv[ok, 0] - d0 / grid.factor)) < DISPARITY_TOL_PX / grid.factor
    assert kf.depth_m.shape == (H, W) and np.all(kf.inv_depth[~ok] == 0)


def test_the_batched_plane_fits_match_least_squares_on_each_inlier_set():
    """_least_squares_planes (normal equations, batched) against np.linalg.lstsq per inlier set,
    including a set whose points are collinear (singular: the lstsq fallback), and
    _grown_planes against the one-quantile-at-a-time loop it replaced."""
    from mvrope.slam.stereo_depth import (REGION_GROW_BANDS_PX, REGION_QUANTILES, _design, _grown_planes,
                                          _least_squares_planes)

    rng = np.random.default_rng(5)
    a, b = rng.uniform(-1, 1, 400), rng.uniform(-1, 1, 400)
    d = 20 + 3 * a - 2 * b + rng.normal(0, 0.2, 400)
    d[:120] = rng.uniform(5, 40, 120)                       # another surface's and wrong matches
    A = _design(a, b, 1)
    inliers = rng.random((400, 4)) < 0.6
    inliers[:, 3] = False
    inliers[:5, 3] = True
    A[:5] = [[1.0, t, 2 * t] for t in (0.1, 0.2, 0.3, 0.4, 0.5)]   # collinear in (a, b)
    planes = _least_squares_planes(A, d, inliers)
    for k in range(4):
        expected = np.linalg.lstsq(A[inliers[:, k]], d[inliers[:, k]], rcond=None)[0]
        np.testing.assert_allclose(planes[k], expected, rtol=1e-9, atol=1e-9)

    A = _design(a, b, 1)
    reference = []
    for level in np.quantile(d, REGION_QUANTILES):
        plane = np.array([level, 0.0, 0.0])
        for band in REGION_GROW_BANDS_PX:
            inl = np.abs(A @ plane - d) < band
            if inl.sum() < 3:
                break
            plane = np.linalg.lstsq(A[inl], d[inl], rcond=None)[0]
        reference.append(plane)
    np.testing.assert_allclose(_grown_planes(A, d), np.array(reference), rtol=1e-9, atol=1e-9)
