"""The robot bundle (docs/design.md, "Formats: robot bundle"): what mapping needs, without torch.

``<bundle>/``
- ``model.onnx``: input ``pixel_values`` float32 (B, 3, H, W) normalised; outputs ``logits``
  (B, K, H, W) and ``features`` (B, C, H/s, W/s); dynamic batch;
- ``weights.safetensors``: the network's weights as its library's ``save_pretrained`` writes
  them (with ``metadata.json``'s ``model_config`` as ``config.json`` it is a checkpoint again);
- ``classifier.safetensors``: ``weight`` (K, C) and ``bias`` (K,) of the 1x1 classifier;
- ``model.int8.onnx`` (optional, ``deploy.quantize``): the same interface, statically quantized
  to INT8;
- ``metadata.json``: classes {names, palette}, mean, std, input_size [H, W], feature_dim,
  feature_stride, source_checkpoint, versions, onnx_max_abs_diff, plus model (registry name),
  model_config, onnx {opset, inputs, outputs, argmax_agreement, tolerance}, files {float32,
  int8: the network file of each precision} and, with an INT8 model, int8 {file, quantization,
  calibration, parity}.
"""

from __future__ import annotations

import json
import os
import platform
import shutil
import subprocess
import tempfile
from collections.abc import Sequence
from importlib import metadata as importlib_metadata
from pathlib import Path

import torch
from safetensors.torch import save_file

from core.io import atomic_path, write_json
from deploy.fold import fold_for_export
from deploy.formats import (
    INPUT_NAME,
    ONNX_OPSET,
    OUTPUT_NAMES,
    example_inputs,
    export_onnx,
    exportable,
    verify_onnx,
)
from deploy.quantize import CALIBRATION_SPLIT, ImageCalibrationReader, Int8Plan, parity, quantize_model
from deploy.runtime import CLASSIFIER_FILE, INT8_FILE, METADATA_FILE, ONNX_FILE, WEIGHTS_FILE
from models.registry import SegmentationModel

_VERSIONED = ("torch", "transformers", "segmentation-models-pytorch", "onnx", "onnxruntime", "safetensors",
              "numpy")


def software_versions() -> dict[str, str]:
    """Versions of the libraries an export depends on, Python and the project's git commit."""
    versions = {"python": platform.python_version()}
    for package in _VERSIONED:
        try:
            versions[package] = importlib_metadata.version(package)
        except importlib_metadata.PackageNotFoundError:
            continue
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5,
                                cwd=Path(__file__).resolve().parent)
        if commit.returncode == 0:
            versions["project_commit"] = commit.stdout.strip()
    except (OSError, subprocess.SubprocessError):
        pass
    return versions


def _feature_geometry(model: SegmentationModel, input_size: Sequence[int]) -> tuple[int, int]:
    """(channels, stride) of the model's feature map at ``input_size``."""
    with torch.no_grad():
        features = exportable(model)(example_inputs(1, input_size))[1]
    return int(features.shape[1]), int(round(int(input_size[0]) / features.shape[2]))


def _library_files(model: SegmentationModel, folder: Path) -> dict:
    """Write the library's ``model.safetensors`` as the bundle weights; return its ``config.json``."""
    with tempfile.TemporaryDirectory(dir=folder) as tmp:
        model.save_pretrained(tmp)
        weights = Path(tmp) / "model.safetensors"
        if not weights.is_file():
            raise FileNotFoundError(f"{model.name}: save_pretrained wrote no single model.safetensors")
        shutil.move(weights, folder / WEIGHTS_FILE)
        return json.loads((Path(tmp) / "config.json").read_text())


def _write_int8(folder: Path, plan: Int8Plan, size: list[int], mean: Sequence[float],
                std: Sequence[float]) -> dict:
    """``model.int8.onnx`` beside ``model.onnx`` in ``folder``, and its metadata entry."""
    reader = ImageCalibrationReader([s.image for s in plan.calibration], size, mean, std)
    print(f"INT8: calibrating on {len(reader)} {CALIBRATION_SPLIT} images of {plan.root}", flush=True)
    quantization = quantize_model(folder / ONNX_FILE, folder / INT8_FILE, reader, plan.config)
    split = plan.config.parity_split
    print(f"INT8: scoring float32 and INT8 on {len(plan.parity)} {split} images", flush=True)
    figures = parity(folder / ONNX_FILE, folder / INT8_FILE, plan.parity, plan.classes, size, mean, std)
    return {"file": INT8_FILE, "quantization": quantization,
            "calibration": {"dataset": str(plan.root), "split": CALIBRATION_SPLIT,
                            "images": len(plan.calibration), "names": [s.name for s in plan.calibration]},
            "parity": {"dataset": str(plan.root), "split": split, "input_size": size, **figures}}


def write_bundle(
    model: SegmentationModel,
    checkpoint_metadata: dict,
    bundle_dir: str | os.PathLike,
    source_checkpoint: str | os.PathLike,
    input_size: Sequence[int] | None = None,
    opset: int = ONNX_OPSET,
    exporter: str = "auto",
    tolerance: float = 1e-3,
    fold_decoder: bool = True,
    int8: Int8Plan | None = None,
) -> dict:
    """Export, verify and write the bundle atomically; returns its metadata.

    With ``fold_decoder`` a SegFormer is exported in its folded form (deploy.fold), and the
    ONNX model is verified against the unchanged network. With ``int8`` (``deploy.quantize.plan_int8``)
    the bundle also gets ``model.int8.onnx``, calibrated on the plan's training images, and its
    parity with the float model on the plan's test images.

    Raises ``deploy.formats.ExportVerificationError`` (and leaves any previous bundle in place)
    when ONNX Runtime disagrees with PyTorch by more than ``tolerance``.
    """
    model = model.eval()
    size = [int(v) for v in (input_size or checkpoint_metadata["input_size"])]
    feature_dim, feature_stride = _feature_geometry(model, size)
    weight, bias = model.classifier_parameters()
    with atomic_path(bundle_dir) as tmp:
        tmp.mkdir()
        exported = fold_for_export(model) if fold_decoder else model
        used = export_onnx(exported, tmp / ONNX_FILE, size, opset=opset, exporter=exporter)
        check = verify_onnx(model, tmp / ONNX_FILE, size, tolerance=tolerance)
        model_config = _library_files(model, tmp)
        save_file({"weight": weight.detach().float().contiguous().cpu(),
                   "bias": bias.detach().float().contiguous().cpu()}, str(tmp / CLASSIFIER_FILE))
        metadata = {
            "model": model.name,
            "classes": checkpoint_metadata["classes"],
            "mean": list(checkpoint_metadata["mean"]),
            "std": list(checkpoint_metadata["std"]),
            "input_size": size,
            "feature_dim": feature_dim,
            "feature_stride": feature_stride,
            "source_checkpoint": str(Path(source_checkpoint).resolve()),
            "versions": software_versions(),
            "onnx_max_abs_diff": check["max_abs_diff"],
            "onnx": {"opset": opset, "exporter": used,
                     "folded_decoder": exported is not model,
                     "inputs": [INPUT_NAME], "outputs": list(OUTPUT_NAMES),
                     "argmax_agreement": check["argmax_agreement"], "tolerance": tolerance,
                     "verified_batch_sizes": check["batch_sizes"]},
            "model_config": model_config,
            "files": {"float32": ONNX_FILE},
        }
        if int8 is not None:
            metadata["files"]["int8"] = INT8_FILE
            metadata["int8"] = _write_int8(tmp, int8, size, metadata["mean"], metadata["std"])
        write_json(tmp / METADATA_FILE, metadata)
        for path in tmp.iterdir():
            path.chmod(0o644)  # safetensors writes owner-only files; a bundle is copied to robots
    return metadata
