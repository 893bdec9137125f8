"""The symmetry-aware, masked NOCS loss (MV-ROPE's SymmetricMaskedL1Loss; NOCS's symmetric loss).

For an instance whose shape is symmetric about its canonical y axis (bottle, bowl, can; a mug whose
handle does not show) every rotation of its NOCS target about y is as right as the target itself,
so the loss is the minimum over ``n_rotations`` such rotations of the target (NOCS rotates the
target, MV-ROPE the prediction: the same minimum for L1; rotating the target also serves the
binned loss). Other instances compare with the target as it is. Only pixels of the instance's own
mask count. Coordinates: NOCS in [0, 1], rotated about the box centre (0.5, ., 0.5).
"""

from __future__ import annotations

import math

import torch
from torch.nn import functional as F

SYMMETRY_ROTATIONS = 36
"""Rotations of a symmetric target about y (10 deg apart: a network output is at most 5 deg from one
of them; NOCS used 6, MV-ROPE 20)."""


def rotations_about_y(target: torch.Tensor, n_rotations: int) -> torch.Tensor:
    """(N, 3, S, S) NOCS targets -> (R, N, 3, S, S): each turned about the canonical y axis by
    2 pi k / R, k = 0..R-1 (k = 0 is the target itself)."""
    angles = torch.arange(n_rotations, dtype=target.dtype, device=target.device) * (2 * math.pi / n_rotations)
    c, s = torch.cos(angles).view(-1, 1, 1, 1), torch.sin(angles).view(-1, 1, 1, 1)
    x, y, z = target[:, 0] - 0.5, target[:, 1], target[:, 2] - 0.5
    xr = c * x + s * z + 0.5
    zr = -s * x + c * z + 0.5
    return torch.stack([xr, y.expand_as(xr), zr], dim=2)


def _per_instance(per_pixel: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """(..., N, S, S) per-pixel loss, (N, S, S) mask -> (..., N) mean over the mask's pixels."""
    return (per_pixel * mask).sum((-1, -2)) / mask.sum((-1, -2)).clamp_min(1.0)


def _targets(target: torch.Tensor, symmetric: torch.Tensor, n_rotations: int) -> torch.Tensor:
    """(R, N, 3, S, S) candidate targets: rotations for symmetric instances, the target repeated
    for the others (so that the minimum over R is the plain loss)."""
    rotated = rotations_about_y(target, n_rotations)
    return torch.where(symmetric.view(1, -1, 1, 1, 1), rotated, target.unsqueeze(0).expand_as(rotated))


def symmetric_l1_loss(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor, symmetric: torch.Tensor,
                      n_rotations: int = SYMMETRY_ROTATIONS) -> torch.Tensor:
    """(N,) masked mean |pred - target| over x, y, z (NOCS units), the minimum over rotations of
    the target about y for ``symmetric`` instances. pred, target : (N, 3, S, S); mask : (N, S, S)
    float; symmetric : (N,) bool."""
    candidates = _targets(target, symmetric, n_rotations)
    per_pixel = (pred.unsqueeze(0) - candidates).abs().mean(2)  # (R, N, S, S)
    return _per_instance(per_pixel, mask).min(0).values


def _bin_log_likelihood(log_probs: torch.Tensor, values: torch.Tensor) -> torch.Tensor:
    """log p of the bins of ``values`` (R, N, S, S) in [0, 1] under one coordinate's (N, B, S, S)
    log-probabilities -> (R, N, S, S). Indexed, not gathered from an R-fold expansion: its
    gradient is the size of ``log_probs``, not R times it."""
    n, n_bins = log_probs.shape[:2]
    bins = (values * n_bins).long().clamp(0, n_bins - 1)
    flat = log_probs.permute(0, 2, 3, 1).reshape(-1, n_bins)  # (N * S * S, B)
    rows = torch.arange(flat.shape[0], device=flat.device)
    return flat[rows, bins.reshape(bins.shape[0], -1)].view(bins.shape)


def symmetric_bin_loss(logits: torch.Tensor, target: torch.Tensor, mask: torch.Tensor, symmetric: torch.Tensor,
                       n_rotations: int = SYMMETRY_ROTATIONS) -> torch.Tensor:
    """(N,) masked mean cross-entropy of binned coordinates (logits (N, 3, B, S, S)), the
    minimum over rotations of the target about y for ``symmetric`` instances (y does not turn)."""
    candidates = _targets(target, symmetric, n_rotations)  # (R, N, 3, S, S)
    log_probs = F.log_softmax(logits, dim=2)
    per_pixel = -(_bin_log_likelihood(log_probs[:, 0], candidates[:, :, 0])
                  + _bin_log_likelihood(log_probs[:, 1], target[None, :, 1])
                  + _bin_log_likelihood(log_probs[:, 2], candidates[:, :, 2])) / 3  # (R, N, S, S)
    return _per_instance(per_pixel, mask).min(0).values
