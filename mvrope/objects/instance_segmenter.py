"""Instance masks from the predictor's segmentation head: class per pixel, contours, depth edges.

The head (:class:`mvrope.objects.nocs_net.SegmentationHead`) gives, at half the network input, a
softmax over background and the six categories and a contour logit (an instance's pixels that touch
another instance or the background). Instances are made from them at full resolution:

1. logits resized to the image (bilinear); foreground = background probability under 0.5;
   contour = sigmoid > ``contour_threshold``;
2. with depth, pixels where the depth jumps by more than ``depth_edge_m`` + ``depth_edge_rel`` x depth
   in a 3 x 3 window are cut too (two objects side by side rarely share a depth);
3. the cores (foreground pixels off any cut) split into 4-connected components; those under
   ``min_core_pixels`` are dropped;
4. every other foreground pixel joins the nearest core within ``grow_px`` (the cut pixels return
   to their instance);
5. each instance takes the category with the largest summed probability over its pixels, and
   scores the mean probability of that category there; instances under ``min_pixels`` are dropped.

Instances are found without regard to category and then classified as a whole: the head's
foreground is far better than its per-pixel category (measured on held-out views: foreground IoU
0.83, mean category IoU 0.41; a can's pixels split between "can" and "bottle" would otherwise
become two wrong halves). On 400 held-out views this gives mask AP50 43.4 against 36.5 for
per-category components (benchmarks/bench_segmenter.py).

Frames: image pixels (OpenCV); depth in metres, 0 or NaN where invalid.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy import ndimage

from mvrope.errors import ConfigError
from mvrope.types import CATEGORIES

BACKGROUND = 255
"""Mask value of pixels outside every instance (the NOCS layout's background)."""


@dataclass(frozen=True)
class SegmenterConfig:
    """contour_threshold : contour probability above which a pixel is cut (0..1);
    depth_edge_m, depth_edge_rel : depth jump (m, and fraction of the depth) that cuts a pixel;
    min_core_pixels : least core pixels of an instance (px, full resolution); grow_px : farthest a
    pixel joins a core (px); min_pixels : least pixels of an instance (px; the registration needs
    points: smaller masks are dropped as the training data drops them)."""

    contour_threshold: float = 0.5
    depth_edge_m: float = 0.02
    depth_edge_rel: float = 0.03
    min_core_pixels: int = 80
    grow_px: float = 12.0
    min_pixels: int = 200

    def __post_init__(self):
        if not 0 < self.contour_threshold < 1:
            raise ConfigError(f"contour_threshold must be in (0, 1), got {self.contour_threshold}")
        if self.depth_edge_m < 0 or self.depth_edge_rel < 0 or self.grow_px < 0:
            raise ConfigError("depth_edge_m, depth_edge_rel and grow_px must be >= 0")
        if self.min_core_pixels < 1 or self.min_pixels < 1:
            raise ConfigError("min_core_pixels and min_pixels must be >= 1")


@dataclass(frozen=True)
class InstanceSegmentation:
    """mask : (H, W) uint8 instance ids 1..n, BACKGROUND elsewhere; instance_ids, class_ids (NOCS
    1..6), scores (mean class probability, 0..1): one entry per instance, by decreasing score."""

    mask: np.ndarray
    instance_ids: tuple[int, ...]
    class_ids: tuple[int, ...]
    scores: tuple[float, ...]


def depth_edges(depth_m: np.ndarray, config: SegmenterConfig) -> np.ndarray:
    """(H, W) bool: valid pixels whose 3 x 3 window spans a depth jump above the config's bound."""
    depth = np.nan_to_num(np.asarray(depth_m, dtype=np.float32), nan=0.0, posinf=0.0, neginf=0.0)
    valid = depth > 0
    kernel = np.ones((3, 3), np.uint8)
    high = cv2.dilate(np.where(valid, depth, 0.0).astype(np.float32), kernel)
    low = cv2.erode(np.where(valid, depth, np.inf).astype(np.float32), kernel)
    jump = high - np.where(np.isfinite(low), low, high)
    return valid & (jump > config.depth_edge_m + config.depth_edge_rel * depth)


def instances_from_maps(class_probs: np.ndarray, contour_prob: np.ndarray, depth_m: np.ndarray | None = None,
                        config: SegmenterConfig = SegmenterConfig()) -> InstanceSegmentation:
    """Instances from full-resolution maps (see the module docstring).

    class_probs : (1 + n_categories, H, W) float probabilities (channel 0 background);
    contour_prob : (H, W) float in [0, 1]; depth_m : (H, W) metres or None."""
    n_channels, h, w = class_probs.shape
    if n_channels != 1 + len(CATEGORIES) or contour_prob.shape != (h, w):
        raise ValueError(f"class_probs {class_probs.shape} and contour_prob {contour_prob.shape} do not fit")
    if depth_m is not None and depth_m.shape != (h, w):
        raise ValueError(f"depth {depth_m.shape} and segmentation {(h, w)} sizes differ")
    foreground = class_probs[0] < 0.5
    cut = contour_prob > config.contour_threshold
    if depth_m is not None:
        cut |= depth_edges(depth_m, config)
    n, components, stats, _ = cv2.connectedComponentsWithStats((foreground & ~cut).astype(np.uint8), connectivity=4)
    keep = np.flatnonzero(stats[1:, cv2.CC_STAT_AREA] >= config.min_core_pixels) + 1
    if keep.size == 0:
        return InstanceSegmentation(np.full((h, w), BACKGROUND, np.uint8), (), (), ())
    relabel = np.zeros(n, np.int32)
    relabel[keep] = np.arange(1, keep.size + 1)
    cores = relabel[components]  # 1..len(keep), 0 = none
    distance, (rows, cols) = ndimage.distance_transform_edt(cores == 0, return_indices=True)
    joined = foreground & (distance <= config.grow_px)
    labels = np.where(cores > 0, cores, np.where(joined, cores[rows, cols], 0)).ravel()
    n_labels = keep.size + 1
    area = np.bincount(labels, minlength=n_labels)
    summed = np.stack([np.bincount(labels, weights=class_probs[c].ravel(), minlength=n_labels)
                       for c in range(1, n_channels)])  # (n_categories, n_labels)
    category = summed.argmax(0) + 1
    score = summed.max(0) / np.maximum(area, 1)
    kept = [label for label in range(1, n_labels) if area[label] >= config.min_pixels]
    kept.sort(key=lambda label: -score[label])
    kept = kept[:BACKGROUND - 1]
    lookup = np.full(n_labels, BACKGROUND, np.uint8)
    lookup[kept] = np.arange(1, len(kept) + 1)
    return InstanceSegmentation(mask=lookup[labels].reshape(h, w), instance_ids=tuple(range(1, len(kept) + 1)),
                                class_ids=tuple(int(category[label]) for label in kept),
                                scores=tuple(float(score[label]) for label in kept))


def maps_from_logits(logits: np.ndarray, height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """(class_probs (1 + n_categories, H, W), contour_prob (H, W)) from the head's
    (SEGMENTATION_OUTPUTS, h, w) logits: bilinear resize of the logits to (height, width), then
    softmax over the classes and a sigmoid of the contour."""
    resized = np.stack([cv2.resize(channel, (width, height), interpolation=cv2.INTER_LINEAR) for channel in logits])
    class_logits = resized[:-1]
    class_logits = class_logits - class_logits.max(0, keepdims=True)
    exp = np.exp(class_logits)
    return exp / exp.sum(0, keepdims=True), 1.0 / (1.0 + np.exp(-resized[-1]))
