"""NOCS predictor checkpoints: one torch file with the network config, the weights and, for a run
that can resume, the training state.

Files are read with ``torch.load(weights_only=True)``, which refuses anything but tensors and
plain containers, so a checkpoint from elsewhere cannot run code. A missing, truncated or foreign
file, or weights that do not fit the config, is an :class:`InputFileError` naming the file.
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import torch

from mvrope.errors import InputFileError
from mvrope.io.atomic import write_output_file
from mvrope.objects.nocs_net import NocsNet, NocsNetConfig

FORMAT = "mvrope-nocs-predictor/1"
SHIPPED_CHECKPOINT = "nocs_predictor.pt"
"""The checkpoint in the package (mvrope/objects/weights/), loaded when no other is named."""


def shipped_checkpoint_path() -> Path:
    return Path(str(resources.files("mvrope.objects") / "weights" / SHIPPED_CHECKPOINT))


@dataclass(frozen=True)
class Checkpoint:
    """net : the network's config; weights : its state dict; info : how it was made (data, steps,
    scores; plain values); training : optimiser, schedule, step and history of a resumable run,
    None in an inference-only file."""

    net: NocsNetConfig
    weights: dict
    info: dict
    training: dict | None = None


def save_checkpoint(path: str | Path, checkpoint: Checkpoint) -> None:
    """Write atomically (the file is complete at ``path`` or not there at all)."""
    buffer = io.BytesIO()
    torch.save({"format": FORMAT, "net": checkpoint.net.to_dict(), "weights": checkpoint.weights,
                "info": checkpoint.info, "training": checkpoint.training}, buffer)
    write_output_file(path, buffer.getvalue())


def load_checkpoint(path: str | Path) -> Checkpoint:
    path = Path(path)
    if not path.is_file():
        raise InputFileError(path, "checkpoint not found")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # truncated zip, foreign pickle, refused class: many exception types
        detail = " ".join(str(exc).split())[:160]
        raise InputFileError(path, f"not a readable checkpoint ({type(exc).__name__}: {detail})") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        found = data.get("format") if isinstance(data, dict) else type(data).__name__
        raise InputFileError(path, f"not an MV-ROPE NOCS predictor checkpoint (format {found!r}, expected {FORMAT!r})")
    try:
        net = NocsNetConfig.from_dict(data["net"])
    except (TypeError, ValueError, KeyError) as exc:
        raise InputFileError(path, f"bad network config: {exc}") from None
    weights = data.get("weights")
    if not isinstance(weights, dict):
        raise InputFileError(path, "no weights")
    return Checkpoint(net=net, weights=weights, info=dict(data.get("info") or {}), training=data.get("training"))


def build_network(checkpoint: Checkpoint, path: str | Path) -> NocsNet:
    """The network of a checkpoint with its weights; weights that do not fit are an error naming
    ``path``."""
    net = NocsNet(checkpoint.net)
    try:
        net.load_state_dict(checkpoint.weights, strict=True)
    except RuntimeError as exc:
        first = " ".join(str(exc).split())[:200]
        raise InputFileError(path, f"weights do not fit the network config ({first})") from None
    return net
