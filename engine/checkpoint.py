"""Checkpoint folders: the library's own ``from_pretrained`` files plus our metadata.

A checkpoint folder (``<run>/checkpoints/best/`` or ``.../last/``) holds

- ``config.json`` + ``model.safetensors``: written by the network's ``save_pretrained``, so
  ``SegformerForSemanticSegmentation.from_pretrained(folder)`` loads it without our code;
- ``greenhouse.json``: our metadata {model (registry name), classes {names, palette}, mean,
  std, input_size [H, W], step, metrics (validation), config (training config)};
- ``training_state.pt`` (``last/`` only): what ``resume=true`` needs beyond the weights
  (optimizer, scheduler, step, best score, RNG states, AMP scaler). It holds tensors and plain
  containers only and is read with ``torch.load(weights_only=True)``: no arbitrary unpickling.

Every folder is written to a temporary folder and swapped in with one rename (core.io), so a
run killed mid-save leaves the previous checkpoint intact.
"""

from __future__ import annotations

import os
import zipfile
from pathlib import Path
from typing import Any

import torch
from torch import nn

from core.io import atomic_path, read_json, write_json
from models.registry import SegmentationModel, model_class

METADATA_FILE = "greenhouse.json"
TRAINING_STATE_FILE = "training_state.pt"
DEFAULT_RUN_DIR = "outputs/train/segformer_b0"


def unwrap(model: nn.Module) -> SegmentationModel:
    """The SegmentationModel inside a DistributedDataParallel (or compiled) wrapper."""
    while hasattr(model, "module"):
        model = model.module
    return model  # type: ignore[return-value]


def save_checkpoint(
    folder: str | os.PathLike,
    model: nn.Module,
    metadata: dict[str, Any],
    training_state: dict[str, Any] | None = None,
) -> Path:
    """Write ``folder`` atomically: the model's own files, ``greenhouse.json`` and, if given,
    the resumable ``training_state.pt``. ``metadata["model"]`` defaults to the registry name."""
    net = unwrap(model)
    metadata = {"model": net.name, **metadata}
    folder = Path(folder)
    with atomic_path(folder) as tmp:
        tmp.mkdir()
        net.save_pretrained(tmp)
        write_json(tmp / METADATA_FILE, metadata)
        if training_state is not None:
            torch.save(training_state, tmp / TRAINING_STATE_FILE)
    return folder


def read_metadata(folder: str | os.PathLike) -> dict[str, Any]:
    """``greenhouse.json`` of a checkpoint folder (error naming the file when missing)."""
    return read_json(Path(folder) / METADATA_FILE)


def load_checkpoint(
    folder: str | os.PathLike, device: str | torch.device = "cpu"
) -> tuple[SegmentationModel, dict]:
    """The model of a checkpoint folder in eval mode on ``device``, and its metadata."""
    metadata = read_metadata(folder)
    model = model_class(metadata["model"]).from_pretrained(folder)
    return model.to(device).eval(), metadata


def load_training_state(folder: str | os.PathLike) -> dict[str, Any]:
    """The resumable state saved beside ``last/``'s weights (tensors and containers only)."""
    path = Path(folder) / TRAINING_STATE_FILE
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no training state to resume from")
    if not zipfile.is_zipfile(path):  # torch.save writes a zip archive
        raise ValueError(f"{path}: cannot be read as a training state (not a file torch.save wrote: "
                         "truncated or overwritten?)")
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # a damaged archive or one holding other objects
        reason = " ".join(str(err).split())[:160]
        raise ValueError(f"{path}: cannot be read as a training state ({reason})") from None


def latest_checkpoint(run_dir: str | os.PathLike = DEFAULT_RUN_DIR) -> Path:
    """``<run_dir>/checkpoints/best`` if present, else ``.../last``; a clear error if neither."""
    root = Path(run_dir) / "checkpoints"
    for name in ("best", "last"):
        if (root / name / METADATA_FILE).is_file():
            return root / name
    raise FileNotFoundError(f"{root}: no checkpoint (best/ or last/); train one first with `python train.py`")


def resolve_checkpoint(checkpoint: str | None, run_dir: str) -> Path:
    """A checkpoint folder from ``checkpoint`` (a checkpoint or a run folder) or the latest of ``run_dir``."""
    if checkpoint is None:
        return latest_checkpoint(run_dir)
    path = Path(checkpoint)
    if (path / "checkpoints").is_dir():
        return latest_checkpoint(path)
    if not path.is_dir():
        raise FileNotFoundError(f"checkpoint: {path} is not a folder (give a checkpoint folder such as "
                                f"{DEFAULT_RUN_DIR}/checkpoints/best, or a run folder)")
    return path
