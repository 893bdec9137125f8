"""NOCS maps from a colour image and instance masks: the trained network at inference.

All ROIs of one image go through the network in one batch: one encoder pass, one pass of each
head. Each ROI's 32 x 32 prediction is resized back to its box (bilinear) and kept on the
instance's own mask pixels, as the authors' inference does. A checkpoint with a segmentation head
also gives the instance masks (:meth:`NocsPredictor.segment_and_predict`: the same encoder pass
serves both, :mod:`mvrope.objects.instance_segmenter` turns the head's maps into instances).
"""

from __future__ import annotations

import logging
from pathlib import Path

import cv2
import numpy as np
import torch

from mvrope.objects.nocs_checkpoint import build_network, load_checkpoint, shipped_checkpoint_path
from mvrope.objects.instance_segmenter import InstanceSegmentation, SegmenterConfig, instances_from_maps, maps_from_logits
from mvrope.objects.nocs_net import NocsNet, decode_bins
from mvrope.objects.roi_crop import crop_nearest, instance_box, paste_roi, roi_grids

log = logging.getLogger(__name__)


class NocsPredictor:
    """A loaded NOCS network; :meth:`predict` is its per-image entry point."""

    def __init__(self, net: NocsNet, source: str = "", info: dict | None = None):
        self.net = net.eval()
        self.config = net.config
        self.source = source
        self.info = dict(info or {})
        self.device = next(net.parameters()).device

    @classmethod
    def load(cls, path: str | Path | None = None, device: str | None = None) -> "NocsPredictor":
        """The checkpoint at ``path`` (the shipped one when None); errors name the file."""
        path = Path(path) if path is not None else shipped_checkpoint_path()
        checkpoint = load_checkpoint(path)
        net = build_network(checkpoint, path)
        target = torch.device(device or ("cuda" if torch.cuda.is_available() else "cpu"))
        return cls(net.to(target), str(path), checkpoint.info)

    @property
    def can_segment(self) -> bool:
        """Whether the checkpoint has a segmentation head (instance masks without a mask source)."""
        return bool(self.config.segmentation_channels)

    def _input(self, color_rgb: np.ndarray) -> torch.Tensor:
        image = cv2.resize(color_rgb, (self.config.input_width, self.config.input_height), interpolation=cv2.INTER_AREA)
        return torch.from_numpy(image.transpose(2, 0, 1).astype(np.float32) / 255.0)[None].to(self.device)

    @torch.inference_mode()
    def predict(self, color_rgb: np.ndarray, mask: np.ndarray, instance_ids, class_ids) -> np.ndarray:
        """(H, W, 3) float32 NOCS in [0, 1] on each listed instance's mask pixels, NaN elsewhere.

        color_rgb : (H, W, 3) uint8; mask : (H, W) uint8 instance ids; instance_ids, class_ids :
        the instances to predict and their NOCS class ids (1..6). An id absent from the mask is
        skipped (its pixels stay NaN)."""
        if color_rgb.shape[:2] != mask.shape:
            raise ValueError(f"colour {color_rgb.shape[:2]} and mask {mask.shape} sizes differ")
        return self._predict_from_features(self.net.features(self._input(color_rgb)), mask, instance_ids, class_ids)

    @torch.inference_mode()
    def segment_and_predict(self, color_rgb: np.ndarray, depth_m: np.ndarray | None = None,
                            config: SegmenterConfig = SegmenterConfig()) -> tuple[InstanceSegmentation, np.ndarray]:
        """(instances, NOCS map) of a colour image from one encoder pass: the segmentation head's
        instances (cut by depth edges where ``depth_m`` (H, W, metres) is given), then their NOCS
        as :meth:`predict` gives them. Needs a checkpoint with a segmentation head."""
        if not self.can_segment:
            raise ValueError(f"the checkpoint {self.source} has no segmentation head: give masks (--masks DIR)")
        h, w = color_rgb.shape[:2]
        features, logits = self.net.features_and_segmentation(self._input(color_rgb))
        class_probs, contour = maps_from_logits(logits[0].float().cpu().numpy(), h, w)
        instances = instances_from_maps(class_probs, contour, depth_m, config)
        nocs = self._predict_from_features(features, instances.mask, instances.instance_ids, instances.class_ids)
        return instances, nocs

    def _predict_from_features(self, features: torch.Tensor, mask: np.ndarray, instance_ids, class_ids) -> np.ndarray:
        h, w = mask.shape
        out = np.full((h, w, 3), np.nan, dtype=np.float32)
        s = self.config.roi_size
        boxes, masks, classes, pixels = [], [], [], []
        for inst_id, class_id in zip(instance_ids, class_ids):
            inst = mask == inst_id
            box = instance_box(inst)
            if box is None:
                continue
            boxes.append(box)
            masks.append(crop_nearest(inst, box, s).astype(np.float32))
            classes.append(int(class_id))
            pixels.append(inst)
        if not boxes:
            return out
        n = len(boxes)
        output = self.net.heads_forward(features, roi_grids(boxes, w, h, s).to(self.device),
                                        torch.zeros(n, dtype=torch.long, device=self.device),
                                        torch.from_numpy(np.stack(masks))[:, None].to(self.device),
                                        torch.tensor(classes, dtype=torch.long, device=self.device))
        nocs = (decode_bins(output) if self.config.n_bins else output).cpu().numpy()  # (N, 3, S, S)
        for values, box, inst in zip(nocs, boxes, pixels):
            paste_roi(values.transpose(1, 2, 0), box, inst, out)
        return out
