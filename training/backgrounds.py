"""Backgrounds of training images: the user's photographs (``--backgrounds DIR``, jpg/png), or
procedural textures. The renderer puts them where no surface was hit (``SceneRenderer.render``).

One image per scene, scaled to cover a canvas a little larger than the frame; every view shows a
random crop of it, flipped at random.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import cv2
import numpy as np

from mvrope.errors import InputFileError
from scenes.config import TABLE_TEXTURES
from scenes.textures import make_texture

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png")
CANVAS_MARGIN = 1.25
"""Canvas size over the frame size: room for the random crops of the views."""


def list_background_images(folder: str | Path) -> tuple[Path, ...]:
    """The readable jpg/png images of ``folder``, sorted by name; InputFileError when the folder is
    missing, holds none, or one of them does not decode (each is decoded once, at reduced size)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise InputFileError(folder, "backgrounds folder not found")
    paths = tuple(sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES))
    if not paths:
        raise InputFileError(folder, f"no background images ({', '.join(IMAGE_SUFFIXES)}) in the folder")
    for path in paths:
        if cv2.imread(str(path), cv2.IMREAD_REDUCED_COLOR_8) is None:
            raise InputFileError(path, "not a readable jpg/png image")
    return paths


def describe_backgrounds(paths: tuple[Path, ...] | None) -> dict:
    """What the manifest records of the backgrounds: their number and a digest of their names."""
    if not paths:
        return {"source": "procedural", "kinds": list(TABLE_TEXTURES)}
    digest = hashlib.sha1("\n".join(p.name for p in paths).encode()).hexdigest()
    return {"source": str(paths[0].parent), "images": len(paths), "names_sha1": digest}


def scene_canvas(paths: tuple[Path, ...] | None, width: int, height: int, rng: np.random.Generator) -> np.ndarray:
    """(CANVAS_MARGIN * height, CANVAS_MARGIN * width, 3) uint8 RGB canvas of one scene."""
    cw, ch = int(round(width * CANVAS_MARGIN)), int(round(height * CANVAS_MARGIN))
    if paths:
        path = paths[int(rng.integers(len(paths)))]
        bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if bgr is None:
            raise InputFileError(path, "not a readable jpg/png image")
        scale = max(cw / bgr.shape[1], ch / bgr.shape[0])
        size = (max(cw, int(np.ceil(bgr.shape[1] * scale))), max(ch, int(np.ceil(bgr.shape[0] * scale))))
        image = cv2.cvtColor(cv2.resize(bgr, size, interpolation=cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR),
                             cv2.COLOR_BGR2RGB)
        y0, x0 = int(rng.integers(image.shape[0] - ch + 1)), int(rng.integers(image.shape[1] - cw + 1))
        return np.ascontiguousarray(image[y0:y0 + ch, x0:x0 + cw])
    tile = make_texture(TABLE_TEXTURES[int(rng.integers(len(TABLE_TEXTURES)))], rng)
    tile_px = int(rng.integers(64, 384))
    tile = cv2.resize(tile, (tile_px, tile_px), interpolation=cv2.INTER_LINEAR)
    reps = (int(np.ceil(ch / tile_px)), int(np.ceil(cw / tile_px)), 1)
    return np.ascontiguousarray(np.tile(tile, reps)[:ch, :cw])


def view_background(canvas: np.ndarray, width: int, height: int, rng: np.random.Generator) -> np.ndarray:
    """(height, width, 3) uint8: a random crop of ``canvas``, mirrored left-right at random."""
    y0 = int(rng.integers(canvas.shape[0] - height + 1))
    x0 = int(rng.integers(canvas.shape[1] - width + 1))
    crop = canvas[y0:y0 + height, x0:x0 + width]
    return np.ascontiguousarray(crop[:, ::-1] if rng.uniform() < 0.5 else crop)
