"""The MV-ROPE NOCS predictor network (paper Sec. III-B.2, ../shared/reference/nocs-predictor-brief.md).

A U-Net-style encoder without its last two up-sampling blocks gives a feature map at 1/4 of the
input resolution; each instance's box is cropped from it and resampled to ``roi_size`` x ``roi_size``
(:mod:`mvrope.objects.roi_crop`, bilinear: the paper's 4x bilinear up-sampling followed by the crop,
without forming the full-resolution map); three separate five-layer convolutional heads give x, y
and z, one output set per category (the instance's class picks its own).

Two output kinds: ``n_bins == 0`` regresses each coordinate in [0, 1] (sigmoid, as MV-ROPE);
``n_bins > 0`` classifies it into ``n_bins`` bins (as NOCS: 32). Widths and input size are sized
for a 2-core CPU (``benchmarks/bench_nocs_predictor.py``). Frames: image pixels (OpenCV), NOCS
coordinates in [0, 1] (canonical + 0.5).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import torch
from torch import nn
from torch.nn import functional as F

from mvrope.types import CATEGORIES


@dataclass(frozen=True)
class NocsNetConfig:
    """input_height, input_width : network input (px; the image is resized to it);
    base_channels : width of the encoder's first level (doubled at each of 4 down-samplings);
    head_channels : width of the x, y, z heads; roi_size : ROI crop side (px of the crop);
    n_bins : 0 = regression, else bins per coordinate; mask_channel : give the heads the instance's
    cropped mask as one more input channel (tells the instance apart from others in its box);
    segmentation_channels : width of the instance-segmentation head (0 = none; see
    :class:`SegmentationHead`)."""

    input_height: int = 240
    input_width: int = 320
    base_channels: int = 16
    head_channels: int = 32
    roi_size: int = 32
    n_bins: int = 32
    mask_channel: bool = True
    segmentation_channels: int = 0

    def __post_init__(self):
        if self.input_height % 16 or self.input_width % 16:
            raise ValueError(f"input size must be a multiple of 16, got {self.input_width}x{self.input_height}")
        for name in ("base_channels", "head_channels", "roi_size"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1")
        if self.segmentation_channels < 0:
            raise ValueError(f"segmentation_channels must be >= 0, got {self.segmentation_channels}")
        if self.n_bins < 0 or self.n_bins == 1:
            raise ValueError(f"n_bins must be 0 (regression) or >= 2, got {self.n_bins}")

    @property
    def feature_channels(self) -> int:
        return 4 * self.base_channels

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "NocsNetConfig":
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise ValueError(f"unknown network keys {sorted(unknown)}")
        return cls(**d)


class DoubleConv(nn.Sequential):
    """2 x [conv3x3 (no bias) -> BatchNorm -> LeakyReLU], as the authors' U-Net blocks."""

    def __init__(self, c_in: int, c_out: int):
        super().__init__(
            nn.Conv2d(c_in, c_out, 3, padding=1, bias=False), nn.BatchNorm2d(c_out), nn.LeakyReLU(0.01, inplace=True),
            nn.Conv2d(c_out, c_out, 3, padding=1, bias=False), nn.BatchNorm2d(c_out), nn.LeakyReLU(0.01, inplace=True))


class Down(nn.Sequential):
    def __init__(self, c_in: int, c_out: int):
        super().__init__(nn.MaxPool2d(2), DoubleConv(c_in, c_out))


class Up(nn.Module):
    """Transposed-convolution up-sampling, concatenation with the skip, DoubleConv."""

    def __init__(self, c_in: int, c_out: int):
        super().__init__()
        self.up = nn.ConvTranspose2d(c_in, c_in // 2, kernel_size=2, stride=2)
        self.conv = DoubleConv(c_in // 2 + c_out, c_out)

    def forward(self, x: torch.Tensor, skip: torch.Tensor) -> torch.Tensor:
        return self.conv(torch.cat([skip, self.up(x)], dim=1))


class UNetEncoder(nn.Module):
    """Input (B, 3, H, W) normalised RGB -> (B, 4 * base, H / 4, W / 4) features.

    Levels: full, 1/2, 1/4, 1/8, 1/16; up-sampling back to 1/8 and 1/4 only (the paper drops the
    last two up-sampling blocks and the output convolution)."""

    def __init__(self, base: int):
        super().__init__()
        c = [base, 2 * base, 4 * base, 8 * base, 16 * base]
        self.inc = DoubleConv(3, c[0])
        self.down1, self.down2 = Down(c[0], c[1]), Down(c[1], c[2])
        self.down3, self.down4 = Down(c[2], c[3]), Down(c[3], c[4])
        self.up1, self.up2 = Up(c[4], c[3]), Up(c[3], c[2])

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.forward_with_skip(x)[0]

    def forward_with_skip(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(features at 1/4, the 1/2-resolution level (B, 2 * base, H / 2, W / 2))."""
        x2 = self.down1(self.inc(x))
        x3 = self.down2(x2)
        x4 = self.down3(x3)
        return self.up2(self.up1(self.down4(x4), x4), x3), x2


class CoordinateHead(nn.Sequential):
    """Five layers: 4 x [conv3x3 -> BatchNorm -> ReLU], then a 1x1 convolution to
    ``n_categories * n_out`` channels (one output set per category)."""

    def __init__(self, c_in: int, width: int, n_out: int, n_categories: int = len(CATEGORIES)):
        layers: list[nn.Module] = []
        for i in range(4):
            layers += [nn.Conv2d(c_in if i == 0 else width, width, 3, padding=1, bias=False),
                       nn.BatchNorm2d(width), nn.ReLU(inplace=True)]
        layers.append(nn.Conv2d(width, n_categories * n_out, 1))
        super().__init__(*layers)


SEGMENTATION_OUTPUTS = 1 + len(CATEGORIES) + 1
"""Channels of the segmentation head: background and the six categories (softmax), then one
instance-contour logit (sigmoid)."""


class SegmentationHead(nn.Module):
    """Per-pixel class and instance contour at 1/2 of the network input (1/4 of a 640 x 480 image).

    One up-sampling block of the U-Net (the first of the two the NOCS path drops): the 1/4 features
    transposed-convolved to 1/2, joined with the encoder's 1/2 level, a DoubleConv, a 1x1 to
    :data:`SEGMENTATION_OUTPUTS` channels. Instances are the connected regions of one class once the
    contour pixels are taken out (:mod:`mvrope.objects.instance_segmenter`)."""

    def __init__(self, c_features: int, c_skip: int, width: int):
        super().__init__()
        self.up = nn.ConvTranspose2d(c_features, width, kernel_size=2, stride=2)
        self.conv = DoubleConv(width + c_skip, width)
        self.out = nn.Conv2d(width, SEGMENTATION_OUTPUTS, 1)

    def forward(self, features: torch.Tensor, skip: torch.Tensor) -> torch.Tensor:
        return self.out(self.conv(torch.cat([skip, self.up(features)], dim=1)))


IMAGE_MEAN = (0.485, 0.456, 0.406)
IMAGE_STD = (0.229, 0.224, 0.225)
"""Per-channel RGB normalisation of the input (ImageNet statistics, as the authors' code)."""


class NocsNet(nn.Module):
    """Image and ROIs in, per-ROI NOCS out.

    forward(image, grids, batch_index, roi_masks, class_ids):
      image : (B, 3, H, W) float RGB in [0, 1] at the config's input size
      grids : (N, S, S, 2) sampling grids of the ROIs in grid_sample's normalised image
          coordinates (:func:`mvrope.objects.roi_crop.roi_grids`); batch_index : (N,) long, which
          image each ROI is in; roi_masks : (N, 1, S, S) float, the instance's mask on the grid
      class_ids : (N,) long NOCS class ids (1..6)
    returns (N, 3, S, S) NOCS in [0, 1] (regression) or (N, 3, n_bins, S, S) logits (bins).
    """

    def __init__(self, config: NocsNetConfig):
        super().__init__()
        self.config = config
        self.encoder = UNetEncoder(config.base_channels)
        c_in = config.feature_channels + int(config.mask_channel)
        n_out = max(config.n_bins, 1)
        self.heads = nn.ModuleList([CoordinateHead(c_in, config.head_channels, n_out) for _ in range(3)])
        if config.segmentation_channels:
            self.segmentation = SegmentationHead(config.feature_channels, 2 * config.base_channels,
                                                 config.segmentation_channels)
        self.register_buffer("mean", torch.tensor(IMAGE_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGE_STD).view(1, 3, 1, 1), persistent=False)

    def features(self, image: torch.Tensor) -> torch.Tensor:
        return self.encoder((image - self.mean) / self.std)

    def features_and_segmentation(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(features (B, C, H / 4, W / 4), segmentation logits (B, SEGMENTATION_OUTPUTS, H / 2, W / 2))
        from one encoder pass; the network must have a segmentation head."""
        if not self.config.segmentation_channels:
            raise ValueError("this network has no segmentation head (segmentation_channels = 0)")
        features, skip = self.encoder.forward_with_skip((image - self.mean) / self.std)
        return features, self.segmentation(features, skip)

    def heads_forward(self, features: torch.Tensor, grids: torch.Tensor, batch_index: torch.Tensor,
                      roi_masks: torch.Tensor, class_ids: torch.Tensor) -> torch.Tensor:
        n = grids.shape[0]
        s = self.config.roi_size
        rois = F.grid_sample(features[batch_index], grids, mode="bilinear", padding_mode="border",
                             align_corners=False)
        if self.config.mask_channel:
            rois = torch.cat([rois, roi_masks], dim=1)
        n_out = max(self.config.n_bins, 1)
        pick = (class_ids - 1).view(n, 1, 1, 1, 1).expand(n, 1, n_out, s, s)
        outputs = []
        for head in self.heads:
            per_category = head(rois).view(n, len(CATEGORIES), n_out, s, s)
            outputs.append(per_category.gather(1, pick)[:, 0])  # (N, n_out, S, S)
        out = torch.stack(outputs, dim=1)  # (N, 3, n_out, S, S)
        if self.config.n_bins == 0:
            return torch.sigmoid(out[:, :, 0])
        return out

    def forward(self, image, grids, batch_index, roi_masks, class_ids):
        return self.heads_forward(self.features(image), grids, batch_index, roi_masks, class_ids)


def decode_bins(logits: torch.Tensor) -> torch.Tensor:
    """(N, 3, B, S, S) bin logits -> (N, 3, S, S) NOCS in [0, 1]: the most likely bin, refined by
    the probability-weighted mean of it and its two neighbours (sub-bin precision without the bias
    of a full expectation over a two-peaked distribution)."""
    n_bins = logits.shape[2]
    probs = logits.softmax(dim=2)
    best = probs.argmax(dim=2, keepdim=True)
    window = best + torch.arange(-1, 2, device=logits.device).view(1, 1, 3, 1, 1)
    inside = (window >= 0) & (window < n_bins)
    window = window.clamp(0, n_bins - 1)
    weights = probs.gather(2, window) * inside
    centres = (window.to(probs.dtype) + 0.5) / n_bins
    return (weights * centres).sum(2) / weights.sum(2).clamp_min(1e-12)
