"""Band-limited colour texture for the stereo tests, exact at real-valued coordinates."""

import numpy as np


def sinusoid_texture(x: np.ndarray, y: np.ndarray, rng: np.random.Generator,
                     wavelengths: tuple[float, float]) -> np.ndarray:
    """(..., 3) uint8: per channel, grey 128 plus six sinusoids of amplitude 18 with wavelengths
    drawn in ``wavelengths`` (the units of x and y), random directions and phases. It can be
    sampled exactly anywhere, which is how a shifted or warped view is made."""
    out = np.full(x.shape + (3,), 128.0)
    for c in range(3):
        for _ in range(6):
            k = 2 * np.pi / rng.uniform(*wavelengths)
            angle, phase = rng.uniform(0, np.pi), rng.uniform(0, 2 * np.pi)
            out[..., c] += 18.0 * np.sin(k * (np.cos(angle) * x + np.sin(angle) * y) + phase)
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)
