"""Training views for the NOCS predictor, read from folders in the NOCS layout.

A view is any ``NNNN_color.png`` with its ``_coord.png``, ``_mask.png`` and ``_meta.txt`` beside it:
CAMERA-style sets (``mvrope dataset make --kind camera``: ``train/NNNNN/``, ``val/``, ``test/``),
the project's sequence folders, NOCS CAMERA and REAL275 scene folders. ``_gt.pkl``, where present,
gives each instance's mug-handle visibility (otherwise a mug counts as asymmetric, as NOCS trains).

An item is one view resized to the network's input, with one ROI per foreground instance
(:mod:`mvrope.objects.roi_crop`): its sampling grid, mask crop and NOCS target crop (nearest, on the
same points). Augmentation (training only) is drawn from a generator seeded by (seed, epoch, view),
so a run is reproducible whatever the number of loader workers.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from mvrope.errors import InputFileError
from mvrope.io.nocs_results import read_pickle_dict
from mvrope.io.readers.nocs_dataset import read_nocs_mask, read_nocs_meta
from mvrope.objects.nocs_net import NocsNetConfig
from mvrope.objects.roi_crop import crop_nearest, instance_box, roi_grids
from mvrope.types import CATEGORIES, SYMMETRIC_CATEGORIES

log = logging.getLogger(__name__)

MIN_INSTANCE_PIXELS = 64
"""Instances with fewer mask pixels (full resolution) are not trained on: a 32 x 32 crop of
fewer pixels is mostly repeated pixels, and the registration drops such instances anyway."""
MAX_ROIS_PER_VIEW = 12
"""Cap on the ROIs of one view (the largest are kept): bounds a batch's memory in clutter."""
BOX_JITTER = 0.05
"""Training boxes grow or shrink each side by up to this fraction of the box size (uniform): the
predictor then tolerates boxes of imperfect masks; inference uses the mask's box as is."""
SYMMETRIC_IDS = frozenset(CATEGORIES.index(c) + 1 for c in SYMMETRIC_CATEGORIES)
MUG_ID = CATEGORIES.index("mug") + 1


@dataclass(frozen=True)
class ViewFiles:
    """The files of one training view (``stem`` + ``_color.png`` etc.); ``gt`` may not exist."""

    stem: Path

    def path(self, suffix: str) -> Path:
        return Path(f"{self.stem}_{suffix}")


def find_views(root: str | Path) -> list[ViewFiles]:
    """Every view under ``root`` (recursively), sorted; a colour image without its coord, mask or
    meta file is an InputFileError naming the missing file."""
    root = Path(root)
    if not root.is_dir():
        raise InputFileError(root, "training data folder not found")
    views = []
    for color in sorted(root.rglob("*_color.png")):
        if any(part.startswith(".") for part in color.relative_to(root).parts):
            continue  # temporary folders of an unfinished writer
        view = ViewFiles(Path(str(color)[: -len("_color.png")]))
        for suffix in ("coord.png", "mask.png", "meta.txt"):
            if not view.path(suffix).is_file():
                raise InputFileError(view.path(suffix), f"missing (the training view {color.name} needs it)")
        views.append(view)
    if not views:
        raise InputFileError(root, "no training views (NNNN_color.png with _coord.png, _mask.png, _meta.txt)")
    return views


def split_views(roots: list[str | Path], val_fraction: float = 0.05) -> tuple[list[ViewFiles], list[ViewFiles]]:
    """(train, val) views of data folders. A folder with ``train/`` (and ``val/``) subfolders, as
    ``mvrope dataset make`` writes, gives those splits (its ``test/`` is never read); any other
    folder is split by scene folder, every ``1 / val_fraction``-th folder to validation (the last
    one when there are fewer)."""
    train, val = [], []
    for root in map(Path, roots):
        if (root / "train").is_dir():
            train += find_views(root / "train")
            if (root / "val").is_dir():
                val += find_views(root / "val")
            continue
        views = find_views(root)
        folders = sorted({v.stem.parent for v in views})
        held = set()
        if val_fraction > 0 and len(folders) > 1:
            every = max(int(round(1 / val_fraction)), 2)
            held = set(folders[every - 1::every]) or {folders[-1]}  # a few folders: the last one
        train += [v for v in views if v.stem.parent not in held]
        val += [v for v in views if v.stem.parent in held]
    return train, val


@dataclass(frozen=True)
class TrainingView:
    """One view, ready for the network.

    image : (3, h, w) float32 RGB in [0, 1] at the network's input size
    grids : (N, S, S, 2) ROI sampling grids (:func:`mvrope.objects.roi_crop.roi_grids`)
    masks : (N, S, S) float32 instance mask on the grid; targets : (N, 3, S, S) float32 NOCS in [0, 1]
    class_ids : (N,) int64; symmetric : (N,) bool (symmetric about y in this view)
    semantic : (h / 2, w / 2) int64 class per pixel at the segmentation head's resolution (0 =
        background and distractors, 1..6 the categories; every instance, however small);
    contour : (h / 2, w / 2) float32, 1 on an instance's pixels that touch another instance or
        the background (the head learns to cut instances of one class apart there)
    """

    image: torch.Tensor
    grids: torch.Tensor
    masks: torch.Tensor
    targets: torch.Tensor
    class_ids: torch.Tensor
    symmetric: torch.Tensor
    semantic: torch.Tensor
    contour: torch.Tensor


def segmentation_targets(mask: np.ndarray, classes: dict[int, int], height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """(semantic (height, width) int64, contour (height, width) float32) of an instance mask at
    the segmentation head's resolution: the mask resized by nearest neighbour; ``classes`` maps
    instance id -> class id (0 or missing: background). A contour pixel is a foreground pixel with
    a different instance id in its 3 x 3 neighbourhood."""
    small = cv2.resize(mask, (width, height), interpolation=cv2.INTER_NEAREST)
    lookup = np.zeros(256, dtype=np.int64)
    for inst_id, class_id in classes.items():
        if 0 < inst_id < 256:
            lookup[inst_id] = class_id
    semantic = lookup[small]
    kernel = np.ones((3, 3), np.uint8)
    edge = cv2.dilate(small, kernel) != cv2.erode(small, kernel)
    contour = (edge & (semantic > 0)).astype(np.float32)
    return semantic, contour


def read_color(path: Path) -> np.ndarray:
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise InputFileError(path, "not a readable image")
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def read_coord_nocs(path: Path, shape: tuple[int, int]) -> np.ndarray:
    """(H, W, 3) float32 NOCS in [0, 1] from the coord PNG (R = x, G = y, B = 1 - z)."""
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise InputFileError(path, "not a readable image")
    if image.shape[:2] != shape:
        raise InputFileError(path, f"size {image.shape[1]}x{image.shape[0]} does not match the colour "
                                   f"image's {shape[1]}x{shape[0]}")
    rgb = cv2.cvtColor(image, cv2.COLOR_BGR2RGB).astype(np.float32) / 255.0
    rgb[..., 2] = 1.0 - rgb[..., 2]
    return rgb


def _handle_visibility(view: ViewFiles) -> dict[int, bool]:
    gt_path = view.path("gt.pkl")
    if not gt_path.is_file():
        return {}
    gt = read_pickle_dict(gt_path)
    ids, visible = gt.get("inst_ids"), gt.get("gt_handle_visibility")
    if ids is None or visible is None:
        return {}
    ids, visible = np.asarray(ids).reshape(-1), np.asarray(visible).reshape(-1)
    if ids.shape != visible.shape:
        raise InputFileError(gt_path, f"inst_ids ({ids.size}) and gt_handle_visibility ({visible.size}) differ in length")
    return {int(i): bool(v) for i, v in zip(ids, visible)}


def _jitter_box(box, shape, rng: np.random.Generator):
    """Each side of the box moved out (or in) by up to BOX_JITTER of its size, kept in the image."""
    x0, y0, x1, y1 = box
    w, h = x1 - x0 + 1, y1 - y0 + 1
    grow = rng.uniform(-BOX_JITTER, BOX_JITTER, 4) * np.array([w, h, w, h])
    nx0 = int(np.clip(round(x0 - grow[0]), 0, shape[1] - 1))
    ny0 = int(np.clip(round(y0 - grow[1]), 0, shape[0] - 1))
    nx1 = int(np.clip(round(x1 + grow[2]), nx0, shape[1] - 1))
    ny1 = int(np.clip(round(y1 + grow[3]), ny0, shape[0] - 1))
    return nx0, ny0, nx1, ny1


def _augment_colour(image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Photometric jitter of an (H, W, 3) uint8 RGB image: gain per channel, contrast, gamma,
    sensor-like noise and an occasional blur; geometry is untouched (the targets stay exact)."""
    x = image.astype(np.float32) / 255.0
    x = x * rng.uniform(0.75, 1.25) * rng.uniform(0.9, 1.1, 3).astype(np.float32)
    mean = x.mean()
    x = (x - mean) * rng.uniform(0.7, 1.3) + mean
    x = np.clip(x, 0, 1) ** rng.uniform(0.8, 1.25)
    x = x + rng.normal(0, rng.uniform(0, 0.03), x.shape).astype(np.float32)
    if rng.uniform() < 0.3:
        x = cv2.GaussianBlur(x, (0, 0), rng.uniform(0.5, 1.5))
    return np.clip(x * 255.0 + 0.5, 0, 255).astype(np.uint8)


def load_view(view: ViewFiles, config: NocsNetConfig, rng: np.random.Generator | None = None) -> TrainingView:
    """Read one view; ``rng`` draws its augmentation (None: none, as for validation)."""
    color = read_color(view.path("color.png"))
    shape = color.shape[:2]
    mask = read_nocs_mask(view.path("mask.png"))
    if mask.shape != shape:
        raise InputFileError(view.path("mask.png"), f"size {mask.shape[1]}x{mask.shape[0]} does not match "
                                                   f"the colour image's {shape[1]}x{shape[0]}")
    nocs = read_coord_nocs(view.path("coord.png"), shape)
    handles = _handle_visibility(view)
    rois = []
    meta = read_nocs_meta(view.path("meta.txt"))
    semantic, contour = segmentation_targets(mask, {row.inst_id: row.class_id for row in meta},
                                             config.input_height // 2, config.input_width // 2)
    for row in meta:
        if row.class_id == 0:
            continue
        inst = mask == row.inst_id
        n_pixels = int(inst.sum())
        if n_pixels < MIN_INSTANCE_PIXELS:
            continue
        rois.append((n_pixels, row, inst))
    rois.sort(key=lambda r: -r[0])
    rois = rois[:MAX_ROIS_PER_VIEW]
    s = config.roi_size
    boxes, masks, targets, class_ids, symmetric = [], [], [], [], []
    for _, row, inst in rois:
        box = instance_box(inst)
        if rng is not None:
            box = _jitter_box(box, shape, rng)
        boxes.append(box)
        m = crop_nearest(inst, box, s)
        masks.append(m.astype(np.float32))
        targets.append(np.where(m[..., None], crop_nearest(nocs, box, s), 0.0).transpose(2, 0, 1))
        class_ids.append(row.class_id)
        symmetric.append(row.class_id in SYMMETRIC_IDS or (row.class_id == MUG_ID and not handles.get(row.inst_id, True)))
    resized = cv2.resize(color, (config.input_width, config.input_height), interpolation=cv2.INTER_AREA)
    if rng is not None:  # at the network's resolution: the same jitter, a quarter of the pixels
        resized = _augment_colour(resized, rng)
    n = len(boxes)
    return TrainingView(
        image=torch.from_numpy(resized.transpose(2, 0, 1).astype(np.float32) / 255.0),
        grids=roi_grids(boxes, shape[1], shape[0], s) if n else torch.zeros((0, s, s, 2)),
        masks=torch.from_numpy(np.asarray(masks, dtype=np.float32).reshape(n, s, s)),
        targets=torch.from_numpy(np.asarray(targets, dtype=np.float32).reshape(n, 3, s, s)),
        class_ids=torch.tensor(class_ids, dtype=torch.long),
        symmetric=torch.tensor(symmetric, dtype=torch.bool),
        semantic=torch.from_numpy(semantic), contour=torch.from_numpy(contour))


def view_rng(seed: int, epoch: int, index: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(epoch, index)))


class NocsViews(torch.utils.data.Dataset):
    """Views as a torch dataset; ``augment`` draws each item's jitter from (seed, epoch, index)."""

    def __init__(self, views: list[ViewFiles], config: NocsNetConfig, augment: bool, seed: int = 0):
        self.views, self.config, self.augment, self.seed = list(views), config, augment, seed
        self.epoch = 0

    def __len__(self) -> int:
        return len(self.views)

    def __getitem__(self, key) -> "TrainingView | UnreadableView":
        epoch, index = key if isinstance(key, tuple) else (self.epoch, key)
        rng = view_rng(self.seed, epoch, index) if self.augment else None
        try:
            return load_view(self.views[index], self.config, rng)
        except InputFileError as exc:  # carried to the main process as data: a loader worker's
            return UnreadableView(exc.path, exc.problem)  # exception would lose its type


@dataclass(frozen=True)
class UnreadableView:
    """A view that failed to load: the file and the problem, raised again by :func:`collate`'s caller."""

    path: str
    problem: str


def check_view_sizes(views: list[ViewFiles], progress=None) -> None:
    """Every view's colour, coord and mask images exist, are images and have one size (read from
    the file headers, without decoding): a bad file stops training before it starts."""
    from PIL import Image, UnidentifiedImageError

    for n, view in enumerate(views):
        sizes = {}
        for suffix in ("color.png", "coord.png", "mask.png"):
            path = view.path(suffix)
            try:
                with Image.open(path) as image:
                    sizes[suffix] = image.size
            except FileNotFoundError:
                raise InputFileError(path, "file not found") from None
            except (UnidentifiedImageError, OSError) as exc:
                raise InputFileError(path, f"not a readable image ({exc.__class__.__name__})") from None
        w, h = sizes["color.png"]
        for suffix, (wi, hi) in sizes.items():
            if (wi, hi) != (w, h):
                raise InputFileError(view.path(suffix), f"size {wi}x{hi} does not match the colour image's {w}x{h}")
        if progress is not None and (n + 1) % 1000 == 0:
            progress(n + 1, len(views))


@dataclass(frozen=True)
class Batch:
    """Views stacked for the network: images (B, 3, h, w); per ROI: grids, batch_index, masks
    (N, 1, S, S) for the network and (N, S, S) for the loss, targets, class_ids, symmetric; per
    view: semantic (B, h / 2, w / 2) and contour (B, h / 2, w / 2) segmentation targets."""

    images: torch.Tensor
    grids: torch.Tensor
    batch_index: torch.Tensor
    masks: torch.Tensor
    targets: torch.Tensor
    class_ids: torch.Tensor
    symmetric: torch.Tensor
    semantic: torch.Tensor
    contour: torch.Tensor

    def to(self, device) -> "Batch":
        return Batch(*(getattr(self, f).to(device) for f in self.__dataclass_fields__))


def collate(views: list) -> "Batch | UnreadableView":
    """One batch of views, or the first view that could not be read."""
    bad = next((v for v in views if isinstance(v, UnreadableView)), None)
    if bad is not None:
        return bad
    return Batch(
        images=torch.stack([v.image for v in views]),
        grids=torch.cat([v.grids for v in views]),
        batch_index=torch.cat([torch.full((len(v.class_ids),), i, dtype=torch.long) for i, v in enumerate(views)]),
        masks=torch.cat([v.masks for v in views]),
        targets=torch.cat([v.targets for v in views]),
        class_ids=torch.cat([v.class_ids for v in views]),
        symmetric=torch.cat([v.symmetric for v in views]),
        semantic=torch.stack([v.semantic for v in views]),
        contour=torch.stack([v.contour for v in views]))
