"""Continuous-time camera trajectories around the table, with exact time derivatives.

A trajectory is a closed-form function of time t (s) on [0, duration_s]: the camera position
p_world_cam(t) (m) and orientation R_world_cam(t) of an OpenCV camera (x right, y down, z forward)
in the scene's world frame (z up, table top at z = 0). Velocity, acceleration, body angular
velocity and body angular acceleration come from nested forward-mode automatic differentiation
(``torch.func.jvp``, float64), so they are exact to rounding, which an IMU model sampling them at
a few hundred hertz needs (its integrated output must reproduce the pose).

Kinds (``TrajectoryConfig.kind``):

- ``orbit``: a circle of radius ``radius_m`` about ``center_xy_m`` at height ``height_m``, covering
  ``sweep_deg`` from azimuth ``start_deg``, always looking exactly at ``target_m``.
- ``handheld``: the orbit arc with a gently varying radius and height, plus band-limited hand jitter
  (sums of sinusoids with seeded frequencies and phases) in position and rotation, and a slow drift
  of the point looked at.
- ``approach``: from ``approach_from_m`` to ``approach_to_m`` from ``target_m`` along a ray at
  azimuth ``start_deg`` and elevation ``elevation_deg``, with a slight lateral sway.

With ``ease`` the speed ramps up over the first ``ease_s`` and down over the last ``ease_s`` seconds
(a septic smoothstep velocity profile), and every jitter, drift and sway term is faded in and out
the same way: position and orientation are C3 and the camera is at rest (zero velocity, acceleration,
angular velocity and angular acceleration) at t = 0 and t = duration_s, and outside [0, duration_s].
Without ``ease`` the motion is smooth (C-infinity) inside the interval and moves at t = 0.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, fields
from typing import Callable

import numpy as np
import torch
from torch.func import jvp

from mvrope.errors import ConfigError

log = logging.getLogger(__name__)

KINDS: tuple[str, ...] = ("orbit", "handheld", "approach")

_DTYPE = torch.float64

_HANDHELD_WOBBLE_FRACTION = 0.05
"""Handheld base path: radius and height vary by up to this fraction of radius_m / height_m."""
_HANDHELD_JITTER_TERMS = 3
"""Sinusoids per axis in the hand jitter (position and rotation)."""
_HANDHELD_DRIFT_TERMS = 2
"""Sinusoids per axis in the look-at drift."""
_HANDHELD_DRIFT_HZ = (0.05, 0.25)
"""Look-at drift frequency band (Hz): slower than the hand jitter."""
_MIN_HORIZONTAL_CLEARANCE_M = 0.05
"""The camera stays this far (m) horizontally from the point it looks at, so that look-at with
world z up is well conditioned (it is undefined when looking straight down)."""
_MAX_JITTER_ROT_DEG = 30.0
"""Jitter rotations are small by intent; larger values are a configuration mistake."""

PoseFunction = Callable[[torch.Tensor], tuple[torch.Tensor, torch.Tensor]]
"""t (N,) s -> (p_world_cam (N, 3) m, R_world_cam (N, 3, 3)), smooth in t, float64."""


# ----------------------------------------------------------------------------- configuration


def _check_number(key: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ConfigError(f"trajectory.{key}: expected a number, got {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise ConfigError(f"trajectory.{key}: must be finite, got {value}")
    return value


def _check_vector(key: str, value, length: int) -> tuple[float, ...]:
    if isinstance(value, (str, bytes)) or not hasattr(value, "__len__") or len(value) != length:
        raise ConfigError(f"trajectory.{key}: expected {length} numbers, got {value!r}")
    return tuple(_check_number(key, v) for v in value)


@dataclass(frozen=True)
class TrajectoryConfig:
    """Camera trajectory parameters. Every key has a default; values are validated on construction.

    kind : "orbit" | "handheld" | "approach"
    duration_s : length of the trajectory (s), > 0; callers usually derive it from frames / fps
    ease : ramp the speed up and down at the ends (camera at rest at t = 0 and t = duration_s)
    ease_s : length of each speed ramp (s), > 0; capped at duration_s / 2
    center_xy_m : (x, y) world point (m) on the table that orbit / handheld circle around
    radius_m : orbit / handheld radius about center_xy_m (m), > 0
    height_m : orbit / handheld camera height above the table top z = 0 (m), > 0
    target_m : (x, y, z) world point (m) the camera looks at
    start_deg : start azimuth (deg) of the camera about center_xy_m (orbit, handheld) or about
        target_m (approach), counterclockwise from world +x seen from above
    sweep_deg : azimuth covered (deg) by orbit / handheld; negative goes clockwise
    jitter_pos_m : handheld position jitter bound (m), >= 0: |jitter(t)| <= jitter_pos_m
    jitter_rot_deg : handheld rotation jitter bound (deg), in [0, 30]: jitter angle <= it
    jitter_hz : (low, high) frequency band (Hz) of the hand jitter sinusoids
    drift_m : handheld look-at drift bound (m), >= 0: the point looked at stays this close to target_m
    approach_from_m, approach_to_m : approach start and end distance from target_m (m), from > to > 0
    elevation_deg : approach ray elevation above the horizontal plane through target_m, in (0, 90)
    sway_m : approach lateral (horizontal) sway amplitude (m), >= 0
    sway_hz : approach sway frequency (Hz), > 0
    """

    kind: str = "orbit"
    duration_s: float = 4.0
    ease: bool = True
    ease_s: float = 1.0
    center_xy_m: tuple[float, float] = (0.0, 0.0)
    radius_m: float = 0.6
    height_m: float = 0.45
    target_m: tuple[float, float, float] = (0.0, 0.0, 0.05)
    start_deg: float = 0.0
    sweep_deg: float = 120.0
    jitter_pos_m: float = 0.01
    jitter_rot_deg: float = 1.5
    jitter_hz: tuple[float, float] = (0.3, 2.0)
    drift_m: float = 0.02
    approach_from_m: float = 1.2
    approach_to_m: float = 0.45
    elevation_deg: float = 35.0
    sway_m: float = 0.02
    sway_hz: float = 0.4

    def __post_init__(self):
        if not isinstance(self.kind, str) or self.kind not in KINDS:
            raise ConfigError(f"trajectory.kind: expected one of {', '.join(KINDS)}, got {self.kind!r}")
        if not isinstance(self.ease, (bool, np.bool_)):
            raise ConfigError(f"trajectory.ease: expected true or false, got {self.ease!r}")
        object.__setattr__(self, "ease", bool(self.ease))
        for f in fields(self):
            if f.name in ("kind", "ease"):
                continue
            value = getattr(self, f.name)
            if f.name in ("center_xy_m", "jitter_hz"):
                value = _check_vector(f.name, value, 2)
            elif f.name == "target_m":
                value = _check_vector(f.name, value, 3)
            else:
                value = _check_number(f.name, value)
            object.__setattr__(self, f.name, value)
        self._check_ranges()

    def _check_ranges(self):
        def need(ok: bool, key: str, problem: str):
            if not ok:
                raise ConfigError(f"trajectory.{key}: {problem}, got {getattr(self, key)}")

        need(self.duration_s > 0, "duration_s", "must be > 0")
        need(self.ease_s > 0, "ease_s", "must be > 0")
        need(self.radius_m > 0, "radius_m", "must be > 0")
        need(self.height_m > 0, "height_m", "must be > 0 (above the table top)")
        need(self.jitter_pos_m >= 0, "jitter_pos_m", "must be >= 0")
        need(0 <= self.jitter_rot_deg <= _MAX_JITTER_ROT_DEG, "jitter_rot_deg",
             f"must be in [0, {_MAX_JITTER_ROT_DEG:g}]")
        lo, hi = self.jitter_hz
        need(0 < lo <= hi, "jitter_hz", "must be (low, high) with 0 < low <= high")
        need(self.drift_m >= 0, "drift_m", "must be >= 0")
        need(self.approach_to_m > 0, "approach_to_m", "must be > 0")
        need(self.approach_from_m > self.approach_to_m, "approach_from_m", "must be > approach_to_m")
        need(0 < self.elevation_deg < 90, "elevation_deg", "must be in (0, 90)")
        need(self.sway_m >= 0, "sway_m", "must be >= 0")
        need(self.sway_hz > 0, "sway_hz", "must be > 0")
        if self.kind in ("orbit", "handheld"):
            offset_m = math.dist(self.target_m[:2], self.center_xy_m)
            min_radius_m = self.radius_m
            if self.kind == "handheld":
                min_radius_m = self.radius_m * (1 - _HANDHELD_WOBBLE_FRACTION) - self.jitter_pos_m - self.drift_m
                need(self.height_m * (1 - _HANDHELD_WOBBLE_FRACTION) > self.jitter_pos_m, "height_m",
                     "leaves the jittered camera no room above the table")
            need(min_radius_m - offset_m >= _MIN_HORIZONTAL_CLEARANCE_M, "radius_m",
                 f"must keep the camera >= {_MIN_HORIZONTAL_CLEARANCE_M} m horizontally from target_m "
                 f"(offset {offset_m:.3f} m from center_xy_m, plus jitter and drift)")

    @classmethod
    def from_dict(cls, d: dict) -> "TrajectoryConfig":
        """Build from a mapping (e.g. a TOML table); an unknown key raises ConfigError."""
        known = {f.name for f in fields(cls)}
        for key in d:
            if key not in known:
                raise ConfigError(f"trajectory.{key}: unknown key (known: {', '.join(sorted(known))})")
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})


# ----------------------------------------------------------------------------- smooth building blocks


def _smoothstep7(x: torch.Tensor) -> torch.Tensor:
    """Septic smoothstep 35x^4 - 84x^5 + 70x^6 - 20x^7 of x clamped to [0, 1].

    Its first three derivatives vanish at 0 and 1 (S'(x) = 140 x^3 (1 - x)^3), so a window or a
    speed profile built from it is C3: jerk stays continuous and an IMU's specific force is C1.
    """
    x = x.clamp(0.0, 1.0)
    return x**4 * (35.0 + x * (-84.0 + x * (70.0 - 20.0 * x)))


def _smoothstep7_integral(x: torch.Tensor) -> torch.Tensor:
    """Integral from 0 to x of ``_smoothstep7`` (0 for x < 0, x - 1/2 for x > 1)."""
    xc = x.clamp(0.0, 1.0)
    # torch.where, not a second clamp: clamp passes a unit derivative at its bound, which would
    # count the slope twice at x = 1.
    return torch.where(x < 1.0, xc**5 * (7.0 + xc * (-14.0 + xc * (10.0 - 2.5 * xc))), x - 0.5)


@dataclass(frozen=True)
class _Timing:
    """Progress s(t) along the path, from 0 to 1, and the fade window w(t) of jitter terms.

    With easing, ds/dt = w(t) / (T - r): w ramps 0 -> 1 over [0, r] and 1 -> 0 over [T - r, T]
    with a septic smoothstep (r = ramp, T = duration), so w is C3, s is C4, and s is constant
    outside [0, T].
    """

    duration_s: float
    ramp_s: float | None  # None: no easing, s = t / T and w = 1

    def window(self, t: torch.Tensor) -> torch.Tensor:
        if self.ramp_s is None:
            return torch.ones_like(t)
        r, T = self.ramp_s, self.duration_s
        return _smoothstep7(t / r) * _smoothstep7((T - t) / r)

    def progress(self, t: torch.Tensor) -> torch.Tensor:
        T = self.duration_s
        if self.ramp_s is None:
            return t / T
        r = self.ramp_s
        # d/dt r F((t - T + r) / r) = S((t - T + r) / r) = 1 - S((T - t) / r) by symmetry of S.
        return r * (_smoothstep7_integral(t / r) - _smoothstep7_integral((t - T + r) / r)) / (T - r)


@dataclass(frozen=True)
class _SumOfSines:
    """Per-axis band-limited signal: x_i(t) = sum_k a_ik sin(2 pi f_ik t + phi_ik), i = 0, 1, 2.

    |x_i(t)| <= sum_k a_ik = peak / sqrt(3), so the vector norm |x(t)| <= peak.
    """

    amp: torch.Tensor  # (3, K)
    freq_hz: torch.Tensor  # (3, K)
    phase: torch.Tensor  # (3, K)

    @classmethod
    def draw(cls, rng: np.random.Generator, n_terms: int, band_hz: tuple[float, float],
             peak: float) -> "_SumOfSines":
        """Frequencies uniform in band_hz, phases uniform, amplitudes random and scaled to ``peak``.

        Draws the same numbers whatever ``peak`` is, so a zero-amplitude config shares the
        rest of a trajectory's randomness with its jittered twin.
        """
        freq = rng.uniform(band_hz[0], band_hz[1], size=(3, n_terms))
        phase = rng.uniform(0.0, 2.0 * np.pi, size=(3, n_terms))
        weight = rng.uniform(0.5, 1.0, size=(3, n_terms))
        amp = peak / np.sqrt(3.0) * weight / weight.sum(axis=1, keepdims=True)
        return cls(*(torch.as_tensor(a, dtype=_DTYPE) for a in (amp, freq, phase)))

    def __call__(self, t: torch.Tensor) -> torch.Tensor:
        arg = 2.0 * torch.pi * self.freq_hz * t[:, None, None] + self.phase  # (N, 3, K)
        return (self.amp * torch.sin(arg)).sum(dim=-1)


def _vec(values) -> torch.Tensor:
    return torch.as_tensor(np.asarray(values, dtype=np.float64), dtype=_DTYPE)


def _skew(v: torch.Tensor) -> torch.Tensor:
    """(N, 3) -> (N, 3, 3) with skew(v) @ u = v x u."""
    x, y, z = v.unbind(-1)
    o = torch.zeros_like(x)
    return torch.stack([torch.stack([o, -z, y], -1),
                        torch.stack([z, o, -x], -1),
                        torch.stack([-y, x, o], -1)], -2)


def _vee_antisymmetric(A: torch.Tensor) -> torch.Tensor:
    """(N, 3, 3) -> (N, 3): the vector of the antisymmetric part of A (inverse of ``_skew``)."""
    return 0.5 * torch.stack([A[:, 2, 1] - A[:, 1, 2], A[:, 0, 2] - A[:, 2, 0], A[:, 1, 0] - A[:, 0, 1]], -1)


_SO3_EXP_TERMS = 10
"""Taylor terms of sin(x)/x and (1 - cos x)/x^2 in ``_so3_exp``: the first one left out is below
x^20 / 21! < 1e-25 for x <= 30 deg (_MAX_JITTER_ROT_DEG), far under float64 rounding."""


def _so3_exp(theta: torch.Tensor) -> torch.Tensor:
    """Rotation matrices (N, 3, 3) = Exp(theta) for rotation vectors (N, 3) of norm <= 30 deg.

    Rodrigues' formula I + a K + b K^2 with K = skew(theta), a = sin x / x, b = (1 - cos x) / x^2,
    x = |theta|, with a and b as power series in x^2: smooth at theta = 0 (where the jitter fades
    out), so forward-mode derivatives have no 0/0, and each row depends on its own theta only
    (torch.linalg.matrix_exp picks its approximation from the whole batch).
    """
    x2 = (theta * theta).sum(-1)[:, None, None]
    a = torch.zeros_like(x2)
    b = torch.zeros_like(x2)
    for k in reversed(range(_SO3_EXP_TERMS)):  # Horner in -x^2: a = sum (-x2)^k / (2k+1)!
        a = 1.0 / math.factorial(2 * k + 1) - x2 * a
        b = 1.0 / math.factorial(2 * k + 2) - x2 * b
    K = _skew(theta)
    return torch.eye(3, dtype=_DTYPE) + a * K + b * (K @ K)


def _look_at(eye: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """R_world_cam (N, 3, 3) of OpenCV cameras at eye (N, 3) looking at target (N, 3), world z up.

    Same construction as ``mvrope.geometry.transforms.look_at``: z forward, x = z cross up, y = z cross x.
    """
    z = target - eye
    z = z / torch.linalg.norm(z, dim=-1, keepdim=True)
    up = torch.tensor([0.0, 0.0, 1.0], dtype=_DTYPE).expand_as(z)
    x = torch.linalg.cross(z, up, dim=-1)
    x = x / torch.linalg.norm(x, dim=-1, keepdim=True)
    y = torch.linalg.cross(z, x, dim=-1)
    return torch.stack([x, y, z], dim=-1)


def _circle_point(center_xy: torch.Tensor, radius: torch.Tensor, azimuth: torch.Tensor,
                  height: torch.Tensor) -> torch.Tensor:
    """(N, 3) world points at ``radius`` and ``azimuth`` (rad) about center_xy, at z = height."""
    return torch.stack([center_xy[0] + radius * torch.cos(azimuth),
                        center_xy[1] + radius * torch.sin(azimuth),
                        height.expand_as(azimuth)], -1)


# ----------------------------------------------------------------------------- the three kinds


def _orbit(cfg: TrajectoryConfig, timing: _Timing, rng: np.random.Generator) -> PoseFunction:
    center, target = _vec(cfg.center_xy_m), _vec(cfg.target_m)
    start, sweep = math.radians(cfg.start_deg), math.radians(cfg.sweep_deg)
    radius, height = _vec(cfg.radius_m), _vec(cfg.height_m)

    def pose(t):
        eye = _circle_point(center, radius, start + sweep * timing.progress(t), height)
        return eye, _look_at(eye, target.expand_as(eye))

    return pose


def _handheld(cfg: TrajectoryConfig, timing: _Timing, rng: np.random.Generator) -> PoseFunction:
    center, target = _vec(cfg.center_xy_m), _vec(cfg.target_m)
    start, sweep = math.radians(cfg.start_deg), math.radians(cfg.sweep_deg)
    wobble_phase = rng.uniform(0.0, 2.0 * np.pi, size=2)
    jitter_pos = _SumOfSines.draw(rng, _HANDHELD_JITTER_TERMS, cfg.jitter_hz, cfg.jitter_pos_m)
    jitter_rot = _SumOfSines.draw(rng, _HANDHELD_JITTER_TERMS, cfg.jitter_hz, math.radians(cfg.jitter_rot_deg))
    drift = _SumOfSines.draw(rng, _HANDHELD_DRIFT_TERMS, _HANDHELD_DRIFT_HZ, cfg.drift_m)
    a = _HANDHELD_WOBBLE_FRACTION

    def pose(t):
        s = timing.progress(t)
        w = timing.window(t)[:, None]
        radius = cfg.radius_m * (1.0 + a * torch.sin(2.0 * torch.pi * s + wobble_phase[0]))
        height = cfg.height_m * (1.0 + a * torch.sin(2.0 * torch.pi * s + wobble_phase[1]))
        eye = _circle_point(center, radius, start + sweep * s, height) + w * jitter_pos(t)
        R_world_aim = _look_at(eye, target + w * drift(t))
        # Hand rotation jitter in the camera frame: R_world_cam = R_world_aim Exp(theta(t)).
        return eye, R_world_aim @ _so3_exp(w * jitter_rot(t))

    return pose


def _approach(cfg: TrajectoryConfig, timing: _Timing, rng: np.random.Generator) -> PoseFunction:
    target = _vec(cfg.target_m)
    az, el = math.radians(cfg.start_deg), math.radians(cfg.elevation_deg)
    ray = _vec([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
    lateral = _vec([-math.sin(az), math.cos(az), 0.0])
    sway_phase = float(rng.uniform(0.0, 2.0 * np.pi))
    d_from, d_to = cfg.approach_from_m, cfg.approach_to_m

    def pose(t):
        distance = d_from + (d_to - d_from) * timing.progress(t)
        sway = cfg.sway_m * timing.window(t) * torch.sin(2.0 * torch.pi * cfg.sway_hz * t + sway_phase)
        eye = target + distance[:, None] * ray + sway[:, None] * lateral
        return eye, _look_at(eye, target.expand_as(eye))

    return pose


_BUILDERS = {"orbit": _orbit, "handheld": _handheld, "approach": _approach}


# ----------------------------------------------------------------------------- trajectory


@dataclass(frozen=True)
class TrajectorySample:
    """A trajectory and its exact derivatives at N times.

    t_s : (N,) s
    T_world_cam : (N, 4, 4) float64, camera-to-world, OpenCV camera
    velocity_world : (N, 3) m/s, d p_world_cam / dt in the world frame
    acceleration_world : (N, 3) m/s^2, world frame (gravity not included)
    angular_velocity_body : (N, 3) rad/s, omega_b in the camera frame, dR/dt = R [omega_b]x
    angular_acceleration_body : (N, 3) rad/s^2, d omega_b / dt
    """

    t_s: np.ndarray
    T_world_cam: np.ndarray
    velocity_world: np.ndarray
    acceleration_world: np.ndarray
    angular_velocity_body: np.ndarray
    angular_acceleration_body: np.ndarray


class Trajectory:
    """A continuous-time camera trajectory; build it with :func:`make_trajectory`.

    Every method takes t (s) as a scalar or an (N,) array and returns per-time values with the
    leading N axis dropped for a scalar. Times outside [0, duration_s] are allowed: an eased
    trajectory is at rest there, an uneased one continues its closed form.
    """

    def __init__(self, config: TrajectoryConfig, pose_fn: PoseFunction):
        self.config = config
        self._pose_fn = pose_fn

    @property
    def duration_s(self) -> float:
        return self.config.duration_s

    @staticmethod
    def _times(t) -> tuple[torch.Tensor, bool]:
        t_np = np.asarray(t, dtype=np.float64)
        if t_np.ndim > 1:
            raise ValueError(f"times must be a scalar or a 1-D array, got shape {t_np.shape}")
        if not np.all(np.isfinite(t_np)):
            raise ValueError("times must be finite")
        return torch.as_tensor(np.atleast_1d(t_np).copy(), dtype=_DTYPE), t_np.ndim == 0

    def _derivatives(self, t: torch.Tensor, order: int):
        """(p, R) and their first ``order`` (0, 1 or 2) time derivatives, by nested forward-mode AD."""
        if order == 0:
            return (self._pose_fn(t),)

        def first(tt):
            return jvp(self._pose_fn, (tt,), (torch.ones_like(tt),))

        if order == 1:
            return first(t)
        (pose, d1), (_, d2) = jvp(first, (t,), (torch.ones_like(t),))
        return pose, d1, d2

    def _out(self, x: torch.Tensor, scalar: bool) -> np.ndarray:
        x = x.numpy()
        return x[0] if scalar else x

    def T_world_cam(self, t) -> np.ndarray:
        """Camera-to-world pose(s): (4, 4) for scalar t, (N, 4, 4) for t (N,)."""
        tt, scalar = self._times(t)
        ((p, R),) = self._derivatives(tt, 0)
        T = torch.eye(4, dtype=_DTYPE).repeat(len(tt), 1, 1)
        T[:, :3, :3] = R
        T[:, :3, 3] = p
        return self._out(T, scalar)

    def position(self, t) -> np.ndarray:
        """Camera centre in the world frame (m): (N, 3) (or (3,))."""
        tt, scalar = self._times(t)
        ((p, _),) = self._derivatives(tt, 0)
        return self._out(p, scalar)

    def velocity(self, t) -> np.ndarray:
        """d p_world_cam / dt (m/s), world frame: (N, 3)."""
        tt, scalar = self._times(t)
        _, (v, _) = self._derivatives(tt, 1)
        return self._out(v, scalar)

    def acceleration(self, t) -> np.ndarray:
        """d^2 p_world_cam / dt^2 (m/s^2), world frame, gravity not included: (N, 3)."""
        tt, scalar = self._times(t)
        _, _, (a, _) = self._derivatives(tt, 2)
        return self._out(a, scalar)

    def angular_velocity_body(self, t) -> np.ndarray:
        """omega_b (rad/s) in the camera frame, dR/dt = R [omega_b]x: (N, 3)."""
        tt, scalar = self._times(t)
        (_, R), (_, R_dot) = self._derivatives(tt, 1)
        return self._out(_vee_antisymmetric(R.transpose(-1, -2) @ R_dot), scalar)

    def angular_acceleration_body(self, t) -> np.ndarray:
        """d omega_b / dt (rad/s^2), camera frame: vee(R^T R'') since R'^T R' is symmetric: (N, 3)."""
        tt, scalar = self._times(t)
        (_, R), _, (_, R_ddot) = self._derivatives(tt, 2)
        return self._out(_vee_antisymmetric(R.transpose(-1, -2) @ R_ddot), scalar)

    def sample(self, t) -> TrajectorySample:
        """Pose and all derivatives at t (N,) in one evaluation (what an IMU model needs)."""
        tt, _ = self._times(np.atleast_1d(np.asarray(t, dtype=np.float64)))
        (p, R), (v, R_dot), (a, R_ddot) = self._derivatives(tt, 2)
        T = torch.eye(4, dtype=_DTYPE).repeat(len(tt), 1, 1)
        T[:, :3, :3] = R
        T[:, :3, 3] = p
        Rt = R.transpose(-1, -2)
        return TrajectorySample(
            t_s=tt.numpy(),
            T_world_cam=T.numpy(),
            velocity_world=v.numpy(),
            acceleration_world=a.numpy(),
            angular_velocity_body=_vee_antisymmetric(Rt @ R_dot).numpy(),
            angular_acceleration_body=_vee_antisymmetric(Rt @ R_ddot).numpy(),
        )


def make_trajectory(config: TrajectoryConfig, rng: np.random.Generator) -> Trajectory:
    """Build the trajectory ``config`` describes; all its randomness is drawn from ``rng`` here."""
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    ramp_s = min(config.ease_s, config.duration_s / 2) if config.ease else None
    timing = _Timing(config.duration_s, ramp_s)
    log.debug("trajectory %s: %.3f s, ramp %s s", config.kind, config.duration_s, ramp_s)
    return Trajectory(config, _BUILDERS[config.kind](config, timing, rng))


def frame_times(n_frames: int, fps: float) -> np.ndarray:
    """(n_frames,) frame timestamps (s): 0, 1/fps, ..., (n_frames - 1)/fps."""
    if int(n_frames) != n_frames or n_frames < 1:
        raise ConfigError(f"frames: must be a positive integer, got {n_frames}")
    if not (fps > 0 and math.isfinite(fps)):
        raise ConfigError(f"fps: must be > 0, got {fps}")
    return np.arange(int(n_frames), dtype=np.float64) / fps


def duration_for_frames(n_frames: int, fps: float) -> float:
    """Trajectory duration (s) whose ends are the first and last of n_frames at fps (n_frames >= 2)."""
    if int(n_frames) != n_frames or n_frames < 2:
        raise ConfigError(f"frames: a moving camera needs at least 2 frames, got {n_frames}")
    return float(frame_times(n_frames, fps)[-1])


class SampledOnce:
    """A trajectory whose samples at the last times asked for are kept: the IMU simulator only
    calls ``sample`` (the exact kinematics, the same in every draw), so Monte Carlo draws over one
    trajectory differ only in the simulator's noise and bias, without recomputing them."""

    def __init__(self, trajectory):
        self.trajectory = trajectory
        self._cache = None

    def sample(self, t):
        if self._cache is None or not np.array_equal(self._cache.t_s, t):
            self._cache = self.trajectory.sample(t)
        return self._cache
