"""Lens distortion in OpenCV's two camera models (issue 15).

A camera point (X, Y, Z) has normalised pinhole coordinates x = X / Z, y = Y / Z, r^2 = x^2 + y^2.

- ``radtan`` (Brown-Conrady, ``cv2.projectPoints``; coefficients k1 k2 p1 p2 [k3])::

      x_d = x (1 + k1 r^2 + k2 r^4 + k3 r^6) + 2 p1 x y + p2 (r^2 + 2 x^2)
      y_d = y (1 + k1 r^2 + k2 r^4 + k3 r^6) + p1 (r^2 + 2 y^2) + 2 p2 x y

- ``equidistant`` (Kannala-Brandt fisheye, ``cv2.fisheye``; coefficients k1 k2 k3 k4), with
  theta = atan(r)::

      theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8),   (x_d, y_d) = theta_d / r (x, y)

The pixel is ``K [x_d, y_d, 1]``. OpenCV is the reference for both directions: forward with
``projectPoints``, backward with ``undistortPoints`` run to convergence (its default five
iterations leave up to ~0.7 px on a strong lens; :data:`UNDISTORT_CRITERIA` leaves < 1e-9 px).

A lens "folds" the image when its radial map stops increasing inside the image: two directions
then land on one pixel. :func:`check_lens` refuses such a lens, and one whose image corners look
more than :data:`MAX_FIELD_DEG` off axis (a pinhole renderer cannot cover that field).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

DISTORTION_MODELS: tuple[str, ...] = ("radtan", "equidistant")
COEFFICIENT_COUNTS: dict[str, tuple[int, ...]] = {"radtan": (4, 5), "equidistant": (4,)}
COEFFICIENT_NAMES: dict[str, str] = {"radtan": "k1 k2 p1 p2 [k3]", "equidistant": "k1 k2 k3 k4"}

MAX_FIELD_DEG = 75.0
"""Largest angle off the optical axis (deg) an image corner may see: the pinhole render that a
distorted image is resampled from grows as tan(angle) and is 3.7 focal lengths wide at 75 deg."""

UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-14)
"""undistortPoints run to convergence (OpenCV's default is five iterations)."""

_FOLD_STEP_DEG = 0.01


@dataclass(frozen=True)
class LensDistortion:
    """A lens: ``model`` in DISTORTION_MODELS and its OpenCV coefficients (see the module docstring)."""

    model: str
    coeffs: tuple[float, ...]

    def __post_init__(self):
        if self.model not in DISTORTION_MODELS:
            raise ValueError(f"distortion_model: expected one of none, {', '.join(DISTORTION_MODELS)}, "
                             f"got {self.model!r}")
        counts = COEFFICIENT_COUNTS[self.model]
        if len(self.coeffs) not in counts:
            raise ValueError(f"distortion_coeffs: the {self.model} model takes {COEFFICIENT_NAMES[self.model]}, "
                             f"got {len(self.coeffs)} values")
        if not all(isinstance(c, (int, float)) and not isinstance(c, bool) and math.isfinite(c) for c in self.coeffs):
            raise ValueError(f"distortion_coeffs: expected finite numbers, got {list(self.coeffs)!r}")
        object.__setattr__(self, "coeffs", tuple(float(c) for c in self.coeffs))

    @property
    def cv_coeffs(self) -> np.ndarray:
        """The coefficients as OpenCV takes them, float64."""
        return np.asarray(self.coeffs, dtype=np.float64)

    @property
    def is_fisheye(self) -> bool:
        return self.model == "equidistant"

    def to_dict(self) -> dict:
        """The keys sequence.json's "intrinsics" carries beside fx fy cx cy."""
        return {"distortion_model": self.model, "distortion_coeffs": list(self.coeffs)}

    @classmethod
    def from_dict(cls, d: dict) -> "LensDistortion | None":
        """The lens of an "intrinsics" dict; None when it has none (a pinhole camera)."""
        model = d.get("distortion_model", "none")
        if model in (None, "none"):
            return None
        coeffs = d.get("distortion_coeffs")
        if not isinstance(coeffs, (list, tuple)):
            raise ValueError(f"distortion_coeffs: expected a list of numbers, got {coeffs!r}")
        return cls(str(model), tuple(coeffs))

    def project(self, xy: np.ndarray, K: np.ndarray) -> np.ndarray:
        """(N, 2) normalised pinhole coordinates -> (N, 2) distorted pixels through ``K`` (OpenCV)."""
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        points = np.concatenate([xy, np.ones((len(xy), 1))], axis=1).reshape(-1, 1, 3)
        zero = np.zeros((3, 1))
        K = np.asarray(K, dtype=np.float64)
        if self.is_fisheye:
            out, _ = cv2.fisheye.projectPoints(points, zero, zero, K, self.cv_coeffs)
        else:
            out, _ = cv2.projectPoints(points, zero, zero, K, self.cv_coeffs)
        return out.reshape(-1, 2)

    def undistort(self, uv: np.ndarray, K: np.ndarray) -> np.ndarray:
        """(N, 2) distorted pixels -> (N, 2) normalised pinhole coordinates (OpenCV, to convergence)."""
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 1, 2)
        K = np.asarray(K, dtype=np.float64)
        if self.is_fisheye:
            out = cv2.fisheye.undistortPoints(uv, K, self.cv_coeffs, criteria=UNDISTORT_CRITERIA)
        else:
            out = cv2.undistortPoints(uv, K, self.cv_coeffs, None, None, None, UNDISTORT_CRITERIA)
        return out.reshape(-1, 2)

    def radial_profile(self, theta_rad: np.ndarray) -> np.ndarray:
        """Distorted normalised radius of a ray ``theta_rad`` off axis (tangential terms left out)."""
        theta = np.asarray(theta_rad, dtype=np.float64)
        if self.is_fisheye:
            k = self.coeffs
            t2 = theta * theta
            return theta * (1 + t2 * (k[0] + t2 * (k[1] + t2 * (k[2] + t2 * k[3]))))
        k1, k2 = self.coeffs[0], self.coeffs[1]
        k3 = self.coeffs[4] if len(self.coeffs) == 5 else 0.0
        r = np.tan(theta)
        r2 = r * r
        return r * (1 + r2 * (k1 + r2 * (k2 + r2 * k3)))


def image_border_pixels(width: int, height: int) -> np.ndarray:
    """(N, 2) pixel coordinates of the outer edge of the image's pixels (centres at integers, so
    the edge runs at -0.5 and W - 0.5), one per pixel side, corners included."""
    u = np.arange(-0.5, width, 1.0)
    u = np.append(u, width - 0.5) if u[-1] < width - 0.5 else u
    v = np.arange(-0.5, height, 1.0)
    v = np.append(v, height - 0.5) if v[-1] < height - 0.5 else v
    top = np.stack([u, np.full_like(u, -0.5)], 1)
    bottom = np.stack([u, np.full_like(u, height - 0.5)], 1)
    left = np.stack([np.full_like(v, -0.5), v], 1)
    right = np.stack([np.full_like(v, width - 0.5), v], 1)
    return np.concatenate([top, bottom, left, right])


def check_lens(lens: LensDistortion, K: np.ndarray, width: int, height: int) -> None:
    """Raise ValueError (one line) if ``lens`` folds the ``width`` x ``height`` image of ``K`` or
    needs more than MAX_FIELD_DEG off axis; returns quietly otherwise.

    The radial profile (module docstring) is walked outward in 0.01 deg steps up to MAX_FIELD_DEG;
    the first step where it stops increasing is the fold. Every image border pixel must lie
    strictly inside the radius reached before it (0.5 % margin for the tangential terms), and
    undistorting and distorting the border again must come back within 0.01 px.
    """
    K = np.asarray(K, dtype=np.float64)
    theta = np.radians(np.arange(0.0, MAX_FIELD_DEG + _FOLD_STEP_DEG / 2, _FOLD_STEP_DEG))
    rho = lens.radial_profile(theta)
    rising = np.diff(rho) > 0
    fold = int(np.argmin(rising)) if not rising.all() else None
    limit_rho = rho[fold] if fold is not None else rho[-1]
    border = image_border_pixels(width, height)
    distorted = (border - K[[0, 1], [2, 2]]) / K[[0, 1], [0, 1]]
    reach = float(np.max(np.linalg.norm(distorted, axis=1)))
    focal = float(np.sqrt(K[0, 0] * K[1, 1]))
    if reach >= 0.995 * limit_rho:
        if fold is not None:
            raise ValueError(f"distortion {lens.model} {list(lens.coeffs)} folds the {width}x{height} image: its "
                             f"radial map turns back {math.degrees(theta[fold]):.1f} deg off axis, "
                             f"{limit_rho * focal:.0f} px from the principal point, and the image reaches "
                             f"{reach * focal:.0f} px")
        raise ValueError(f"distortion {lens.model} {list(lens.coeffs)}: the {width}x{height} image's corners look "
                         f"more than {MAX_FIELD_DEG:g} deg off axis, wider than the pinhole renderer covers")
    back = lens.project(lens.undistort(border, K), K)
    error = float(np.max(np.abs(back - border)))
    if not error <= 0.01:
        raise ValueError(f"distortion {lens.model} {list(lens.coeffs)} on the {width}x{height} image: OpenCV's "
                         f"undistortion does not converge at its border ({error:.3g} px off); too strong a lens "
                         f"for this field of view")


def pixel_rays(lens: LensDistortion, K: np.ndarray, width: int, height: int) -> np.ndarray:
    """(H, W, 2) float64 normalised pinhole coordinates (x, y) of the ray through each pixel centre."""
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    return lens.undistort(np.stack([u, v], axis=-1).reshape(-1, 2), K).reshape(height, width, 2)


def undistortion_maps(lens: LensDistortion, K: np.ndarray, width: int, height: int,
                      new_K: np.ndarray | None = None, R: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(map_x, map_y) float32 (H, W) for ``cv2.remap``: the pinhole image of ``new_K`` (default
    ``K``), turned by the rectifying rotation ``R`` (x_rect = R x_cam; default none), from the
    distorted one of ``K``; each output pixel's source pixel in the distorted image."""
    K = np.asarray(K, dtype=np.float64)
    new_K = K if new_K is None else np.asarray(new_K, dtype=np.float64)
    R = np.eye(3) if R is None else np.asarray(R, dtype=np.float64)
    size = (int(width), int(height))
    if lens.is_fisheye:
        return cv2.fisheye.initUndistortRectifyMap(K, lens.cv_coeffs, R, new_K, size, cv2.CV_32FC1)
    return cv2.initUndistortRectifyMap(K, lens.cv_coeffs, R, new_K, size, cv2.CV_32FC1)


def covering_zoom(lens: LensDistortion, K: np.ndarray, width: int, height: int, tol: float = 1e-5) -> float:
    """The smallest focal scale s >= 1 such that the pinhole camera of K with fx, fy times s (same
    principal point, same size) sees only rays the distorted image of K holds: 1 for a barrel lens
    (the distorted image covers more than the pinhole one), a little above 1 where the corners are
    pulled in (pincushion). Found by bisection on the image border (rays shrink monotonically with s)."""
    K = np.asarray(K, dtype=np.float64)
    border = image_border_pixels(width, height)
    centred = (border - K[[0, 1], [2, 2]]) / K[[0, 1], [0, 1]]

    def covered(scale: float) -> bool:
        uv = lens.project(centred / scale, K)
        return bool(np.all((uv[:, 0] >= -0.5) & (uv[:, 0] <= width - 0.5) & (uv[:, 1] >= -0.5)
                           & (uv[:, 1] <= height - 0.5)))

    if covered(1.0):
        return 1.0
    lo, hi = 1.0, 2.0
    if not covered(hi):
        raise ValueError(f"distortion {lens.model} {list(lens.coeffs)}: no pinhole camera zoomed up to 2x "
                         f"inside the {width}x{height} image")
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if covered(mid) else (mid, hi)
    return hi


class Undistorter:
    """Resamples images of a distorted camera onto its pinhole camera (by default the same K, same
    size; ``new_K`` and a rectifying rotation ``R`` for a stereo pair): what the readers do for the
    stages that need a pinhole. Colour is bilinear; depth, instance ids and NOCS coords take the
    nearest pixel (no mixing across edges). Output pixels whose ray the distorted image did not see
    (the rim of a pincushion lens) get ``border_value``. Maps are built on first use, so a reader
    that opens a folder with a mistyped resolution fails on its first image, not on huge maps."""

    def __init__(self, lens: LensDistortion, K: np.ndarray, width: int, height: int,
                 new_K: np.ndarray | None = None, R: np.ndarray | None = None):
        self.lens, self.K, self.width, self.height = lens, np.asarray(K, dtype=np.float64), int(width), int(height)
        self.new_K, self.R = new_K, R
        self._maps: tuple[np.ndarray, np.ndarray] | None = None

    def _remap(self, image: np.ndarray, interpolation: int, border_value: float) -> np.ndarray:
        if self._maps is None:
            self._maps = undistortion_maps(self.lens, self.K, self.width, self.height, self.new_K, self.R)
        return cv2.remap(image, self._maps[0], self._maps[1], interpolation, borderMode=cv2.BORDER_CONSTANT,
                         borderValue=border_value)

    def color(self, image: np.ndarray) -> np.ndarray:
        """(H, W, 3) uint8 distorted colour -> pinhole colour (bilinear, black outside the image)."""
        return self._remap(image, cv2.INTER_LINEAR, 0)

    def nearest(self, image: np.ndarray, border_value: float = 0) -> np.ndarray:
        """Distorted depth, ids or coords (any dtype) -> pinhole (nearest pixel)."""
        return self._remap(image, cv2.INTER_NEAREST, border_value)
