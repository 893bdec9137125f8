"""Train the NOCS predictor: seeded, resumable, with validation and a PNG of the curves.

``train(data_dirs, out, config)`` writes ``out`` (a resumable checkpoint, atomically, every
``checkpoint_every`` steps and at the end), ``out`` with suffix ``.json`` (the history) and
``.png`` (the curves). ``resume=True`` continues the run stored at ``out`` to ``config.steps``;
``init`` starts from another checkpoint's weights with a fresh optimiser (fine-tuning, e.g. the
CAMERA then REAL schedule). Uses CUDA when torch sees it, the CPU otherwise.

Order and augmentation are functions of (seed, step), so a resumed run sees the same batches as
an uninterrupted one would.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import torch
from torch.nn import functional as F

from mvrope.errors import ConfigError, InputFileError
from mvrope.io.atomic import write_output_file
from mvrope.objects.nocs_checkpoint import Checkpoint, build_network, load_checkpoint, save_checkpoint
from mvrope.objects.nocs_net import NocsNet, NocsNetConfig, decode_bins
from mvrope.types import CATEGORIES
from training.nocs_dataset import Batch, NocsViews, UnreadableView, check_view_sizes, collate, split_views
from training.nocs_loss import symmetric_bin_loss, symmetric_l1_loss

log = logging.getLogger(__name__)

EMA_DECAY = 0.98
"""Smoothing of the logged training loss (about the last 50 steps)."""


@dataclass(frozen=True)
class TrainConfig:
    """steps : optimiser steps in all; batch_size : views per step; lr : Adam's peak learning rate,
    reached after warmup_steps and then cosine-decayed to min_lr_fraction * lr at ``steps``;
    val_every / checkpoint_every : steps between validations / checkpoint writes; val_views : at
    most this many validation views (the first ones, fixed); workers : data-loading processes;
    seed : order, augmentation and initial weights; net : the network."""

    steps: int = 30000
    batch_size: int = 4
    lr: float = 1e-3
    weight_decay: float = 1e-5
    warmup_steps: int = 300
    min_lr_fraction: float = 0.02
    val_every: int = 500
    checkpoint_every: int = 250
    val_views: int = 200
    workers: int = 1
    seed: int = 0
    segmentation_weight: float = 1.0
    net: NocsNetConfig = field(default_factory=NocsNetConfig)

    def __post_init__(self):
        for name in ("steps", "batch_size", "val_every", "checkpoint_every", "val_views"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name} must be >= 1, got {getattr(self, name)}")
        if not self.segmentation_weight >= 0:
            raise ConfigError(f"segmentation_weight must be >= 0, got {self.segmentation_weight}")
        if not self.lr > 0:
            raise ConfigError(f"lr must be positive, got {self.lr}")
        if self.workers < 0 or self.seed < 0:
            raise ConfigError("workers and seed must be >= 0")

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "TrainConfig":
        d = dict(d)
        d["net"] = NocsNetConfig.from_dict(d["net"])
        return cls(**d)


def learning_rate(config: TrainConfig, step: int) -> float:
    """Linear warm-up, then cosine decay to min_lr_fraction of the peak at config.steps."""
    if step < config.warmup_steps:
        return config.lr * (step + 1) / config.warmup_steps
    t = min(1.0, (step - config.warmup_steps) / max(1, config.steps - config.warmup_steps))
    floor = config.min_lr_fraction
    return config.lr * (floor + (1 - floor) * 0.5 * (1 + math.cos(math.pi * t)))


class StepSampler(torch.utils.data.Sampler):
    """Batches of (epoch, index) keys from step ``start`` on: epoch e visits the views in the
    permutation of (seed, e), so batch k is the same whatever step a run resumed at."""

    def __init__(self, n_views: int, batch_size: int, seed: int, start: int, stop: int):
        self.n, self.batch_size, self.seed, self.start, self.stop = n_views, batch_size, seed, start, stop
        self._perms: dict[int, np.ndarray] = {}

    def _perm(self, epoch: int) -> np.ndarray:
        if epoch not in self._perms:
            self._perms = {epoch: np.random.default_rng(np.random.SeedSequence(self.seed, spawn_key=(epoch,)))
                           .permutation(self.n)}
        return self._perms[epoch]

    def __len__(self) -> int:
        return max(0, self.stop - self.start)

    def __iter__(self):
        for step in range(self.start, self.stop):
            keys = []
            for q in range(step * self.batch_size, (step + 1) * self.batch_size):
                epoch = q // self.n
                keys.append((epoch, int(self._perm(epoch)[q % self.n])))
            yield keys


def per_instance_loss(net: NocsNet, output: torch.Tensor, batch: Batch) -> torch.Tensor:
    """(N,) training loss of each ROI: cross-entropy of bins or L1, symmetry-aware."""
    if net.config.n_bins:
        return symmetric_bin_loss(output, batch.targets, batch.masks, batch.symmetric)
    return symmetric_l1_loss(output, batch.targets, batch.masks, batch.symmetric)


CONTOUR_POS_WEIGHT = 3.0
"""Weight of contour pixels in the contour BCE (they are about 1 in 8 of the foreground pixels at
the head's resolution; without it the head under-predicts contours and touching instances merge)."""


def segmentation_loss(logits: torch.Tensor, batch: Batch) -> torch.Tensor:
    """Scalar: per-pixel class cross-entropy plus contour BCE, means over the batch's pixels.
    logits : (B, SEGMENTATION_OUTPUTS, h, w) from the segmentation head."""
    classes = F.cross_entropy(logits[:, :-1], batch.semantic)
    pos_weight = torch.tensor(CONTOUR_POS_WEIGHT, device=logits.device)
    contour = F.binary_cross_entropy_with_logits(logits[:, -1], batch.contour, pos_weight=pos_weight)
    return classes + contour


def predicted_nocs(net: NocsNet, output: torch.Tensor) -> torch.Tensor:
    """(N, 3, S, S) NOCS in [0, 1] from the network's output."""
    return decode_bins(output) if net.config.n_bins else output


def _forward_all(net: NocsNet, batch: Batch) -> tuple[torch.Tensor | None, torch.Tensor | None]:
    """(NOCS output or None when the batch has no ROI, segmentation logits or None when the
    network has no segmentation head), from one encoder pass."""
    if net.config.segmentation_channels:
        features, segmentation = net.features_and_segmentation(batch.images)
    else:
        features, segmentation = net.features(batch.images), None
    output = None
    if batch.class_ids.numel():
        output = net.heads_forward(features, batch.grids, batch.batch_index, batch.masks.unsqueeze(1), batch.class_ids)
    return output, segmentation


def segmentation_iou(logits: torch.Tensor, semantic: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(intersection, union) pixel counts (1 + len(CATEGORIES),) of the argmax class map: entry 0
    is the foreground (any category against background), then one per category."""
    predicted = logits[:, :-1].argmax(1)
    inter = torch.zeros(1 + len(CATEGORIES), dtype=torch.float64)
    union = torch.zeros(1 + len(CATEGORIES), dtype=torch.float64)
    for c in range(len(CATEGORIES) + 1):
        p, t = (predicted > 0, semantic > 0) if c == 0 else (predicted == c, semantic == c)
        inter[c] = float((p & t).sum())
        union[c] = float((p | t).sum())
    return inter, union


@torch.no_grad()
def validate(net: NocsNet, loader, device) -> dict:
    """Mean symmetry-aware L1 error of the predicted NOCS (NOCS units: fractions of the box
    diagonal) over the validation ROIs, overall and per category; with a segmentation head also
    its mean class IoU over the categories present ("seg_miou") and foreground IoU ("seg_fg_iou")."""
    net.eval()
    errors, classes = [], []
    inter = union = torch.zeros(1 + len(CATEGORIES), dtype=torch.float64)
    for batch in loader:
        if isinstance(batch, UnreadableView):
            raise InputFileError(batch.path, batch.problem)
        batch = batch.to(device)
        output, segmentation = _forward_all(net, batch)
        if segmentation is not None:
            i, u = segmentation_iou(segmentation.cpu(), batch.semantic.cpu())
            inter, union = inter + i, union + u
        if output is None:
            continue
        nocs = predicted_nocs(net, output)
        errors.append(symmetric_l1_loss(nocs, batch.targets, batch.masks, batch.symmetric).cpu())
        classes.append(batch.class_ids.cpu())
    net.train()
    out = {}
    if net.config.segmentation_channels and bool((union[1:] > 0).any()):
        seen = union[1:] > 0
        out["seg_miou"] = float((inter[1:][seen] / union[1:][seen]).mean())
        out["seg_fg_iou"] = float(inter[0] / union[0])
    if not errors:
        return {"l1": float("nan"), **out}
    err, cls = torch.cat(errors), torch.cat(classes)
    out = {"l1": float(err.mean()), **out}
    for c, name in enumerate(CATEGORIES, start=1):
        if (cls == c).any():
            out[f"l1_{name}"] = float(err[cls == c].mean())
    return out


def plot_curves(history: list[dict], path: Path) -> None:
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(10, 3.6))
    train = [h for h in history if "loss" in h]
    val = [h for h in history if "val_l1" in h]
    if train:
        ax[0].plot([h["step"] for h in train], [h["loss"] for h in train])
    ax[0].set(xlabel="step", ylabel="training loss (smoothed)", title="training")
    if val:
        ax[1].plot([h["step"] for h in val], [h["val_l1"] for h in val], marker="o")
    ax[1].set(xlabel="step", ylabel="mean |NOCS error| (box diagonals)", title="validation")
    for a in ax:
        a.grid(alpha=0.3)
    fig.tight_layout()
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=90)
    plt.close(fig)
    write_output_file(path, buffer.getvalue())


@dataclass(frozen=True)
class TrainSummary:
    """What a training run reached: steps done, last smoothed loss, last validation error,
    wall time (s), the output files."""

    steps: int
    loss: float
    val: dict
    wall_s: float
    checkpoint: Path
    curves: Path


ProgressCallback = Callable[[int, int, float, float], None]
"""progress(step, total_steps, smoothed_loss, last_validation_l1)."""


def _quiet_worker(_worker_id: int) -> None:
    """A loader process decodes on one thread: the training's own threads keep the cores (two
    thread pools spinning on two cores slow both several-fold)."""
    import cv2

    cv2.setNumThreads(1)
    torch.set_num_threads(1)


def _loader(dataset, batch_sampler, workers: int):
    return torch.utils.data.DataLoader(dataset, batch_sampler=batch_sampler, collate_fn=collate,
                                       num_workers=workers, persistent_workers=False,
                                       worker_init_fn=_quiet_worker if workers else None)


def _network_from_init(source: Checkpoint, path, segmentation_channels: int) -> NocsNet:
    """The network of ``source`` with its weights; when it has no segmentation head and
    ``segmentation_channels`` > 0, one is added, freshly initialised (all else loads strictly)."""
    if source.net.segmentation_channels or not segmentation_channels:
        return build_network(source, path)
    net = NocsNet(dataclasses.replace(source.net, segmentation_channels=segmentation_channels))
    try:
        missing, unexpected = net.load_state_dict(source.weights, strict=False)
    except RuntimeError as exc:
        raise InputFileError(path, f"weights do not fit the network config ({' '.join(str(exc).split())[:200]})") from None
    if unexpected or any(not k.startswith("segmentation.") for k in missing):
        raise InputFileError(path, f"weights do not fit the network config (missing {missing[:3]}, unexpected {unexpected[:3]})")
    log.info("added a segmentation head (%d channels) to the network of %s", segmentation_channels, path)
    return net


def train(data_dirs: list[str | Path], out: str | Path, config: TrainConfig, resume: bool = False,
          init: str | Path | None = None, progress: ProgressCallback | None = None,
          max_steps_this_run: int | None = None) -> TrainSummary:
    """Train (or resume) into ``out``; see the module docstring. ``max_steps_this_run`` stops
    early after that many steps (a checkpoint is written), for runs split over sessions."""
    out = Path(out)
    if resume and init is not None:
        raise ConfigError("--resume and --init exclude each other (resume continues the run at the output path)")
    train_views, val_views = split_views(data_dirs)
    if not train_views:
        raise InputFileError(data_dirs[0], "no training views (all were held out for validation)")
    check_view_sizes(train_views + val_views)
    device = torch.device("cuda" if torch.cuda.is_available() else "cpu")
    state = None
    if resume:
        stored = load_checkpoint(out)
        if stored.training is None:
            raise InputFileError(out, "holds no training state to resume (an inference-only checkpoint)")
        state = stored.training
        config = dataclasses.replace(TrainConfig.from_dict(state["config"]), steps=config.steps)
    torch.manual_seed(config.seed)
    if init is not None:  # fine-tuning keeps the network of the checkpoint it starts from
        source = load_checkpoint(init)
        net = _network_from_init(source, init, config.net.segmentation_channels)
        config = dataclasses.replace(config, net=net.config)
    elif state is not None:
        net = build_network(stored, out)
    else:
        net = NocsNet(config.net)
    net.to(device).train()
    optimiser = torch.optim.AdamW(net.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    step, history, loss_ema = 0, [], float("nan")
    if state is not None:
        optimiser.load_state_dict(state["optimizer"])
        step, history, loss_ema = int(state["step"]), list(state["history"]), float(state["loss_ema"])
        if state.get("n_train_views") != len(train_views):
            log.warning("resuming on %d training views; the run began on %d", len(train_views), state.get("n_train_views"))
    stop = config.steps if max_steps_this_run is None else min(config.steps, step + max_steps_this_run)
    train_set = NocsViews(train_views, config.net, augment=True, seed=config.seed)
    val_set = NocsViews(val_views[: config.val_views], config.net, augment=False)
    train_loader = _loader(train_set, StepSampler(len(train_set), config.batch_size, config.seed, step, stop),
                           config.workers)
    val_loader = torch.utils.data.DataLoader(val_set, batch_size=config.batch_size, collate_fn=collate,
                                             num_workers=0)
    info = {"data": [str(d) for d in data_dirs], "n_train_views": len(train_views), "n_val_views": len(val_set)}
    last_val = next((h for h in reversed(history) if "val_l1" in h), {})
    start_time = time.perf_counter()
    wall_before = float(state.get("wall_s", 0.0)) if state is not None else 0.0

    def save():
        training = {"config": config.to_dict(), "optimizer": optimiser.state_dict(), "step": step,
                    "history": history, "loss_ema": loss_ema, "n_train_views": len(train_views),
                    "wall_s": wall_before + time.perf_counter() - start_time}
        ckpt_info = {**info, "steps": step, "val": {k: v for k, v in last_val.items() if k != "step"},
                     "device": device.type}
        save_checkpoint(out, Checkpoint(net=config.net, weights={k: v.detach().cpu() for k, v in net.state_dict().items()},
                                        info=ckpt_info, training=training))
        write_output_file(out.with_suffix(".json"), json.dumps({"config": config.to_dict(), "info": ckpt_info,
                                                                "history": history}, indent=1))
        plot_curves(history, out.with_suffix(".png"))

    for batch in train_loader:
        if isinstance(batch, UnreadableView):
            raise InputFileError(batch.path, batch.problem)
        for group in optimiser.param_groups:
            group["lr"] = learning_rate(config, step)
        batch = batch.to(device)
        output, segmentation = _forward_all(net, batch)
        if output is None and segmentation is None:
            step += 1
            continue
        loss = per_instance_loss(net, output, batch).mean() if output is not None else 0.0
        if segmentation is not None:
            loss = loss + config.segmentation_weight * segmentation_loss(segmentation, batch)
        optimiser.zero_grad(set_to_none=True)
        loss.backward()
        optimiser.step()
        step += 1
        value = float(loss.detach())
        loss_ema = value if math.isnan(loss_ema) else EMA_DECAY * loss_ema + (1 - EMA_DECAY) * value
        if step % 50 == 0:
            history.append({"step": step, "loss": loss_ema, "lr": learning_rate(config, step - 1)})
        if (step % config.val_every == 0 or step == config.steps) and len(val_set):
            scores = validate(net, val_loader, device)
            last_val = {"step": step, **{f"val_{k}": v for k, v in scores.items()}}
            history.append(last_val)
            log.info("step %d: loss %.4f, validation L1 %.4f%s", step, loss_ema, scores["l1"],
                     f", segmentation mIoU {scores['seg_miou']:.3f} (foreground IoU {scores['seg_fg_iou']:.3f})"
                     if "seg_miou" in scores else "")
        if step % config.checkpoint_every == 0 or step == stop:
            save()
        if progress is not None:
            progress(step, config.steps, loss_ema, last_val.get("val_l1", float("nan")))
    if step < stop or not out.exists():
        save()
    return TrainSummary(steps=step, loss=loss_ema, val={k: v for k, v in last_val.items() if k != "step"},
                        wall_s=time.perf_counter() - start_time, checkpoint=out, curves=out.with_suffix(".png"))


def _compact(value):
    """Optimiser moments in bfloat16 (fp32's exponent range, so no second moment underflows to
    zero; 8 significant bits, well within what resuming needs); everything else as it is."""
    if isinstance(value, torch.Tensor) and value.is_floating_point() and value.dim() > 0:
        return value.to(torch.bfloat16)
    if isinstance(value, dict):
        return {k: _compact(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_compact(v) for v in value]
    return value


def ship_checkpoint(source: str | Path, dest: str | Path, scores: dict | None = None) -> None:
    """The file that ships with the package: the weights in full, the training state with its
    optimiser moments in bfloat16 (a run resumes from it on a fresh machine: ``mvrope train
    --resume`` after copying it to the output path), and ``scores`` in its info. About 2/3 of the
    size of a training checkpoint."""
    ckpt = load_checkpoint(source)
    info = {**ckpt.info, **({"scores": scores} if scores else {})}
    training = None
    if ckpt.training is not None:
        training = {**ckpt.training, "optimizer": _compact(ckpt.training["optimizer"])}
        info["train_config"] = ckpt.training["config"]
    save_checkpoint(dest, Checkpoint(net=ckpt.net, weights=ckpt.weights, info=info, training=training))
