"""``mvrope dataset summary DIR``: what a data set holds (issue 16).

Reads every view (or an even sample of ``max_images``) of a data set made by ``dataset make``
(either kind), from its own files: ``_meta.txt`` for the instances and their classes, ``_mask.png``
for what is visible, ``_gt.pkl`` for the poses and sizes. Prints, and writes as JSON:

- counts per split and category: images, instances, images that show the category;
- object size per category: the metric box's largest side (cm), 5 / 50 / 95th percentiles;
- pose: camera-to-object distance (m) and elevation of the camera above the object's horizontal
  plane (deg, from the object's canonical y axis), percentiles per category;
- visibility: visible pixels per instance (percentiles) and instances per image;
- a contact sheet PNG: example views with their instance masks outlined and their NOCS maps.
"""

from __future__ import annotations

import json
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from mvrope.errors import InputFileError
from mvrope.io.atomic import write_bytes_atomic, write_text_atomic
from mvrope.io.sequence_folder import read_color_png, read_gt_pickle, read_mask_png, read_meta
from mvrope.types import BACKGROUND_ID, CATEGORIES

PERCENTILES = (5, 50, 95)
SHEET_COLUMNS = 4
SHEET_TILE_WIDTH = 240


@dataclass
class _Tally:
    images: int = 0
    instances: int = 0
    images_with: dict = field(default_factory=lambda: defaultdict(int))
    per_category: dict = field(default_factory=lambda: defaultdict(int))


def data_set_views(root: Path) -> tuple[str, list[tuple[str, Path]]]:
    """(kind, [(split, view stem)]) of a data set folder, views in a fixed order."""
    manifest_path = root / "manifest.json"
    if not manifest_path.is_file():
        raise InputFileError(root, "not a data set folder (no manifest.json)")
    try:
        kind = json.loads(manifest_path.read_text()).get("kind")
    except (OSError, ValueError, AttributeError) as exc:
        raise InputFileError(manifest_path, f"not a readable JSON manifest: {exc}") from None
    if kind == "sequences":
        splits = {"sequences": root / "sequences"}
    elif kind == "camera":
        splits = {s: root / s for s in ("train", "val", "test")}
    else:
        raise InputFileError(manifest_path, f"unknown data set kind {kind!r}")
    views = []
    for split, folder in splits.items():
        for color in sorted(folder.glob("*/*_color.png")) if folder.is_dir() else ():
            views.append((split, color.with_name(color.name[:-len("_color.png")])))
    return kind, views


def _percentiles(values) -> dict:
    values = np.asarray(values, dtype=np.float64)
    if values.size == 0:
        return {}
    return {f"p{p}": float(np.percentile(values, p)) for p in PERCENTILES}


def summarize(root: str | Path, max_images: int | None = None, progress=None) -> dict:
    """The summary of the data set at ``root`` (see the module docstring); ``progress(done, total)``."""
    root = Path(root)
    kind, views = data_set_views(root)
    if max_images is not None and len(views) > max_images:
        views = [views[i] for i in np.linspace(0, len(views) - 1, max_images).round().astype(int)]
    tallies: dict[str, _Tally] = defaultdict(_Tally)
    size_cm, distance_m, elevation_deg, pixels = (defaultdict(list) for _ in range(4))
    per_image = []
    for n, (split, stem) in enumerate(views):
        meta = read_meta(Path(f"{stem}_meta.txt"))
        mask = read_mask_png(Path(f"{stem}_mask.png"))
        gt_path = Path(f"{stem}_gt.pkl")
        gt = read_gt_pickle(gt_path) if gt_path.is_file() else None
        counts = np.bincount(mask.ravel(), minlength=256)
        tally = tallies[split]
        tally.images += 1
        shown = set()
        visible = 0
        for inst_id, class_id, _ in meta:
            if inst_id == BACKGROUND_ID or counts[inst_id] == 0:
                continue
            category = CATEGORIES[class_id - 1]
            tally.instances += 1
            tally.per_category[category] += 1
            shown.add(category)
            visible += 1
            pixels[category].append(int(counts[inst_id]))
        for category in shown:
            tally.images_with[category] += 1
        per_image.append(visible)
        if gt is not None:
            for class_id, sRT, extents in zip(gt["gt_class_ids"], gt["gt_RTs"], gt["gt_scales"]):
                category = CATEGORIES[int(class_id) - 1]
                scale = float(np.cbrt(abs(np.linalg.det(sRT[:3, :3]))))
                size_cm[category].append(100 * scale * float(np.max(extents)))
                t = sRT[:3, 3]
                distance_m[category].append(float(np.linalg.norm(t)))
                up_cam = sRT[:3, 1] / max(scale, 1e-12)  # the object's y axis in the camera frame
                to_camera = -t / max(float(np.linalg.norm(t)), 1e-12)
                elevation_deg[category].append(float(np.degrees(np.arcsin(np.clip(up_cam @ to_camera, -1, 1)))))
        if progress is not None:
            progress(n + 1, len(views))
    return {
        "kind": kind, "images_read": len(views),
        "splits": {s: {"images": t.images, "instances": t.instances, "instances_per_category": dict(t.per_category),
                       "images_per_category": dict(t.images_with)} for s, t in sorted(tallies.items())},
        "object_size_cm": {c: _percentiles(v) for c, v in sorted(size_cm.items())},
        "distance_m": {c: _percentiles(v) for c, v in sorted(distance_m.items())},
        "elevation_deg": {c: _percentiles(v) for c, v in sorted(elevation_deg.items())},
        "visible_pixels": {c: _percentiles(v) for c, v in sorted(pixels.items())},
        "instances_per_image": _percentiles(per_image),
    }


def describe(summary: dict) -> str:
    lines = [f"{summary['kind']} data set, {summary['images_read']} images read"]
    for split, s in summary["splits"].items():
        cats = ", ".join(f"{c} {n}" for c, n in sorted(s["instances_per_category"].items()))
        lines.append(f"  {split}: {s['images']} images, {s['instances']} visible instances ({cats})")
    for key, unit in (("object_size_cm", "cm"), ("distance_m", "m"), ("elevation_deg", "deg"),
                      ("visible_pixels", "px")):
        lines.append(f"  {key.replace('_', ' ')} (p5 / p50 / p95):")
        for category, p in summary[key].items():
            lines.append(f"    {category:<7} {p['p5']:8.1f} {p['p50']:8.1f} {p['p95']:8.1f} {unit}")
    p = summary["instances_per_image"]
    if p:
        lines.append(f"  instances per image: p5 {p['p5']:.0f}, median {p['p50']:.0f}, p95 {p['p95']:.0f}")
    return "\n".join(lines)


def _tile(stem: Path) -> np.ndarray:
    """One view: its colour image with instance outlines, beside its NOCS map, TILE_WIDTH wide (BGR)."""
    color = read_color_png(Path(f"{stem}_color.png"))
    mask = read_mask_png(Path(f"{stem}_mask.png"))
    coord_path = Path(f"{stem}_coord.png")
    coord = read_color_png(coord_path) if coord_path.is_file() else np.zeros_like(color)
    outlined = cv2.cvtColor(color, cv2.COLOR_RGB2BGR)
    for inst_id in np.unique(mask):
        if inst_id == BACKGROUND_ID:
            continue
        contours, _ = cv2.findContours((mask == inst_id).astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        hue = int(inst_id) * 47 % 180
        bgr = cv2.cvtColor(np.uint8([[[hue, 255, 255]]]), cv2.COLOR_HSV2BGR)[0, 0].tolist()
        cv2.drawContours(outlined, contours, -1, bgr, 1)
    pair = np.concatenate([outlined, cv2.cvtColor(coord, cv2.COLOR_RGB2BGR)], axis=1)
    height = round(pair.shape[0] * SHEET_TILE_WIDTH * 2 / pair.shape[1])
    return cv2.resize(pair, (SHEET_TILE_WIDTH * 2, height), interpolation=cv2.INTER_AREA)


def contact_sheet(root: str | Path, out_png: str | Path, examples: int = 12) -> Path:
    """A PNG of ``examples`` views spread evenly over the data set (written atomically)."""
    _, views = data_set_views(Path(root))
    if not views:
        raise InputFileError(root, "the data set has no views yet")
    picks = np.unique(np.linspace(0, len(views) - 1, min(examples, len(views))).round().astype(int))
    tiles = [_tile(views[i][1]) for i in picks]
    height = max(t.shape[0] for t in tiles)
    tiles = [np.pad(t, ((0, height - t.shape[0]), (0, 0), (0, 0))) for t in tiles]
    while len(tiles) % SHEET_COLUMNS:
        tiles.append(np.zeros_like(tiles[0]))
    rows = [np.concatenate(tiles[i:i + SHEET_COLUMNS], axis=1) for i in range(0, len(tiles), SHEET_COLUMNS)]
    ok, png = cv2.imencode(".png", np.concatenate(rows, axis=0))
    out = Path(out_png)
    write_bytes_atomic(out, png.tobytes())
    return out


def write_summary_json(summary: dict, path: str | Path) -> None:
    write_text_atomic(path, json.dumps(summary, indent=1, sort_keys=True) + "\n")
