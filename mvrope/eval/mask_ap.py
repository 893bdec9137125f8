"""Instance-mask average precision with the COCO evaluator (pycocotools), per category.

Ground truth and predictions are collected image by image (:meth:`MaskAP.add`) as boolean masks
with NOCS class ids (1..6) and, for predictions, scores; :meth:`MaskAP.summary` encodes them as
RLE, runs ``COCOeval(iouType="segm")`` and returns AP at IoU 0.5, AP over IoU 0.5:0.95 (COCO's
headline figure) and AP50 per category, in percent. A category without ground truth gets NaN.
"""

from __future__ import annotations

import contextlib
import io

from mvrope.io.coco_masks import encode_rle, mask_bbox
from mvrope.types import CATEGORIES


class MaskAP:
    """Accumulates images; see the module docstring."""

    def __init__(self):
        self._images: list[dict] = []
        self._gt: list[dict] = []
        self._dt: list[dict] = []

    def add(self, gt_masks, gt_classes, pred_masks, pred_classes, pred_scores) -> None:
        """One image: gt_masks / pred_masks sequences of (H, W) bool; classes 1..6; scores in [0, 1]."""
        shapes = {m.shape for m in list(gt_masks) + list(pred_masks)}
        if len(shapes) > 1:
            raise ValueError(f"masks of one image differ in size: {sorted(shapes)}")
        image_id = len(self._images) + 1
        h, w = shapes.pop() if shapes else (1, 1)
        self._images.append({"id": image_id, "height": int(h), "width": int(w)})
        for mask, class_id in zip(gt_masks, gt_classes):
            rle = encode_rle(mask)
            self._gt.append({"id": len(self._gt) + 1, "image_id": image_id, "category_id": int(class_id),
                             "segmentation": rle, "area": float(mask.sum()), "iscrowd": 0,
                             "bbox": mask_bbox(mask)})
        for mask, class_id, score in zip(pred_masks, pred_classes, pred_scores):
            self._dt.append({"image_id": image_id, "category_id": int(class_id), "segmentation": encode_rle(mask),
                             "score": float(score), "area": float(mask.sum()), "bbox": mask_bbox(mask)})

    def summary(self) -> dict:
        """{"ap50", "ap" (0.5:0.95), "per_class": {name: ap50}, "n_gt", "n_pred"} (percent)."""
        from pycocotools.coco import COCO
        from pycocotools.cocoeval import COCOeval

        per_class = {name: float("nan") for name in CATEGORIES}
        out = {"ap50": float("nan"), "ap": float("nan"), "per_class": per_class,
               "n_gt": len(self._gt), "n_pred": len(self._dt)}
        if not self._gt:
            return out
        with contextlib.redirect_stdout(io.StringIO()):  # pycocotools prints its progress
            gt = COCO()
            gt.dataset = {"images": self._images, "annotations": self._gt,
                          "categories": [{"id": i, "name": n} for i, n in enumerate(CATEGORIES, start=1)]}
            gt.createIndex()
            dt = gt.loadRes(self._dt) if self._dt else COCO()
            evaluator = COCOeval(gt, dt, iouType="segm")
            evaluator.params.imgIds = [image["id"] for image in self._images]
            if self._dt:
                evaluator.evaluate()
                evaluator.accumulate()
                evaluator.summarize()
        if not self._dt:
            out["ap50"] = out["ap"] = 0.0
            for class_id, name in enumerate(CATEGORIES, start=1):
                if any(g["category_id"] == class_id for g in self._gt):
                    per_class[name] = 0.0
            return out
        out["ap"], out["ap50"] = 100 * float(evaluator.stats[0]), 100 * float(evaluator.stats[1])
        precision = evaluator.eval["precision"]  # (T, R, K, A, M): IoU 0.5 is T = 0, area "all" A = 0, M = 100 dets
        for k, class_id in enumerate(evaluator.params.catIds):
            p = precision[0, :, k, 0, -1]
            if any(g["category_id"] == class_id for g in self._gt):
                per_class[CATEGORIES[class_id - 1]] = 100 * float(p[p > -1].mean()) if (p > -1).any() else 0.0
        return out
