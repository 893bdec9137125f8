"""Full-resolution metric depth of a keyframe from a second keyframe at a known metric pose.

The monocular (IMU-scaled) SLAM has no second camera, but two of its keyframes at a known
relative pose T_b_a are a stereo pair with a general, unrectified geometry. The steps:

1. :func:`rectify_pair`: the rectifying rotations from OpenCV's ``cv2.stereoRectify`` (Bouguet's
   method: each camera turns by half the relative rotation, then both turn so that x lies along
   the baseline; zero distortion), followed by a quarter turn about z where OpenCV puts the
   baseline on the y axis or on -x, so camera b always ends up at +x of camera a ("right" camera,
   the convention of :func:`mvrope.slam.stereo_depth.stereo_depth`). The shared rectified camera
   matrix is our own: OpenCV's ``alpha = 1`` keeps every pixel by shrinking the focal length
   (by ~20 % for a 3 deg rotation at 320x240), which throws away resolution the matcher needs.
   Here the focal length stays max(fx, fy) and the rectified image is grown to the bounding box
   of camera a's whole image, so no pixel of a is lost or down-sampled.
2. ``cv2.initUndistortRectifyMap`` + ``cv2.remap`` resample both images, and
   :func:`mvrope.slam.stereo_depth.stereo_depth` measures the rectified disparity (baseline |t|).
3. :func:`depth_from_rectified`: each original pixel of a and its rectified counterpart share the
   ray r = K^-1 (u, v, 1): the rectified pixel is K_rect R1 r (dehomogenised), and the depth along
   a's own z axis is z_a = z_rect / (r1_3 . r), r1_3 the third row of the rectifying rotation R1.
   The disparity is sampled bilinearly (a plane's disparity is affine in the rectified pixel, so
   this is exact there), or at the nearest rectified pixel across a depth edge.
4. Unreliable pixels are dropped: those whose match falls outside camera b's image, and those
   whose disparity is too small for the baseline (relative depth error sigma_d / d above the
   configured bound).

:func:`choose_partner` picks the second keyframe: the candidate whose baseline-to-depth ratio is
closest to a target, among those that move mostly sideways. Rectification degenerates as the
epipole enters the image (forward motion), so such pairs are refused. :func:`choose_partners`
picks one on each side, and :func:`fuse_two_view_depths` cross-checks their two maps.

The depth is only as good as the relative pose: a baseline error enters the depth 1:1 (the
SLAM's scale error), and a relative rotation error delta shifts the disparity by about f delta,
0.5 px per 0.1 deg at f = 277 px. On ground-truth poses perturbed by 0.05 / 0.1 deg the object
median grew from 5.7 to 7.5 / 13 mm (320x240, ratio 0.12). Refining the pose from the pair's own
epipolar geometry (SGBM-seeded Lucas-Kanade matches, robust Sampson fit) was tried and dropped:
the matches lie mostly on the table plane, where the fundamental matrix is degenerate, and the
fit moved ground-truth poses by 0.06-0.24 deg.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Sequence

import cv2
import numpy as np

from mvrope.errors import ConfigError, MvropeError
from mvrope.slam.stereo_depth import StereoDepthConfig, stereo_depth

logger = logging.getLogger(__name__)

MIN_BASELINE_M = 1e-4
"""Below 0.1 mm two keyframes are the same viewpoint: no pair."""
MIN_RAY_Z = 0.05
"""A rectified ray of camera a's image must keep this forward component (cos of ~87 deg), or the
rectified image would be unbounded."""
RECTIFY_CHECK_TOL = 1e-6
"""After rectification the relative rotation is the identity and the baseline lies on +x, to
round-off; anything larger is a bug in the frame bookkeeping."""


class TwoViewGeometryError(MvropeError):
    """Two keyframes cannot be rectified into a usable stereo pair (no or forward baseline)."""


@dataclass(frozen=True)
class TwoViewDepthConfig:
    """Parameters of :func:`two_view_depth`.

    stereo : the rectified pair's matcher (its min_depth_m sets the disparity range).
    disparity_sigma_px : disparity error assumed for the reliability test (px).
    max_relative_error : largest relative depth error sigma_d / d kept; with sigma_d = 0.25 px
    and 0.02 a disparity needs 12.5 px.
    max_forward_fraction : largest |baseline . z_a| / |baseline|; beyond it the pair is refused.
    max_rectified_scale : the rectified image may be at most this many times the original's
    width and height.
    edge_px : the four rectified disparities around a back-mapped pixel are interpolated when
    they span at most this (px), else the nearest is taken (a depth edge).
    b_margin_px : a match must lie this far inside camera b's image (the matcher's block
    half-width): nearer the border its block holds replicated border pixels.
    """

    stereo: StereoDepthConfig = field(default_factory=StereoDepthConfig)
    disparity_sigma_px: float = 0.25
    max_relative_error: float = 0.02
    max_forward_fraction: float = 0.5
    max_rectified_scale: float = 2.0
    edge_px: float = 1.0
    b_margin_px: float = 2.0

    def __post_init__(self):
        if not 0.0 < self.max_forward_fraction < 1.0:
            raise ConfigError(f"two-view max_forward_fraction must be in (0, 1), got {self.max_forward_fraction}")
        if self.disparity_sigma_px <= 0 or self.max_relative_error <= 0:
            raise ConfigError("two-view disparity_sigma_px and max_relative_error must be positive, got "
                              f"{self.disparity_sigma_px} and {self.max_relative_error}")
        if self.max_rectified_scale < 1.0:
            raise ConfigError(f"two-view max_rectified_scale must be at least 1, got {self.max_rectified_scale}")


@dataclass(frozen=True)
class Rectification:
    """A rectified two-view pair.

    R_recta_a, R_rectb_b : (3, 3) rotations from camera a's (b's) frame to its rectified frame;
    in the rectified frames the cameras are parallel and b sits at (+baseline_m, 0, 0) of a.
    K_rect : (3, 3) shared rectified camera matrix (square pixels, px); size_wh : (W_r, H_r) px.
    baseline_m : |t| of T_b_a (m).
    """

    R_recta_a: np.ndarray
    R_rectb_b: np.ndarray
    K_rect: np.ndarray
    size_wh: tuple[int, int]
    baseline_m: float

    @property
    def f_rect_px(self) -> float:
        return float(self.K_rect[0, 0])


def baseline_geometry(T_b_a: np.ndarray) -> tuple[float, float, float]:
    """(baseline (m), forward fraction |c_z| / |c| of camera b's centre c in camera a's frame,
    relative rotation angle (rad)) of the relative pose T_b_a (maps points of a into b)."""
    R, t = T_b_a[:3, :3], T_b_a[:3, 3]
    centre_b_in_a = -R.T @ t
    baseline = float(np.linalg.norm(centre_b_in_a))
    forward = abs(centre_b_in_a[2]) / baseline if baseline > 0 else 1.0
    angle = float(np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)))
    return baseline, float(forward), angle


def _rotation_z(angle_rad: float) -> np.ndarray:
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _boundary_pixels(W: int, H: int) -> np.ndarray:
    """(N, 2) points along the outer edge of a W x H image's pixels (pixel centres at integers)."""
    xs = np.linspace(-0.5, W - 0.5, 2 * W + 1)
    ys = np.linspace(-0.5, H - 0.5, 2 * H + 1)
    return np.concatenate([np.stack([xs, np.full_like(xs, -0.5)], 1), np.stack([xs, np.full_like(xs, H - 0.5)], 1),
                           np.stack([np.full_like(ys, -0.5), ys], 1), np.stack([np.full_like(ys, W - 0.5), ys], 1)])


def rectify_pair(K: np.ndarray, T_b_a: np.ndarray, size_wh: tuple[int, int],
                 config: TwoViewDepthConfig = TwoViewDepthConfig()) -> Rectification:
    """Rectification of cameras a and b (shared intrinsics K, image size (W, H) px, T_b_a metric)
    with b at +x of a (module docstring, step 1). Raises TwoViewGeometryError for no baseline,
    a mostly forward baseline, or a rectified image beyond max_rectified_scale."""
    K = np.asarray(K, dtype=np.float64)
    T_b_a = np.asarray(T_b_a, dtype=np.float64)
    W, H = int(size_wh[0]), int(size_wh[1])
    baseline, forward, _ = baseline_geometry(T_b_a)
    if baseline < MIN_BASELINE_M:
        raise TwoViewGeometryError(f"two-view pair has no baseline ({baseline * 1000:.3f} mm)")
    if forward > config.max_forward_fraction:
        raise TwoViewGeometryError(f"two-view baseline is {forward:.2f} along the optical axis "
                                   f"(at most {config.max_forward_fraction:.2f}): rectification degenerates")
    R, t = T_b_a[:3, :3], T_b_a[:3, 3]
    zero = np.zeros(5)
    R1, R2, *_ = cv2.stereoRectify(K, zero, K, zero, (W, H), R, t.reshape(3, 1), alpha=1.0)
    # quarter turn about z so that b's centre lands on +x (OpenCV keeps the sign and may pick y)
    centre_rect = R1 @ (-R.T @ t)
    turn = _rotation_z(-np.pi / 2 * np.rint(np.arctan2(centre_rect[1], centre_rect[0]) / (np.pi / 2)))
    R_recta_a, R_rectb_b = turn @ R1, turn @ R2
    if (np.abs(R_rectb_b @ R @ R_recta_a.T - np.eye(3)).max() > RECTIFY_CHECK_TOL
            or np.abs(R_rectb_b @ t - np.array([-baseline, 0.0, 0.0])).max() > RECTIFY_CHECK_TOL * max(baseline, 1.0)):
        raise AssertionError(f"rectification of T_b_a = {T_b_a.tolist()} is not parallel with b at +x")
    # the rectified camera: focal length kept, image grown to the bounding box of a's whole image
    f = max(K[0, 0], K[1, 1])
    edge = _boundary_pixels(W, H)
    rays = R_recta_a @ np.linalg.solve(K, np.vstack([edge.T, np.ones(len(edge))]))
    if rays[2].min() < MIN_RAY_Z * np.linalg.norm(rays, axis=0).max():
        raise TwoViewGeometryError("two-view rectification turns camera a's image edge behind the camera")
    xy = f * rays[:2] / rays[2]
    lo, hi = xy.min(axis=1), xy.max(axis=1)
    # one rectified pixel more on each side: every original pixel then has its four rectified
    # neighbours inside the image
    W_r, H_r = int(np.ceil(hi[0] - lo[0] + 1.5)), int(np.ceil(hi[1] - lo[1] + 1.5))
    if W_r > config.max_rectified_scale * W or H_r > config.max_rectified_scale * H:
        raise TwoViewGeometryError(f"two-view rectified image would be {W_r}x{H_r} px for a {W}x{H} image "
                                   f"(at most {config.max_rectified_scale:g} times)")
    K_rect = np.array([[f, 0.0, 0.5 - lo[0]], [0.0, f, 0.5 - lo[1]], [0.0, 0.0, 1.0]])
    return Rectification(R_recta_a, R_rectb_b, K_rect, (W_r, H_r), baseline)


def rectification_maps(K: np.ndarray, rect: Rectification, camera: str) -> tuple[np.ndarray, np.ndarray]:
    """(map_x, map_y) (H_r, W_r) float32: the original pixel of camera "a" or "b" that each
    rectified pixel samples (``cv2.initUndistortRectifyMap``, zero distortion)."""
    R = {"a": rect.R_recta_a, "b": rect.R_rectb_b}[camera]
    return cv2.initUndistortRectifyMap(np.asarray(K, np.float64), None, R, rect.K_rect, rect.size_wh, cv2.CV_32FC1)


def _remapped(rgb: np.ndarray, K: np.ndarray, rect: Rectification, camera: str) -> np.ndarray:
    """Camera's image resampled into its rectified frame (bilinear; border replicated, so a flat
    face that touches the border stays one flat region)."""
    map_x, map_y = rectification_maps(K, rect, camera)
    return cv2.remap(np.ascontiguousarray(rgb), map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def rectified_pixels(K: np.ndarray, rect: Rectification, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(x_r, y_r) float64: the rectified pixel of camera a on the same ray as original pixel (u, v)."""
    ray = np.linalg.solve(np.asarray(K, np.float64), np.stack([u, v, np.ones_like(u)]).reshape(3, -1))
    p = rect.K_rect @ rect.R_recta_a @ ray
    return (p[0] / p[2]).reshape(np.shape(u)), (p[1] / p[2]).reshape(np.shape(u))


def original_depth(K: np.ndarray, rect: Rectification, u: np.ndarray, v: np.ndarray,
                   z_rect_m: np.ndarray) -> np.ndarray:
    """Depth along camera a's own z axis (m) of the point at rectified depth z_rect_m on the ray of
    original pixel (u, v): z_a = z_rect / (r1_3 . K^-1 (u, v, 1)), r1_3 the third row of R_recta_a."""
    ray = np.linalg.solve(np.asarray(K, np.float64), np.stack([u, v, np.ones_like(u)]).reshape(3, -1))
    return np.asarray(z_rect_m) / (rect.R_recta_a[2] @ ray).reshape(np.shape(u))


def sample_disparity(disparity_px: np.ndarray, x: np.ndarray, y: np.ndarray, edge_px: float) -> np.ndarray:
    """Disparity (px, 0 = none) at float rectified coordinates (x, y): bilinear where the four
    neighbours are all valid and span at most edge_px, else the nearest pixel's value."""
    H, W = disparity_px.shape
    x0, y0 = np.floor(x).astype(np.int64), np.floor(y).astype(np.int64)
    ax, ay = x - x0, y - y0
    corners, inside = [], np.ones(x.shape, bool)
    for dy in (0, 1):
        for dx in (0, 1):
            xi, yi = x0 + dx, y0 + dy
            ok = (xi >= 0) & (xi < W) & (yi >= 0) & (yi < H)
            inside &= ok
            corners.append(np.where(ok, disparity_px[np.clip(yi, 0, H - 1), np.clip(xi, 0, W - 1)], 0.0))
    c = np.stack(corners)                                       # (4, ...): (0,0) (1,0) (0,1) (1,1)
    bilinear = ((1 - ay) * ((1 - ax) * c[0] + ax * c[1]) + ay * ((1 - ax) * c[2] + ax * c[3]))
    smooth = inside & (c > 0).all(0) & (c.max(0) - c.min(0) <= edge_px)
    xn, yn = np.rint(x).astype(np.int64), np.rint(y).astype(np.int64)
    near_ok = (xn >= 0) & (xn < W) & (yn >= 0) & (yn < H)
    nearest = np.where(near_ok, disparity_px[np.clip(yn, 0, H - 1), np.clip(xn, 0, W - 1)], 0.0)
    return np.where(smooth, bilinear, nearest)


def depth_from_rectified(K: np.ndarray, rect: Rectification, disparity_rect_px: np.ndarray,
                         shape_hw: tuple[int, int], edge_px: float = 1.0) -> np.ndarray:
    """(H, W) float32 depth (m, 0 = invalid) in camera a's original image from the rectified
    disparity (H_r, W_r) px of camera a (module docstring, step 3)."""
    H, W = shape_hw
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    x_r, y_r = rectified_pixels(K, rect, u, v)
    d = sample_disparity(np.asarray(disparity_rect_px, np.float64), x_r, y_r, edge_px)
    z_rect = np.where(d > 0, rect.f_rect_px * rect.baseline_m / np.maximum(d, 1e-9), 0.0)
    z = original_depth(K, rect, u, v, z_rect)
    return np.where((d > 0) & (z > 0), z, 0.0).astype(np.float32)


def _inside(map_x: np.ndarray, map_y: np.ndarray, W: int, H: int, margin_px: float) -> np.ndarray:
    return ((map_x >= -0.5 + margin_px) & (map_x <= W - 0.5 - margin_px)
            & (map_y >= -0.5 + margin_px) & (map_y <= H - 0.5 - margin_px))


def two_view_depth(rgb_a: np.ndarray, rgb_b: np.ndarray, K: np.ndarray, T_b_a: np.ndarray,
                   config: TwoViewDepthConfig = TwoViewDepthConfig()) -> np.ndarray:
    """(H, W) float32 metric depth (m, 0 = invalid) of keyframe a's original image from keyframes
    a and b (RGB (H, W, 3) uint8, shared intrinsics K (3, 3) px, T_b_a (4, 4) metric, maps points of
    camera a into camera b). Steps in the module docstring; raises TwoViewGeometryError for a pair
    that cannot be rectified. About 0.5 s at 320x240, nearly all of it in stereo_depth."""
    H, W = rgb_a.shape[:2]
    rect = rectify_pair(K, T_b_a, (W, H), config)
    ax, ay = rectification_maps(K, rect, "a")
    bx, by = rectification_maps(K, rect, "b")
    rect_a, rect_b = _remapped(rgb_a, K, rect, "a"), _remapped(rgb_b, K, rect, "b")
    disparity = stereo_depth(rect_a, rect_b, rect.f_rect_px, rect.baseline_m, config.stereo).disparity_px
    # reliable: on a's image, matched inside b's image, disparity large enough for the baseline
    H_r, W_r = disparity.shape
    xr, yr = np.meshgrid(np.arange(W_r, dtype=np.float32), np.arange(H_r, dtype=np.float32))
    match_x = xr - disparity
    in_b = cv2.remap(_inside(bx, by, W, H, config.b_margin_px).astype(np.uint8), match_x, yr,
                     cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0) > 0
    # rectified pixels just off a's image (replicated border) still serve its edge pixels' interpolation
    keep = ((disparity > 0) & _inside(ax, ay, W, H, -1.0) & in_b
            & (disparity >= config.disparity_sigma_px / config.max_relative_error))
    depth = depth_from_rectified(K, rect, np.where(keep, disparity, 0.0), (H, W), config.edge_px)
    logger.debug("two-view depth: baseline %.1f mm, rectified %dx%d, %.0f %% of pixels",
                 1000 * rect.baseline_m, W_r, H_r, 100 * np.mean(depth > 0))
    return depth


@dataclass(frozen=True)
class PartnerConfig:
    """Parameters of :func:`choose_partner`.

    target_ratio : wanted baseline / median scene depth. On the small preset's 300-frame orbit
    and hand-held sequences (seed 0, the IMU SLAM's keyframes and poses) the object median error
    was 8.7 / 7.8 mm at 0.08, 7.7 / 6.3 mm at 0.12 and 8.8 / 6.0 mm at 0.16, with coverage
    0.81 / 0.77, 0.79 / 0.78 and 0.77 / 0.69: a longer baseline measures depth finer but sees
    less of each object from both views and turns the views further apart.
    min_ratio, max_ratio : the ratio range accepted at all (a shorter baseline gives no useful
    disparity, a longer one too little overlap).
    max_forward_fraction : largest |baseline . z_a| / |baseline| (as in TwoViewDepthConfig).
    max_rotation_rad : largest relative rotation between the two keyframes.
    """

    target_ratio: float = 0.12
    min_ratio: float = 0.02
    max_ratio: float = 0.3
    max_forward_fraction: float = 0.5
    max_rotation_rad: float = np.deg2rad(30.0)

    def __post_init__(self):
        if not 0 < self.min_ratio <= self.target_ratio <= self.max_ratio:
            raise ConfigError("partner ratios must satisfy 0 < min_ratio <= target_ratio <= max_ratio, got "
                              f"{self.min_ratio}, {self.target_ratio}, {self.max_ratio}")


def _partner_cost(T_world_cam_a: np.ndarray, T_world_cam_b: np.ndarray, median_depth_m: float,
                  config: PartnerConfig) -> tuple[float, float]:
    """(cost, sideways x of b's centre in camera a's frame (m)) of a candidate partner; cost is
    |log(ratio / target)|, inf where the candidate fails a test of :func:`choose_partner`."""
    T_b_a = np.linalg.inv(np.asarray(T_world_cam_b, np.float64)) @ np.asarray(T_world_cam_a, np.float64)
    baseline, forward, angle = baseline_geometry(T_b_a)
    x_b = float((-T_b_a[:3, :3].T @ T_b_a[:3, 3])[0])
    ratio = baseline / median_depth_m
    if (baseline < MIN_BASELINE_M or forward > config.max_forward_fraction or angle > config.max_rotation_rad
            or not config.min_ratio <= ratio <= config.max_ratio):
        return np.inf, x_b
    return float(abs(np.log(ratio / config.target_ratio))), x_b


def choose_partners(T_world_cam_a: np.ndarray, candidates_T_world_cam: Sequence[np.ndarray], median_depth_m: float,
                    config: PartnerConfig = PartnerConfig()) -> tuple[int | None, int | None]:
    """(left, right): indices into candidates_T_world_cam of the best partner (as in
    :func:`choose_partner`) whose centre lies at -x, and at +x, of camera a (None where there is
    none). Their depth maps miss opposite strips (the side of each object that only camera a
    sees), and their errors are independent enough to cross-check
    (:func:`fuse_two_view_depths`)."""
    best = {-1: (np.inf, None), 1: (np.inf, None)}
    if not median_depth_m > 0:
        return None, None
    for i, T_world_b in enumerate(candidates_T_world_cam):
        cost, x_b = _partner_cost(T_world_cam_a, T_world_b, median_depth_m, config)
        side = 1 if x_b > 0 else -1
        if cost < best[side][0]:
            best[side] = (cost, i)
    return best[-1][1], best[1][1]


def choose_partner(T_world_cam_a: np.ndarray, candidates_T_world_cam: Sequence[np.ndarray], median_depth_m: float,
                   config: PartnerConfig = PartnerConfig()) -> int | None:
    """Index into candidates_T_world_cam (each (4, 4), metric) of keyframe a's stereo partner: the
    one whose baseline / median_depth_m is closest to target_ratio (in log ratio), among those
    inside the ratio range, moving mostly sideways and turning less than max_rotation_rad. None
    when no candidate qualifies (e.g. all move along the optical axis)."""
    if not median_depth_m > 0:
        return None
    costs = [_partner_cost(T_world_cam_a, T, median_depth_m, config)[0] for T in candidates_T_world_cam]
    if not costs or not np.isfinite(min(costs)):
        return None
    return int(np.argmin(costs))


def fuse_two_view_depths(depths_m: Sequence[np.ndarray], rel_tol: float = 0.01) -> np.ndarray:
    """(H, W) float32 depth (m, 0 = invalid) of keyframe a from several two-view depth maps of it
    (each (H, W), 0 = invalid). Where one map has a value it is kept; where several have, the
    values within rel_tol of their median are averaged if at least two agree, and the pixel is
    dropped otherwise: two pairs with different baselines rarely make the same mistake (a face
    fit to the wrong plane, a repeated-texture match). On the 300-frame orbit / hand-held
    sequences (seed 0, IMU SLAM poses, ratio 0.12) fusing the left and right partners' maps took
    the object median from 7.7 / 6.3 to 6.3 / 5.5 mm and its 90th percentile from 74 / 56 to
    44 / 41 mm, at coverage 0.69 / 0.70 instead of 0.79 / 0.78."""
    stack = np.stack([np.asarray(d, np.float64) for d in depths_m])
    valid = stack > 0
    count = valid.sum(0)
    values = np.where(valid, stack, np.nan)
    values[0][count == 0] = 0.0                             # no all-NaN column for nanmedian
    median = np.nanmedian(values, axis=0)
    agree = valid & (np.abs(stack - median) <= rel_tol * np.maximum(median, 1e-9))
    n_agree = agree.sum(0)
    mean = (stack * agree).sum(0) / np.maximum(n_agree, 1)
    single = stack.max(0)
    out = np.where(count == 1, single, np.where(n_agree >= 2, mean, 0.0))
    return out.astype(np.float32)
