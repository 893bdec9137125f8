"""Auto-exposure and vignetting of the colour camera (issue 15).

Vignetting: a lens passes less light off its axis; the natural falloff is cos^4 of the angle
between the ray and the optical axis. The image's linear signal is multiplied by
``1 - strength (1 - cos^4 theta)`` (strength 0: none, 1: the full cos^4 law), with
``cos theta = 1 / sqrt(1 + x^2 + y^2)`` for the normalised pixel coordinates x, y.

Auto-exposure: the camera scales the linear signal by a gain g (exposure time x analogue gain,
relative to the rendered image) and meters the mean m of what it recorded; its next gain moves
toward the one that would have hit its target, ``g* = g x target / m``, as a first-order lag:
``g_{k+1} = g_k + (1 - exp(-dt / tau)) (g* - g_k)``. After a step in scene brightness the gain
therefore reaches 1 - 1/e of its new value after tau seconds. The first frame is exposed as a
settled camera would (g_0 = target / mean of the rendered signal).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sim.sensors.camera_model import linear_from_render


def vignetting_gain(K: np.ndarray, height: int, width: int, strength: float,
                    rays: np.ndarray | None = None) -> np.ndarray:
    """(H, W) float64 factor on the linear signal: 1 - strength (1 - cos^4 theta). ``rays``: (H, W, 2)
    normalised pinhole coordinates of each pixel's ray, for a distorted image (K is then not used)."""
    if rays is None:
        u = (np.arange(width, dtype=np.float64) - K[0, 2]) / K[0, 0]
        v = (np.arange(height, dtype=np.float64) - K[1, 2]) / K[1, 1]
        cos2 = 1.0 / (1.0 + u[None, :] ** 2 + v[:, None] ** 2)
    else:
        rays = np.asarray(rays, dtype=np.float64)
        cos2 = 1.0 / (1.0 + rays[..., 0] ** 2 + rays[..., 1] ** 2)
    return 1.0 - strength * (1.0 - cos2 ** 2)


def metered_mean(signal: np.ndarray) -> float:
    """The camera's meter: the mean recorded linear signal (clipped at full scale), all pixels and channels."""
    return float(np.mean(np.clip(signal, 0.0, 1.0)))


@dataclass(frozen=True)
class AutoExposure:
    """target : mean linear signal the camera aims for (0..1); time_constant_s : its lag (s, > 0)."""

    target: float
    time_constant_s: float

    def initial_gain(self, rendered_mean: float) -> float:
        """The settled gain of the first frame: target over the rendered image's mean (1 if black)."""
        return self.target / rendered_mean if rendered_mean > 0 else 1.0

    def next_gain(self, gain: float, metered: float, dt_s: float) -> float:
        """The next frame's gain after recording with ``gain`` and metering ``metered``."""
        if metered <= 0:
            return gain
        goal = gain * self.target / metered
        return gain + (1.0 - math.exp(-dt_s / self.time_constant_s)) * (goal - gain)


class CameraExposure:
    """A rig's colour-camera exposure across the frames of a sequence: its vignetting factor and its
    auto-exposure gain, one frame after the other."""

    def __init__(self, vignette: np.ndarray | None, auto: AutoExposure | None, frame_period_s: float):
        self.vignette, self.auto, self.frame_period_s = vignette, auto, frame_period_s
        self.gains: list[float] = []
        self._next: float | None = None

    @classmethod
    def for_rig(cls, rig, intrinsics, fps: float, rays: np.ndarray | None = None) -> "CameraExposure":
        """For a :class:`sim.sensors.SensorRig` and the true intrinsics (and the pixels' rays of a
        distorted image); nothing for the ideal camera."""
        params = rig.camera.params
        if params is None:
            return cls(None, None, 1.0 / fps)
        vignette = (vignetting_gain(intrinsics.K, intrinsics.height, intrinsics.width, params.vignetting, rays)
                    if params.vignetting > 0 else None)
        auto = AutoExposure(params.ae_target, params.ae_time_constant_s) if params.auto_exposure else None
        return cls(vignette, auto, 1.0 / fps)

    def gain_for(self, rendered_rgb: np.ndarray) -> float:
        """The gain this frame is exposed with (1 without auto-exposure); meters it for the next."""
        if self.auto is None:
            return 1.0
        signal = linear_from_render(rendered_rgb)
        if self.vignette is not None:
            signal = signal * self.vignette[..., None]
        gain = self.auto.initial_gain(metered_mean(signal)) if self._next is None else self._next
        self._next = self.auto.next_gain(gain, metered_mean(gain * signal), self.frame_period_s)
        self.gains.append(gain)
        return gain
