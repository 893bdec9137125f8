"""Procedural surface textures for objects (domain randomisation): RGB uint8 images drawn from a seed.

They multiply an object's base colour in the shader (see ``sim/render/shaders/lit_fast.frag``),
so most are light, so that the material's albedo still shows. Kinds: smooth noise, stripes,
printed labels (a band with blocks of "print", for bottles and cans), wood, plastic (speckle),
and the table textures (marble, checker, fabric). Tileable where they repeat (everything but
labels, which wrap once around a body: their u direction tiles, v does not need to).
"""

from __future__ import annotations

import colorsys

import numpy as np

from scenes.textures import _colourise, _tileable_noise, checker, fabric, marble, wood

OBJECT_TEXTURE_SIZE_PX = 128


def _random_rgb(rng: np.random.Generator, sat=(0.0, 1.0), val=(0.2, 1.0)) -> np.ndarray:
    return np.asarray(colorsys.hsv_to_rgb(rng.uniform(0, 1), rng.uniform(*sat), rng.uniform(*val)))


def noise(rng: np.random.Generator, size: int = OBJECT_TEXTURE_SIZE_PX) -> np.ndarray:
    """Smooth blotches between two colours."""
    n = _tileable_noise(rng, size, rng.uniform(2.0, 12.0))
    return _colourise(n, _random_rgb(rng, val=(0.3, 0.8)), _random_rgb(rng, val=(0.7, 1.0)))


def stripes(rng: np.random.Generator, size: int = OBJECT_TEXTURE_SIZE_PX) -> np.ndarray:
    """Straight stripes along u or v (or both: plaid), a whole number of periods per tile."""
    t = np.arange(size) / size
    k = int(rng.integers(2, 12))
    duty = rng.uniform(0.2, 0.8)
    along_u = ((t * k) % 1.0 < duty).astype(np.float64)[None, :].repeat(size, axis=0)
    pattern = along_u if rng.uniform() < 0.5 else along_u.T.copy()
    if rng.uniform() < 0.25:
        pattern = 0.5 * (pattern + ((t * int(rng.integers(2, 12))) % 1.0 < duty)[:, None])
    return _colourise(pattern, _random_rgb(rng, val=(0.2, 0.9)), _random_rgb(rng, val=(0.6, 1.0)))


def label(rng: np.random.Generator, size: int = OBJECT_TEXTURE_SIZE_PX) -> np.ndarray:
    """A printed label band across v (the body's height): a coloured band with rectangles of
    "print" and thin rules; white outside the band, so the material shows there."""
    img = np.ones((size, size, 3))
    v0 = int(size * rng.uniform(0.15, 0.45))
    v1 = int(size * rng.uniform(0.55, 0.85))
    img[v0:v1] = _random_rgb(rng, val=(0.3, 1.0))
    for _ in range(int(rng.integers(3, 12))):  # blocks of text and logos
        h = int(rng.integers(2, max(3, (v1 - v0) // 3)))
        w = int(rng.integers(4, size // 2))
        r, c = int(rng.integers(v0, max(v0 + 1, v1 - h))), int(rng.integers(0, size - w))
        img[r:r + h, c:c + w] = _random_rgb(rng)
    for r in (v0, v1 - 1):
        img[max(r - 1, 0):r + 1] = _random_rgb(rng, val=(0.0, 0.6))
    img = img[::-1]  # image row 0 is the top of the texture (v = 1)
    return np.clip(np.round(img * 255), 0, 255).astype(np.uint8)


def plastic(rng: np.random.Generator, size: int = OBJECT_TEXTURE_SIZE_PX) -> np.ndarray:
    """Nearly uniform light grey with a fine speckle (moulded plastic)."""
    n = 0.85 + 0.15 * _tileable_noise(rng, size, rng.uniform(0.5, 1.5))
    return np.clip(np.round(n[..., None].repeat(3, axis=2) * 255), 0, 255).astype(np.uint8)


OBJECT_TEXTURES = {"noise": noise, "stripes": stripes, "label": label, "plastic": plastic,
                   "wood": lambda rng: wood(rng, OBJECT_TEXTURE_SIZE_PX),
                   "marble": lambda rng: marble(rng, OBJECT_TEXTURE_SIZE_PX),
                   "checker": lambda rng: checker(rng, OBJECT_TEXTURE_SIZE_PX),
                   "fabric": lambda rng: fabric(rng, OBJECT_TEXTURE_SIZE_PX)}
LABELLED_CATEGORIES = frozenset({"bottle", "can"})


def sample_object_texture(category: str, rng: np.random.Generator) -> tuple[str, np.ndarray]:
    """(kind, (S, S, 3) uint8 image) for an object of ``category``: bottles and cans mostly get
    printed labels, everything else any kind but labels."""
    if category in LABELLED_CATEGORIES and rng.uniform() < 0.6:
        kind = "label"
    else:
        kinds = [k for k in OBJECT_TEXTURES if k != "label"]
        kind = kinds[int(rng.integers(len(kinds)))]
    return kind, OBJECT_TEXTURES[kind](rng)
