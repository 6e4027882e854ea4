"""Metrics of one network over a labelled split, from one confusion matrix (core.metrics).

Each image is resized to the network's input size and normalised exactly as in training
(core.preprocess.prepare); the logits are resized back to the label's own resolution
(bilinear) before the argmax, so that networks trained at different input sizes are scored on
the same pixels. Label 255 is ignored; 0 is background, a class like any other.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import torch
import torch.nn.functional as F
from tqdm import tqdm

from core.classes import ClassTable
from core.metrics import confusion_matrix, segmentation_metrics
from core.preprocess import prepare
from datasets.folder import Sample
from datasets.images import read_label, read_rgb
from models.registry import SegmentationModel

#: The class the paper scores on its own (Table 4: "ditch"/furrow IoU).
FURROW = "furrow"


@dataclass
class SplitResult:
    """Confusion matrix, metrics and a few (image, label, prediction) examples of one network."""

    confusion: np.ndarray
    metrics: dict
    examples: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = field(default_factory=list)


@torch.no_grad()
def predict_labels(
    model: SegmentationModel, images: Sequence[np.ndarray], *, input_size: Sequence[int],
    mean: Sequence[float], std: Sequence[float], device: torch.device, output_size: Sequence[int],
) -> np.ndarray:
    """uint8 class ids ``(B, *output_size)`` for same-sized uint8 RGB ``images``."""
    x = prepare(list(images), input_size, mean, std).to(device)
    logits = model(x).logits
    if tuple(logits.shape[-2:]) != tuple(output_size):
        logits = F.interpolate(logits, size=tuple(int(v) for v in output_size), mode="bilinear",
                               align_corners=False)
    return logits.argmax(1).to(torch.uint8).cpu().numpy()


def example_indices(count: int, examples: int) -> set[int]:
    """``examples`` indices spread evenly over ``count`` images (always the same ones)."""
    if examples <= 0 or count == 0:
        return set()
    return {int(i) for i in np.linspace(0, count - 1, min(examples, count)).round()}


def _batches(samples: Sequence[Sample], batch_size: int, num_classes: int):
    """Runs of consecutive samples of equal image size, at most ``batch_size`` long."""
    run: list[tuple[int, np.ndarray, np.ndarray]] = []
    for index, sample in enumerate(samples):
        image, label = read_rgb(sample.image), read_label(sample.label, num_classes)
        if image.shape[:2] != label.shape:
            raise ValueError(f"{sample.label}: label size {label.shape} differs from image {sample.image} "
                             f"size {image.shape[:2]}")
        if run and (len(run) == batch_size or run[0][1].shape != image.shape):
            yield run
            run = []
        run.append((index, image, label))
    if run:
        yield run


def add_furrow_iou(metrics: dict) -> dict:
    """The furrow IoU at the top level, as the paper reports it beside mIoU; a class table
    without a furrow class (another data set) gets no such key."""
    per_class = metrics["per_class"]
    return {**metrics, "furrow_iou": per_class[FURROW]["iou"]} if FURROW in per_class else dict(metrics)


def evaluate_split(
    model: SegmentationModel, samples: Sequence[Sample], classes: ClassTable, *, input_size: Sequence[int],
    mean: Sequence[float], std: Sequence[float], device: torch.device, batch_size: int = 4,
    examples: int = 4, progress: bool = True,
) -> SplitResult:
    """Confusion matrix and metrics of ``model`` over ``samples``, with ``examples`` kept for pictures."""
    model.eval().to(device)
    k = len(classes)
    cm = np.zeros((k, k), np.int64)
    keep = example_indices(len(samples), examples)
    kept = []
    bar = tqdm(total=len(samples), desc=f"evaluate {model.name}", unit="img", disable=not progress)
    for batch in _batches(samples, batch_size, k):
        labels = np.stack([label for _, _, label in batch])
        images = [image for _, image, _ in batch]
        predictions = predict_labels(model, images, input_size=input_size, mean=mean, std=std, device=device,
                                     output_size=labels.shape[1:])
        cm += confusion_matrix(labels, predictions, k)
        kept += [(image, label, pred) for (i, image, label), pred in zip(batch, predictions) if i in keep]
        bar.update(len(batch))
    bar.close()
    return SplitResult(cm, add_furrow_iou(segmentation_metrics(cm, classes.names)), kept)
