"""Full-resolution disparity of a rectified stereo pair, textureless object faces included.

Block matching alone fails on the generator's uniformly coloured objects: a face has no texture
to match, and a block that straddles the face's edge takes the disparity of the textured surface
behind it. The steps, one function each:

1. :func:`semi_global_disparity`: OpenCV's semi-global matching (Hirschmueller, PAMI 2008; 8
   paths) with its left-right check and uniqueness test. Both images are padded on the left by
   the disparity range, or OpenCV leaves the first ``numDisparities`` columns unmatched.
2. :func:`refine_disparity`: dense Lucas-Kanade along the epipolar line. Every pixel keeps its own
   disparity, and the Gauss-Newton normal equations are summed over a Gaussian window (the
   combined local-global scheme of Bruhn et al., IJCV 2005, in 1-D). This gives sub-pixel
   disparity without the block's bias at edges, because each neighbour's residual is taken at
   that neighbour's own disparity.
3. :func:`measured_mask`: a disparity counts as measured where the block has horizontal texture,
   the colour at the pixel itself agrees in both images (this catches a textureless pixel that
   took its textured neighbour's disparity), and the match lies inside the right image.
   :func:`cross_checked` adds the right view's own measurements (steps 1 to 3 on the mirrored
   pair, :func:`right_view_disparity`). An object's left edge is half-occluded in the left view,
   but the right view sees it plainly.
4. :func:`fit_flat_regions`: a face is a connected region whose colour gradient is below
   ``flat_grad_dn``. Each one gets a polynomial disparity surface d = phi(u, v) . theta. A
   plane's disparity is affine in the pixel, and the quadratic terms follow curved faces. The
   surface starts from a consensus fit to the measured disparities on the region's border,
   and is then refined by Gauss-Newton on the photometric residual of the region and its border
   band, so the face's edges line up in both images. This is segment-based stereo (Tao et al.,
   ICCV 2001; Klaus et al., ICPR 2006) with direct photometric fitting. A fit is accepted when
   the border's textured pixels agree and the fit is well constrained.

Everything else stays invalid (0): textured pixels whose match fails the checks, regions whose
surface is not pinned, and the strip at the left border that the right camera does not see.
An edge-aware interpolation into them was tried. On the small preset the extra pixels had 12 to
20 mm median error and pulled the object median up, so the SLAM falls back to its
bundle-adjusted depth there instead.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import cv2
import numpy as np
import scipy.sparse

from mvrope.errors import ConfigError

MIN_DISPARITY_PX = 1.0
"""Disparities below 1 px (beyond f b metres) are treated as no match."""
CROSS_CHECK_PX = 1.0
"""Largest disagreement (px) between the left and the right view's measurement of one pixel;
SGBM's own left-right check uses the same 1 px."""
FLAT = 0
"""Label of pixels that belong to no flat region."""
SOURCE_NONE, SOURCE_MEASURED, SOURCE_SURFACE = 0, 1, 2
"""Where a pixel's disparity came from (StereoDepth.source)."""


@dataclass(frozen=True)
class StereoDepthConfig:
    """Parameters of :func:`stereo_depth`.

    min_depth_m : nearest depth searched; it sets the disparity range f b / min_depth_m.
    block_px : SGBM block size (odd); the P1 and P2 smoothness penalties follow OpenCV's
    recommendation, 8 and 32 per block pixel.
    uniqueness_pct : SGBM uniqueness margin (%).
    lk_iterations, lk_sigma_px, lk_robust_dn, lk_max_step_px : dense Lucas-Kanade steps, Gaussian
    window sigma (px), Cauchy scale of the colour residual (8-bit units summed over RGB), and
    largest step per iteration (px).
    texture_dn : mean |d grey / dx| over the 5x5 block (8-bit units per px) that a measured pixel
    needs.
    photo_dn, photo_grad_px : colour consistency at the pixel. The largest channel difference
    must stay below photo_dn + photo_grad_px * |dI/dx|, which allows for a sub-pixel error on a
    steep edge.
    flat_grad_dn : colour gradient (8-bit units per px) below which a pixel belongs to a flat
    region.
    min_region_px : smallest flat region fitted.
    border_px : width of a region's border band, used both to start the fit and to align it.
    region_degree : 1 (plane) or 2 (quadratic) disparity surface.
    region_iterations : Gauss-Newton steps of the photometric surface fit.
    region_inlier_fraction : share of the textured border pixels the fitted surface must align.
    region_min_information : smallest eigenvalue of the fit's information on the constant and
    slope terms (8-bit units^2 over the border, in region-normalised coordinates). Below it the
    border does not pin the surface, e.g. when the border has only horizontal edges.
    cross_check : add the right view's measurements (module docstring, step 3).
    """

    min_depth_m: float = 0.3
    block_px: int = 5
    uniqueness_pct: int = 10
    lk_iterations: int = 10
    lk_sigma_px: float = 1.5
    lk_robust_dn: float = 20.0
    lk_max_step_px: float = 0.5
    texture_dn: float = 1.0
    photo_dn: float = 8.0
    photo_grad_px: float = 0.5
    flat_grad_dn: float = 2.0
    min_region_px: int = 40
    border_px: int = 3
    region_degree: int = 2
    region_iterations: int = 8
    region_inlier_fraction: float = 0.5
    region_min_information: float = 1e3
    cross_check: bool = True

    def __post_init__(self):
        if self.block_px < 3 or self.block_px % 2 == 0:
            raise ConfigError(f"stereo block_px must be odd and at least 3, got {self.block_px}")
        if self.region_degree not in (1, 2):
            raise ConfigError(f"stereo region_degree must be 1 or 2, got {self.region_degree}")
        if self.min_depth_m <= 0:
            raise ConfigError(f"stereo min_depth_m must be positive, got {self.min_depth_m}")


@dataclass(frozen=True)
class StereoDepth:
    """Dense stereo output of the left image.

    disparity_px : (H, W) float32, left x minus right x (px), 0 where invalid.
    depth_m : (H, W) float32 metric depth f b / disparity (m), 0 where invalid.
    source : (H, W) uint8, SOURCE_MEASURED or SOURCE_SURFACE, SOURCE_NONE where invalid.
    """

    disparity_px: np.ndarray
    depth_m: np.ndarray
    source: np.ndarray


INTERIOR_STRIDE_PX = 4
"""Sampling step of a region's interior in the surface fit."""
REGION_MIN_BORDER_POINTS = 12
"""A region needs this many measured border pixels to start a fit. Each start hypothesis uses 3,
and its support must come from several more."""
REGION_HYPOTHESES = 48
"""Border triples tried by the consensus start (they are spread around the region)."""
REGION_COLOUR_DN = 30.0
"""Colour distance (8-bit units summed over RGB) at which a border pixel's say in a region's
alignment check falls to 1/e: edge pixels that mix the region's colour count, the surface
across the edge does not."""
REGION_START_INLIER_PX = 0.5
"""Residual (px) within which a measured border disparity counts as agreeing with a start plane."""
REGION_QUANTILES = (0.1, 0.3, 0.5, 0.7, 0.9)
"""Quantiles of a region's border disparities where grown start hypotheses begin."""
REGION_GROW_BANDS_PX = (3.0, 1.5, REGION_START_INLIER_PX)
"""Shrinking residual bands (px) of the grown hypotheses' refits."""
REGION_STARTS = 4
"""Distinct consensus planes per region whose photometric alignment is compared before refining."""
REGION_MEASURED_INFO = 100.0
"""Weight of a measured border disparity in the surface fit, in the photometric term's units
(8-bit units^2 per px^2 of disparity): that of a pixel on a 10-unit-per-px edge."""
STRONG_GRADIENT_DN = 6.0
"""|dI/dx| (8-bit units per px, summed over RGB) of a left-image border pixel that can check a
surface's alignment."""
QUADRATIC_RIDGE = 1e-3
"""Ridge on the quadratic coefficients, relative to the information on the disparity offset. It
keeps the curved fit defined where the border pins only some of the curvature."""
REGION_CURVATURE_GAIN = 0.02
"""The curved surface replaces the plane only if it aligns this much more of the border: a flat
face seen only at its edges is fit as well by a family of curved surfaces, so the plane must win
the tie."""


def disparity_range_px(fx_px: float, baseline_m: float, min_depth_m: float) -> int:
    """SGBM's numDisparities (a multiple of 16) that reaches depth min_depth_m."""
    return max(16, int(np.ceil(fx_px * baseline_m / min_depth_m / 16.0)) * 16)


def semi_global_disparity(gray_l: np.ndarray, gray_r: np.ndarray, num_disparities: int,
                          config: StereoDepthConfig = StereoDepthConfig()) -> np.ndarray:
    """(H, W) float32 SGBM disparity (px) of the left image, 0 where SGBM rejects the match."""
    b = config.block_px
    sgbm = cv2.StereoSGBM_create(minDisparity=0, numDisparities=num_disparities, blockSize=b,
                                 P1=8 * b * b, P2=32 * b * b, disp12MaxDiff=1,
                                 uniquenessRatio=config.uniqueness_pct, speckleWindowSize=100, speckleRange=2,
                                 mode=cv2.STEREO_SGBM_MODE_HH)
    pad = num_disparities
    left = cv2.copyMakeBorder(gray_l, 0, 0, pad, 0, cv2.BORDER_REPLICATE)
    right = cv2.copyMakeBorder(gray_r, 0, 0, pad, 0, cv2.BORDER_REPLICATE)
    disp = sgbm.compute(left, right)[:, pad:].astype(np.float32) / 16.0
    return np.where(disp >= MIN_DISPARITY_PX, disp, 0.0).astype(np.float32)


def _x_gradient(image: np.ndarray) -> np.ndarray:
    """d image / dx per channel (8-bit units per px), Sobel normalised to a unit step."""
    img = np.asarray(image, dtype=np.float32)
    if img.ndim == 2:
        return cv2.Sobel(img, cv2.CV_32F, 1, 0, ksize=3) / 8.0
    return np.stack([cv2.Sobel(img[..., c], cv2.CV_32F, 1, 0, ksize=3) / 8.0 for c in range(img.shape[2])], -1)


def _channel_sum(image: np.ndarray) -> np.ndarray:
    """(H, W, C) -> (H, W) sum over the channels, written out: numpy's reduction over a short last
    axis is several times slower than adding the channel planes."""
    total = image[..., 0].copy()
    for c in range(1, image.shape[-1]):
        total += image[..., c]
    return total


def _pixel_grid(H: int, W: int) -> tuple[np.ndarray, np.ndarray]:
    gx, gy = np.meshgrid(np.arange(W, dtype=np.float32), np.arange(H, dtype=np.float32))
    return gx, gy


def refine_disparity(rgb_l: np.ndarray, rgb_r: np.ndarray, disparity_px: np.ndarray,
                     config: StereoDepthConfig = StereoDepthConfig()) -> np.ndarray:
    """(H, W) float32 disparity after dense Lucas-Kanade along the rows (module docstring, step 2),
    0 where the input is 0. The input must be within about a pixel where the images have texture."""
    IL = np.asarray(rgb_l, dtype=np.float32)
    IR = np.asarray(rgb_r, dtype=np.float32)
    H, W = disparity_px.shape
    gx, gy = _pixel_grid(H, W)
    IRx = _x_gradient(IR)
    valid = disparity_px > 0
    d = np.where(valid, disparity_px, 0.0).astype(np.float32)
    for _ in range(config.lk_iterations):
        mx = gx - d
        warped = cv2.remap(IR, mx, gy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        J = -cv2.remap(IRx, mx, gy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)  # d residual / d disparity
        e = warped - IL
        w = valid & (mx >= 0)
        w = w / (1.0 + (_channel_sum(np.abs(e)) / config.lk_robust_dn) ** 2)
        A = cv2.GaussianBlur((w * _channel_sum(J * J)).astype(np.float32), (0, 0), config.lk_sigma_px)
        g = cv2.GaussianBlur((w * _channel_sum(J * e)).astype(np.float32), (0, 0), config.lk_sigma_px)
        step = np.clip(-g / (A + 1.0), -config.lk_max_step_px, config.lk_max_step_px)
        d = np.where(valid, d + step, 0.0).astype(np.float32)
    return np.where(valid & (d >= MIN_DISPARITY_PX), d, 0.0).astype(np.float32)


def measured_mask(rgb_l: np.ndarray, rgb_r: np.ndarray, disparity_px: np.ndarray,
                  config: StereoDepthConfig = StereoDepthConfig()) -> np.ndarray:
    """(H, W) bool: where the disparity is a measurement (module docstring, step 3)."""
    IL = np.asarray(rgb_l, dtype=np.float32)
    IR = np.asarray(rgb_r, dtype=np.float32)
    H, W = disparity_px.shape
    gx, gy = _pixel_grid(H, W)
    mx = gx - disparity_px
    gray = cv2.cvtColor(np.ascontiguousarray(rgb_l), cv2.COLOR_RGB2GRAY)
    texture = cv2.blur(np.abs(_x_gradient(gray)), (5, 5))
    warped = cv2.remap(IR, mx.astype(np.float32), gy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    diff = np.abs(warped - IL).max(-1)
    slope = np.abs(_x_gradient(IL)).max(-1)
    return ((disparity_px > 0) & (mx >= 0) & (texture > config.texture_dn)
            & (diff <= config.photo_dn + config.photo_grad_px * slope))


def right_view_disparity(rgb_l: np.ndarray, rgb_r: np.ndarray, num_disparities: int,
                         config: StereoDepthConfig = StereoDepthConfig()) -> tuple[np.ndarray, np.ndarray]:
    """(disparity (H, W) float32 of the right image's pixels, the left image seeing pixel x_r at
    x_r + d; measured (H, W) bool): steps 1 to 3 on the mirrored pair, where the right image
    plays the left."""
    mirror_l, mirror_r = np.ascontiguousarray(rgb_r[:, ::-1]), np.ascontiguousarray(rgb_l[:, ::-1])
    gray_l = cv2.cvtColor(mirror_l, cv2.COLOR_RGB2GRAY)
    gray_r = cv2.cvtColor(mirror_r, cv2.COLOR_RGB2GRAY)
    disp = refine_disparity(mirror_l, mirror_r, semi_global_disparity(gray_l, gray_r, num_disparities, config), config)
    measured = measured_mask(mirror_l, mirror_r, disp, config)
    return np.ascontiguousarray(disp[:, ::-1]), np.ascontiguousarray(measured[:, ::-1])


def cross_checked(disp_l: np.ndarray, measured_l: np.ndarray, disp_r: np.ndarray,
                  measured_r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(disparity (H, W) float32, measured (H, W) bool) of the left image from both views'
    measurements. The right view's measurements are moved to the left pixel they match (x_r + d,
    rounded; the nearest surface wins where several land). Where the right view puts a nearer
    surface than the left view measured (by more than CROSS_CHECK_PX), or where only the right
    view measured, its value is kept. A point the right camera sees at that depth would hide
    whatever the left camera is said to see behind it. This fixes the uniform side of an object's
    left edge: a left block straddling the edge takes the textured background's disparity there,
    and the edge is half-occluded in the left view but plain in the right."""
    H, W = disp_l.shape
    ys, xs = np.nonzero(measured_r)
    d = disp_r[ys, xs]
    xl = np.rint(xs + d).astype(int)
    keep = xl < W
    moved = np.zeros(H * W, np.float32)
    np.maximum.at(moved, ys[keep] * W + xl[keep], d[keep])
    moved = moved.reshape(H, W)
    nearer = (moved > 0) & (~measured_l | (moved > disp_l + CROSS_CHECK_PX))
    disparity = np.where(nearer, moved, np.where(measured_l, disp_l, 0.0)).astype(np.float32)
    return disparity, measured_l | nearer


def colour_gradient(rgb: np.ndarray) -> np.ndarray:
    """(H, W) float32 largest per-channel gradient magnitude (8-bit units per px) of the slightly
    smoothed image."""
    img = cv2.GaussianBlur(np.asarray(rgb, dtype=np.float32), (0, 0), 0.7)
    gx = _x_gradient(img)
    gy = np.stack([cv2.Sobel(img[..., c], cv2.CV_32F, 0, 1, ksize=3) / 8.0 for c in range(img.shape[2])], -1)
    return np.sqrt((gx * gx + gy * gy).max(-1))


def flat_regions(rgb: np.ndarray, config: StereoDepthConfig = StereoDepthConfig()) -> tuple[np.ndarray, int]:
    """(labels (H, W) int64, count): 4-connected regions of colour gradient below flat_grad_dn with
    at least min_region_px pixels, labelled 1..count-1; FLAT (0) elsewhere."""
    flat = (colour_gradient(rgb) < config.flat_grad_dn).astype(np.uint8)
    n, lab = cv2.connectedComponents(flat, connectivity=4)
    lab = np.where(flat > 0, lab, FLAT).astype(np.int64)
    small = np.bincount(lab.ravel(), minlength=n) < config.min_region_px
    small[FLAT] = False
    lab[small[lab]] = FLAT
    keep = np.unique(lab)
    keep = keep[keep != FLAT]
    relabel = np.zeros(n, np.int64)
    relabel[keep] = np.arange(1, len(keep) + 1)
    return relabel[lab], len(keep) + 1


def _band_pairs(lab: np.ndarray, radius: int) -> tuple[np.ndarray, np.ndarray]:
    """(region label, flat pixel index) of the pixels of a region within 2 radius px of its edge
    (farther in, every INTERIOR_STRIDE_PX-th row and column), and of those outside it within
    ``radius`` px; a pixel near several regions appears once per region."""
    H, W = lab.shape
    ids = np.arange(H * W).reshape(H, W)
    inside = lab > FLAT
    # a region's deep interior is flat in both images and adds nothing but cost: keep a sparse grid of it
    depth_in = cv2.distanceTransform(inside.astype(np.uint8), cv2.DIST_L2, 3)
    v, u = np.mgrid[0:H, 0:W]
    sparse = (u % INTERIOR_STRIDE_PX == 0) & (v % INTERIOR_STRIDE_PX == 0)
    inside &= (depth_in <= 2 * radius) | sparse
    labels, pixels = [lab[inside]], [ids[inside]]
    for dy in range(-radius, radius + 1):
        for dx in range(-radius, radius + 1):
            if dy * dy + dx * dx > radius * radius or (dy == 0 and dx == 0):
                continue
            shifted = np.zeros((H, W), np.int64)   # label of the pixel at (y + dy, x + dx)
            shifted[max(-dy, 0):H - max(dy, 0), max(-dx, 0):W - max(dx, 0)] = \
                lab[max(dy, 0):H - max(-dy, 0), max(dx, 0):W - max(-dx, 0)]
            m = (shifted > FLAT) & (shifted != lab)
            labels.append(shifted[m])
            pixels.append(ids[m])
    key = np.unique(np.concatenate(labels) * (H * W) + np.concatenate(pixels))
    return key // (H * W), key % (H * W)


def _design(a: np.ndarray, b: np.ndarray, degree: int) -> np.ndarray:
    """Polynomial basis (K, 3) or (K, 6) of normalised region coordinates."""
    cols = [np.ones_like(a), a, b]
    if degree >= 2:
        cols += [a * a, a * b, b * b]
    return np.stack(cols, 1)


def _sample(image: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Bilinear samples (K[, C]) of image (H, W[, C]) at float coordinates (K,), edges replicated."""
    n = x.size
    if n == 0:
        return np.zeros((0,) + image.shape[2:], np.float32)
    cols = 256  # cv2.remap maps must stay below 32767 columns
    m = -(-n // cols) * cols
    mx = np.zeros(m, np.float32)
    my = np.zeros(m, np.float32)
    mx[:n], my[:n] = x, y
    out = cv2.remap(image, mx.reshape(-1, cols), my.reshape(-1, cols), cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_REPLICATE)
    return out.reshape((m,) + image.shape[2:])[:n]


def _least_squares_planes(A: np.ndarray, d: np.ndarray, inliers: np.ndarray) -> np.ndarray:
    """(k, 3) least-squares planes of d (m,) over the design A (m, 3), one per column of the
    inlier mask (m, k), by the normal equations (A's columns are normalised region coordinates,
    so they are well conditioned); np.linalg.lstsq where a system is near singular."""
    w = inliers.astype(np.float64)
    N = np.einsum("mi,mj,mk->kij", A, A, w)
    rhs = np.einsum("mi,m,mk->ki", A, d, w)
    planes = np.empty((inliers.shape[1], 3))
    good = np.linalg.cond(N) < 1e8
    if good.any():
        planes[good] = np.linalg.solve(N[good], rhs[good][..., None])[..., 0]
    for k in np.flatnonzero(~good):
        planes[k] = np.linalg.lstsq(A[inliers[:, k]], d[inliers[:, k]], rcond=None)[0]
    return planes


def _grown_planes(A: np.ndarray, d: np.ndarray) -> np.ndarray:
    """(len(REGION_QUANTILES), 3) planes grown from quantiles of the border disparities d (m,):
    each starts fronto-parallel at its quantile and is refit to the points within each band of
    REGION_GROW_BANDS_PX in turn, until a band holds fewer than 3 points. All quantiles at once."""
    planes = np.zeros((len(REGION_QUANTILES), 3))
    planes[:, 0] = np.quantile(d, REGION_QUANTILES)
    growing = np.ones(len(planes), bool)
    for band in REGION_GROW_BANDS_PX:
        inliers = np.abs(A @ planes.T - d[:, None]) < band           # (m, levels)
        growing &= inliers.sum(0) >= 3
        if not growing.any():
            break
        planes[growing] = _least_squares_planes(A, d, inliers[:, growing])
    return planes


def _consensus_planes(a: np.ndarray, b: np.ndarray, d: np.ndarray, count: int) -> tuple[np.ndarray, np.ndarray]:
    """Up to ``count`` distinct planes (k, 3) through border disparities d at (a, b), most supported
    first, with their support (k,): the share of the points within REGION_START_INLIER_PX.

    Hypotheses come from triples a third of the border apart, taken in angle order around the
    centroid, so each triple spans the region, and from planes grown from quantiles of the
    disparities. They are ranked by the number of points within
    REGION_START_INLIER_PX, and each kept one is refit by least squares on its points. A
    hypothesis counts as distinct when its disparity at the region centre differs by more than
    1 px from those already kept. Several are returned because repeated texture or an edge the
    block matcher got wrong can outvote the right plane; the photometric check decides. The
    choice is deterministic, so no random generator is needed."""
    m = len(d)
    order = np.argsort(np.arctan2(b - b.mean(), a - a.mean()), kind="stable")
    starts = np.linspace(0, m, REGION_HYPOTHESES, endpoint=False).astype(int)
    triples = order[(starts[:, None] + np.array([0, m // 3, (2 * m) // 3])[None]) % m]
    A = _design(a, b, 1)
    M = A[triples]                                              # (K, 3, 3)
    ok = np.abs(np.linalg.det(M)) > 1e-9
    theta = np.linalg.solve(M[ok], d[triples[ok]][..., None])[..., 0]
    # planes grown from border quantiles: a face whose border mixes its own disparity with the
    # background's rarely gets a triple of its own points. Start fronto-parallel at the quantile,
    # then refit to the points within a shrinking band, which tilts it onto a slanted face.
    theta = np.concatenate([theta, _grown_planes(A, d)])
    support = (np.abs(A @ theta.T - d[:, None]) < REGION_START_INLIER_PX).sum(0)
    kept, share = [], []
    for h in np.argsort(-support, kind="stable"):
        if support[h] < 3:
            break
        if any(abs(theta[h, 0] - q[0]) <= 1.0 for q in kept):
            continue
        inl = np.abs(A @ theta[h] - d) < REGION_START_INLIER_PX
        plane = np.linalg.lstsq(A[inl], d[inl], rcond=None)[0]
        if all(abs(plane[0] - q[0]) > 1.0 for q in kept):
            kept.append(plane)
            share.append(np.mean(np.abs(A @ plane - d) < REGION_START_INLIER_PX))
        if len(kept) == count:
            break
    return np.array(kept).reshape(-1, 3), np.array(share)


@dataclass(frozen=True)
class FlatRegionFit:
    """Surfaces of the flat regions of one image.

    labels : (H, W) int64 region of each pixel (FLAT = 0: none); theta : (R, p) polynomial
    coefficients per label (row 0 unused); accepted : (R,) bool; inlier_fraction,
    information : (R,) acceptance statistics; centre_px : (R, 2) and scale_px : (R,) the
    normalisation (u - cu) / s, (v - cv) / s of each region's coordinates; degree : 1 or 2.
    """

    labels: np.ndarray
    theta: np.ndarray
    accepted: np.ndarray
    inlier_fraction: np.ndarray
    information: np.ndarray
    centre_px: np.ndarray
    scale_px: np.ndarray
    degree: int

    def disparity(self) -> np.ndarray:
        """(H, W) float32 surface disparity on the accepted regions' pixels, 0 elsewhere."""
        H, W = self.labels.shape
        v, u = np.mgrid[0:H, 0:W]
        lab = self.labels
        a = (u - self.centre_px[lab, 0]) / self.scale_px[lab]
        b = (v - self.centre_px[lab, 1]) / self.scale_px[lab]
        d = _channel_sum(_design(a.ravel(), b.ravel(), self.degree) * self.theta[lab.ravel()]).reshape(H, W)
        return np.where((lab > FLAT) & self.accepted[lab] & (d >= MIN_DISPARITY_PX), d, 0.0).astype(np.float32)


def fit_flat_regions(rgb_l: np.ndarray, rgb_r: np.ndarray, disparity_px: np.ndarray, measured: np.ndarray,
                     config: StereoDepthConfig = StereoDepthConfig()) -> FlatRegionFit:
    """Polynomial disparity surfaces of the flat regions (module docstring, step 4)."""
    IL = np.asarray(rgb_l, dtype=np.float32).reshape(-1, 3)
    IR = np.asarray(rgb_r, dtype=np.float32)
    IRx = _x_gradient(IR)
    H, W = disparity_px.shape
    lab, n = flat_regions(rgb_l, config)
    L, P = _band_pairs(lab, config.border_px)
    py, px = np.divmod(P, W)
    px, py = px.astype(np.float64), py.astype(np.float64)
    count = np.maximum(np.bincount(L, minlength=n), 1).astype(np.float64)
    cu, cv = np.bincount(L, px, n) / count, np.bincount(L, py, n) / count
    spread = np.sqrt(np.maximum(np.bincount(L, (px - cu[L]) ** 2, n), np.bincount(L, (py - cv[L]) ** 2, n)) / count)
    scale = np.maximum(spread, 1.0)
    a, b = (px - cu[L]) / scale[L], (py - cv[L]) / scale[L]
    Phi = _design(a, b, config.region_degree)
    p = Phi.shape[1]
    theta = np.zeros((n, p))
    on_border = measured.ravel()[P]
    d_meas = disparity_px.ravel()[P].astype(np.float64)
    order = np.argsort(L, kind="stable")
    bounds = np.searchsorted(L[order], np.arange(n + 1))
    starts = np.zeros((REGION_STARTS, n, p))
    has_start = np.zeros((REGION_STARTS, n), bool)
    start_support = np.zeros((REGION_STARTS, n))
    for r in range(1, n):
        idx = order[bounds[r]:bounds[r + 1]]
        idx = idx[on_border[idx]]
        if len(idx) < REGION_MIN_BORDER_POINTS:
            continue
        planes, share = _consensus_planes(a[idx], b[idx], d_meas[idx], REGION_STARTS)
        starts[:len(planes), r, :3] = planes
        start_support[:len(planes), r] = share
        has_start[:len(planes), r] = True
    c = config.lk_robust_dn

    IL_P = IL[P]

    def residuals(theta):
        d = _channel_sum(Phi * theta[L])
        xr = px - d
        e = _sample(IR, xr, py) - IL_P
        J = -_sample(IRx, xr, py)                               # d residual / d disparity, (K, 3)
        return xr, e, J

    # how much a band pixel looks like its region: the far side of the region's edge (another
    # surface, textured or not) must neither pull the region's surface nor count against it
    own = lab.ravel()[P] == L
    area = np.maximum(np.bincount(L, own, n), 1)
    mean_rgb = np.stack([np.bincount(L, own * IL_P[:, k], n) for k in range(3)], 1) / area[:, None]
    likeness = np.exp(-_channel_sum(np.abs(IL_P - mean_rgb[L])) / REGION_COLOUR_DN)
    # the check counts the edges of the left image and those of the right image where the surface
    # maps a band pixel: a wrong surface moves a face's edge off its edge in the other image
    edge_left = _channel_sum(np.abs(_x_gradient(rgb_l))).ravel()[P] > STRONG_GRADIENT_DN

    def alignment(theta):
        """Share of each region's strongly textured band pixels (weighted by their likeness to
        the region) that the surface aligns."""
        xr, e, J = residuals(theta)
        strong = likeness * ((edge_left | (_channel_sum(np.abs(J)) > STRONG_GRADIENT_DN)) & (xr >= 0))
        agree = strong * (_channel_sum(np.abs(e)) < c)
        return np.bincount(L, agree, n) / np.maximum(np.bincount(L, strong, n), 1e-9)

    best = np.full(n, -1.0)
    for k in range(REGION_STARTS):
        # keep the start with the best sum of photometric alignment and measured support (both
        # shares in [0, 1]): either alone can be fooled, by a face edge that is half-occluded
        # in the left view or by repeated texture
        score = np.where(has_start[k], alignment(starts[k]) + start_support[k], -1.0)
        better = score > best
        theta[better], best[better] = starts[k, better], score[better]
    started = best >= 0
    per_region = scipy.sparse.csr_matrix((np.ones(len(L)), (L, np.arange(len(L)))), shape=(n, len(L)))

    def refine(theta, q):
        """Gauss-Newton on the first q coefficients: (theta, information (n, q, q))."""
        theta = theta.copy()
        Hm = np.zeros((n, q, q))
        ridge = np.where(np.arange(q) >= 3, QUADRATIC_RIDGE, 0.0)
        F = Phi[:, :q]
        iu, ju = np.triu_indices(q)
        FF = F[:, iu] * F[:, ju]            # the basis products of the information's upper triangle, (K, q(q+1)/2)
        for _ in range(config.region_iterations if started.any() else 0):
            xr, e, J = residuals(theta)
            w = likeness * (xr >= 0) / (1.0 + (_channel_sum(np.abs(e)) / c) ** 2)
            jj, je = w * _channel_sum(J * J), w * _channel_sum(J * e)
            # the measured disparities on the border as data too (Cauchy-weighted, so another
            # surface's do not count): they pin an edge the left view cannot check, one that
            # is half-occluded in it, through the right view's measurements
            rm = _channel_sum(F * theta[L, :q]) - d_meas
            wm = on_border * REGION_MEASURED_INFO / (1.0 + (rm / REGION_START_INLIER_PX) ** 2)
            jj, je = jj + wm, je + wm * rm
            g = per_region @ (je[:, None] * F)
            upper = per_region @ (jj[:, None] * FF)
            Hm = np.empty((n, q, q))
            Hm[:, iu, ju] = upper
            Hm[:, ju, iu] = upper
            lam = ridge[None] * Hm[started, 0, 0][:, None]            # relative to the offset's information
            A = Hm[started] + lam[:, :, None] * np.eye(q)[None] + 1e-6 * np.eye(q)[None]
            step = np.linalg.solve(A, (-g[started] - lam * theta[started, :q])[..., None])[..., 0]
            step[:, 0] = np.clip(step[:, 0], -2 * config.lk_max_step_px, 2 * config.lk_max_step_px)
            theta[started, :q] += step
        return theta, Hm

    theta, Hm = refine(theta, 3)
    fraction = alignment(theta)
    if p > 3:  # the curved surface only where it aligns clearly more of the border than the plane
        theta_c, Hm_c = refine(theta, p)
        fraction_c = alignment(theta_c)
        curved = fraction_c > fraction + REGION_CURVATURE_GAIN
        theta[curved], fraction[curved], Hm[curved] = theta_c[curved], fraction_c[curved], Hm_c[curved, :3, :3]
    information = np.linalg.eigvalsh(Hm[:, :3, :3] + 1e-12 * np.eye(3)[None])[:, 0]
    accepted = started & (fraction >= config.region_inlier_fraction) & (information >= config.region_min_information)
    accepted[FLAT] = False
    return FlatRegionFit(lab, theta, accepted, fraction, information, np.stack([cu, cv], 1), scale,
                         config.region_degree)


def stereo_depth(rgb_l: np.ndarray, rgb_r: np.ndarray, fx_px: float, baseline_m: float,
                 config: StereoDepthConfig = StereoDepthConfig()) -> StereoDepth:
    """Dense depth of the left image of a rectified pair (RGB (H, W, 3) uint8, equal intrinsics,
    right camera at +baseline_m along x). The four steps are in the module docstring."""
    gray_l = cv2.cvtColor(np.ascontiguousarray(rgb_l), cv2.COLOR_RGB2GRAY)
    gray_r = cv2.cvtColor(np.ascontiguousarray(rgb_r), cv2.COLOR_RGB2GRAY)
    num = disparity_range_px(fx_px, baseline_m, config.min_depth_m)
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="right-view") as pool:
        # the right view's matching on the second core (SGBM and the large array steps release the GIL)
        right = pool.submit(right_view_disparity, rgb_l, rgb_r, num, config) if config.cross_check else None
        disp = refine_disparity(rgb_l, rgb_r, semi_global_disparity(gray_l, gray_r, num, config), config)
        measured = measured_mask(rgb_l, rgb_r, disp, config)
        if right is not None:
            disp, measured = cross_checked(disp, measured, *right.result())
    surfaces = fit_flat_regions(rgb_l, rgb_r, disp, measured, config).disparity()
    combined = np.where(surfaces > 0, surfaces, np.where(measured, disp, 0.0))
    inside = (np.arange(disp.shape[1])[None, :] - combined) >= 0      # the match lies in the right image
    combined = np.where(inside, combined, 0.0).astype(np.float32)
    source = np.where(combined <= 0, SOURCE_NONE, np.where(surfaces > 0, SOURCE_SURFACE, SOURCE_MEASURED))
    depth = np.where(combined > 0, fx_px * baseline_m / np.maximum(combined, MIN_DISPARITY_PX), 0.0)
    return StereoDepth(combined, depth.astype(np.float32), source.astype(np.uint8))
