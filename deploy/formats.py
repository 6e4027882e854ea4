"""ONNX and TorchScript export of a segmentation network, each verified against PyTorch.

Both formats give two outputs, ``logits`` (B, K, H, W) at the input size and ``features``
(B, C, H/s, W/s), the fused map the classifier reads (docs/design.md, "Formats: segmentation
model outputs": the mapping stage reuses that classifier). The batch dimension is dynamic. A
verification runs the exported model and the PyTorch model on the same seeded inputs, at batch
sizes other than the one traced, and raises
``ExportVerificationError`` when the largest absolute difference exceeds the tolerance:
SegFormer exports have been reported to lose accuracy silently, so no export is trusted unchecked.
"""

from __future__ import annotations

import contextlib
import logging
import os
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

import numpy as np
import torch
from torch import nn

from models.registry import SegmentationModel

OUTPUT_NAMES = ("logits", "features")
INPUT_NAME = "pixel_values"


class ExportVerificationError(RuntimeError):
    """An exported model disagrees with PyTorch beyond the tolerance."""


class LogitsAndFeatures(nn.Module):
    """``model`` with a plain ``(logits, features)`` tuple output, as exporters need."""

    def __init__(self, model: SegmentationModel) -> None:
        super().__init__()
        self.model = model

    def forward(self, pixel_values: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        out = self.model(pixel_values)
        if out.features is None:
            name = self.model.name or type(self.model).__name__
            raise ValueError(f"{name} returns no features; the export needs a network with a separable 1x1 "
                             "classifier (segformer_b0, deeplabv3plus, swin_upernet)")
        return out.logits, out.features


def example_inputs(batch: int, input_size: Sequence[int], seed: int = 0) -> torch.Tensor:
    """Seeded standard-normal ``(batch, 3, H, W)`` inputs (the scale of normalised images)."""
    generator = torch.Generator().manual_seed(seed)
    return torch.randn(batch, 3, int(input_size[0]), int(input_size[1]), generator=generator)


def exportable(model: SegmentationModel) -> LogitsAndFeatures:
    """``model`` in eval mode behind the ``(logits, features)`` wrapper."""
    # eval() on the wrapper itself: exporters and tracing restore the wrapper's mode afterwards,
    # and a wrapper left in training mode would switch dropout back on in the reference.
    return LogitsAndFeatures(model).eval()


@contextlib.contextmanager
def _quiet_exporter() -> Iterator[None]:
    """Keep the ONNX optimiser's per-initializer INFO lines out of the log (Hydra logs INFO)."""
    loggers = [logging.getLogger(name) for name in ("onnx_ir", "onnxscript", "torch.onnx")]
    levels = [logger.level for logger in loggers]
    for logger in loggers:
        logger.setLevel(logging.WARNING)
    try:
        yield
    finally:
        for logger, level in zip(loggers, levels):
            logger.setLevel(level)


EXPORTERS = ("auto", "torchscript", "dynamo")
# Opset 20 has GELU as one operator (`Gelu`), which the INT8 model keeps in float; at opset 18
# it is five, three of them quantized with conversions between them: +3-9 % INT8 speed
# (docs/experiments/2026-12-25-int8-shapes.md, "Opset 20").
ONNX_OPSET = 20


def export_onnx(
    model: SegmentationModel, path: str | os.PathLike, input_size: Sequence[int],
    opset: int = ONNX_OPSET, exporter: str = "auto",
) -> str:
    """Write ``model`` as ONNX with input ``pixel_values`` and outputs ``logits``, ``features``.

    ``exporter``: ``torchscript`` (torch's TorchScript-based exporter), ``dynamo`` (the
    torch.export-based one torch maintains) or ``auto``: TorchScript-based, whose SegFormer-B0
    graph ran with about a quarter less CPU time in ONNX Runtime here (benchmarks/RESULTS.md),
    and torch.export for networks it cannot capture (Swin's adaptive pooling). Returns the
    exporter used.
    """
    if exporter not in EXPORTERS:
        raise ValueError(f"onnx.exporter: {exporter!r} is not one of {EXPORTERS}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    wrapper = exportable(model)
    # torch.export specialises sizes 0 and 1, so the traced batch must be 2 for a dynamic batch.
    sample = (example_inputs(2, input_size),)
    names = {"input_names": [INPUT_NAME], "output_names": list(OUTPUT_NAMES), "opset_version": opset}
    with torch.no_grad(), _quiet_exporter():
        if exporter in ("auto", "torchscript"):
            try:
                axes = {name: {0: "batch"} for name in (INPUT_NAME, *OUTPUT_NAMES)}
                torch.onnx.export(wrapper, sample, str(path), dynamo=False, dynamic_axes=axes, **names)
                return "torchscript"
            except RuntimeError as err:  # torch.onnx.OnnxExporterError is one
                if exporter == "torchscript":
                    raise
                print(f"TorchScript-based ONNX export failed ({type(err).__name__}); using torch.export")
        batch = torch.export.Dim("batch", min=1, max=1024)
        torch.onnx.export(wrapper, sample, str(path), dynamo=True, dynamic_shapes=({0: batch},),
                          external_data=False, verbose=False, **names)
    return "dynamo"


def export_torchscript(model: SegmentationModel, path: str | os.PathLike, input_size: Sequence[int]) -> Path:
    """Trace ``model`` to a TorchScript archive returning ``(logits, features)``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with torch.no_grad():
        traced = torch.jit.trace(exportable(model), example_inputs(1, input_size), strict=False,
                                 check_trace=False)
    traced.save(str(path))
    return path


def max_abs_diff(reference: Sequence[np.ndarray], candidate: Sequence[np.ndarray]) -> dict[str, float]:
    """Largest absolute difference per output name; a shape mismatch is an error."""
    diffs = {}
    for name, ref, got in zip(OUTPUT_NAMES, reference, candidate):
        if ref.shape != got.shape:
            raise ExportVerificationError(f"{name}: exported shape {got.shape} != PyTorch shape {ref.shape}")
        diffs[name] = float(np.abs(ref.astype(np.float64) - got.astype(np.float64)).max())
    return diffs


def _torch_reference(model: SegmentationModel, inputs: torch.Tensor) -> list[np.ndarray]:
    with torch.no_grad():
        return [t.numpy() for t in exportable(model)(inputs)]


def _check(kind: str, diffs: dict[str, float], tolerance: float) -> None:
    worst = max(diffs.values())
    if not np.isfinite(worst) or worst > tolerance:
        detail = ", ".join(f"{k} {v:.3g}" for k, v in diffs.items())
        raise ExportVerificationError(f"{kind} export disagrees with PyTorch: max |diff| {detail} > "
                                      f"tolerance {tolerance:g}; the exported model is not trustworthy")


def verify_onnx(
    model: SegmentationModel, path: str | os.PathLike, input_size: Sequence[int],
    tolerance: float = 1e-3, batch_sizes: Sequence[int] = (1, 3),
) -> dict:
    """Run ``path`` with ONNX Runtime and ``model`` with PyTorch on the same inputs.

    Returns ``{"max_abs_diff": {logits, features}, "argmax_agreement", "batch_sizes",
    "tolerance"}``; raises ``ExportVerificationError`` beyond ``tolerance``.
    """
    import onnxruntime as ort

    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    return _verify("ONNX", model, lambda x: session.run(list(OUTPUT_NAMES), {INPUT_NAME: x.numpy()}),
                   input_size, tolerance, batch_sizes)


def verify_torchscript(
    model: SegmentationModel, path: str | os.PathLike, input_size: Sequence[int],
    tolerance: float = 1e-4, batch_sizes: Sequence[int] = (1, 3),
) -> dict:
    """Load the TorchScript archive and compare it with ``model`` like ``verify_onnx``."""
    scripted = torch.jit.load(str(path), map_location="cpu")

    def run(x: torch.Tensor) -> list[np.ndarray]:
        with torch.no_grad():
            return [t.numpy() for t in scripted(x)]

    return _verify("TorchScript", model, run, input_size, tolerance, batch_sizes)


def _verify(kind: str, model: SegmentationModel, run: Callable[[torch.Tensor], Sequence[np.ndarray]],
            input_size: Sequence[int], tolerance: float, batch_sizes: Sequence[int]) -> dict:
    model = model.eval()
    worst = dict.fromkeys(OUTPUT_NAMES, 0.0)
    agree, total = 0, 0
    for i, batch in enumerate(batch_sizes):
        inputs = example_inputs(batch, input_size, seed=i + 1)
        reference = _torch_reference(model, inputs)
        candidate = run(inputs)
        diffs = max_abs_diff(reference, candidate)
        worst = {k: max(worst[k], v) for k, v in diffs.items()}
        agree += int((reference[0].argmax(1) == candidate[0].argmax(1)).sum())
        total += reference[0].shape[0] * reference[0].shape[2] * reference[0].shape[3]
    report = {"max_abs_diff": worst, "argmax_agreement": agree / total, "batch_sizes": list(batch_sizes),
              "tolerance": tolerance}
    _check(kind, worst, tolerance)
    return report
