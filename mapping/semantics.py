"""Where per-pixel semantics come from, behind one small interface.

A ``SemanticSource`` turns a frame into ``PixelSemantics``: class scores ``(K, h, w)`` (logits of
the classifier) and, for the paper's rasterization, the ``(C, h, w)`` features they were computed
from, both on a grid ``stride`` times coarser than the image (SegFormer: 4). ``classifier`` is
the affine map ``scores = W @ features + b`` that the source applies, so a cell's class can be
taken from mean features (paper, eq. 12) or from mean scores (our running form).

Sources:

- ``LabelSource``: ground-truth label images from disk (one-hot scores, identity classifier),
  so mapping can be tested without a network;
- ``CheckpointSource``: a ``train.py`` checkpoint (SegFormer features and its own classifier);
- ``BundleSource``: the ONNX robot bundle of ``export.py`` run with onnxruntime alone
  (``deploy.runtime.BundleSegmenter``);
- ``GeometrySource``: none (every point background), for real data without labels or a model.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from core.classes import GREENHOUSE, IGNORE_LABEL, ClassTable
from mapping.readers import Frame

log = logging.getLogger(__name__)


@dataclass
class PixelSemantics:
    """Scores (and features) of one frame on a grid ``stride`` times coarser than the image."""

    scores: np.ndarray  # (K, h, w) float32 logits
    features: np.ndarray | None  # (C, h, w) float32, or None when not asked for
    image_size: tuple[int, int]  # (H, W) of the frame
    valid: np.ndarray | None = None  # (H, W) bool, False where no semantics (ignore labels)
    labels: np.ndarray | None = None  # (H, W) class ids when the scores are their one-hot (labels)

    def sample(self, pixels: np.ndarray, with_features: bool) -> tuple[np.ndarray, np.ndarray | None]:
        """Scores ``(N, K)`` and features ``(N, C)`` at flat image pixels (``row * W + col``),
        bilinear on the coarse grid.

        Bilinear interpolation is affine in the values, so interpolated scores equal the
        classifier applied to interpolated features (what SegFormer's upsampling does).
        """
        h, w = self.scores.shape[1:]
        H, W = self.image_size
        if self.labels is not None:  # one-hot of the label at each point, built only for the points
            onehot = np.eye(self.scores.shape[0], dtype=np.float32)[self.labels.reshape(-1).take(pixels)]
            return onehot, onehot if with_features else None
        rows, cols = np.divmod(pixels, W)
        y = np.clip((rows + 0.5) * (h / H) - 0.5, 0, h - 1)
        x = np.clip((cols + 0.5) * (w / W) - 0.5, 0, w - 1)
        y0 = np.minimum(np.floor(y).astype(np.int64), h - 2) if h > 1 else np.zeros(len(y), np.int64)
        x0 = np.minimum(np.floor(x).astype(np.int64), w - 2) if w > 1 else np.zeros(len(x), np.int64)
        wy = (y - y0).astype(np.float32)
        wx = (x - x0).astype(np.float32)
        y1, x1 = np.minimum(y0 + 1, h - 1), np.minimum(x0 + 1, w - 1)

        def interp(grid: np.ndarray) -> np.ndarray:
            top = grid[:, y0, x0] * (1 - wx) + grid[:, y0, x1] * wx
            bottom = grid[:, y1, x0] * (1 - wx) + grid[:, y1, x1] * wx
            return np.ascontiguousarray((top * (1 - wy) + bottom * wy).T)

        feats = interp(self.features) if with_features and self.features is not None else None
        return interp(self.scores), feats


class SemanticSource:
    """Interface: ``predict(frame, with_features)`` plus the class table and the classifier."""

    name = ""
    class_table: ClassTable = GREENHOUSE
    #: What the point scores are: ``logits`` of a network, one-hot ``votes`` of labels, or
    #: ``none`` (no semantics); raster.geometry reads a cell's posterior accordingly.
    score_kind = "logits"

    def classifier(self) -> tuple[np.ndarray, np.ndarray]:  # pragma: no cover
        """Weight ``(K, C)`` and bias ``(K,)`` with ``scores = W @ features + b``."""
        raise NotImplementedError

    def predict(self, frame: Frame, with_features: bool = False) -> PixelSemantics:  # pragma: no cover
        raise NotImplementedError

    def describe(self) -> dict:
        return {"source": self.name}


def _scores_from_features(features: np.ndarray, weight: np.ndarray, bias: np.ndarray) -> np.ndarray:
    C, h, w = features.shape
    return (weight @ features.reshape(C, -1) + bias[:, None]).reshape(-1, h, w).astype(np.float32)


class LabelSource(SemanticSource):
    """Ground-truth label images: one-hot features, identity classifier; 255 pixels get none."""

    name = "labels"
    score_kind = "votes"

    def __init__(self, class_table: ClassTable = GREENHOUSE) -> None:
        self.class_table = class_table

    def classifier(self) -> tuple[np.ndarray, np.ndarray]:
        k = len(self.class_table)
        return np.eye(k, dtype=np.float32), np.zeros(k, np.float32)

    def predict(self, frame: Frame, with_features: bool = False) -> PixelSemantics:
        if frame.labels is None:
            raise ValueError(
                f"frame {frame.name} has no label image; semantics.source=labels needs a labels/ folder"
            )
        labels = frame.labels
        k = len(self.class_table)
        bad = (labels >= k) & (labels != IGNORE_LABEL)
        if bad.any():
            raise ValueError(
                f"labels of frame {frame.name} hold ids {np.unique(labels[bad]).tolist()} outside 0..{k - 1}"
            )
        valid = labels != IGNORE_LABEL
        # Scores are the one-hot of the labels: kept as the label image, expanded per point.
        grid = np.zeros((k, 1, 1), np.float32)
        return PixelSemantics(grid, grid if with_features else None, labels.shape, valid, labels)


class GeometrySource(SemanticSource):
    """No semantics (real data without labels or a model): every point scores background, so
    the map is an occupancy map of observed cells."""

    name = "none"
    score_kind = "none"

    def __init__(self, class_table: ClassTable = GREENHOUSE) -> None:
        self.class_table = class_table

    def classifier(self) -> tuple[np.ndarray, np.ndarray]:
        k = len(self.class_table)
        return np.zeros((k, 1), np.float32), np.zeros(k, np.float32)

    def predict(self, frame: Frame, with_features: bool = False) -> PixelSemantics:
        k = len(self.class_table)
        zeros = np.zeros((k, 1, 1), np.float32)
        return PixelSemantics(
            zeros, np.zeros((1, 1, 1), np.float32) if with_features else None, frame.depth.shape
        )


class _NetworkSource(SemanticSource):
    """Shared by checkpoint and bundle: run the network, keep its features, apply its classifier."""

    def __init__(self, class_table: ClassTable, weight: np.ndarray, bias: np.ndarray) -> None:
        self.class_table = class_table
        self.weight = weight.reshape(weight.shape[0], -1).astype(np.float32)
        self.bias = bias.astype(np.float32)

    def classifier(self) -> tuple[np.ndarray, np.ndarray]:
        return self.weight, self.bias

    def _features(self, rgb: np.ndarray) -> np.ndarray:  # pragma: no cover
        """``(C, h, w)`` fused features of one uint8 RGB frame."""
        raise NotImplementedError

    def predict(self, frame: Frame, with_features: bool = False) -> PixelSemantics:
        features = self._features(frame.rgb)
        scores = _scores_from_features(features, self.weight, self.bias)
        return PixelSemantics(scores, features if with_features else None, frame.rgb.shape[:2])


class CheckpointSource(_NetworkSource):
    """A train.py checkpoint folder: SegFormer features and its own 1x1 classifier (torch), with
    the training's own preprocessing (``core.preprocess.prepare``)."""

    name = "checkpoint"

    def __init__(self, folder: str | os.PathLike, device: str = "cpu") -> None:
        import torch

        from engine.checkpoint import load_checkpoint

        self.folder = Path(folder)
        self.model, self.meta = load_checkpoint(self.folder, device=device)
        self.device = device
        weight, bias = (t.detach().cpu().numpy() for t in self.model.classifier_parameters())
        table = ClassTable.from_dict(self.meta["classes"]) if "classes" in self.meta else GREENHOUSE
        super().__init__(table, weight, bias)
        self._torch = torch

    def _features(self, rgb: np.ndarray) -> np.ndarray:
        from core.preprocess import prepare

        pixels = prepare(
            rgb, self.meta.get("input_size") or rgb.shape[:2], self.meta["mean"], self.meta["std"]
        )
        with self._torch.inference_mode():
            out = self.model(pixels.to(self.device))
        if out.features is None:
            raise ValueError(
                f"{self.folder}: model {self.model.name} gives no features; mapping needs SegFormer"
            )
        return out.features[0].float().cpu().numpy()

    def describe(self) -> dict:
        return {"source": self.name, "checkpoint": str(self.folder)}


class BundleSource(_NetworkSource):
    """The robot bundle of export.py, run by ``deploy.runtime.BundleSegmenter`` (onnxruntime only)."""

    name = "bundle"

    def __init__(self, folder: str | os.PathLike, precision: str = "float32") -> None:
        from deploy.runtime import BundleSegmenter

        self.folder = Path(folder)
        self.segmenter = BundleSegmenter(self.folder, precision=precision)
        seg = self.segmenter
        table = ClassTable(seg.class_names, seg.palette)
        super().__init__(table, seg.classifier_weight, seg.classifier_bias)

    def _features(self, rgb: np.ndarray) -> np.ndarray:
        _, features = self.segmenter.predict(rgb)
        return features[0].astype(np.float32)

    def describe(self) -> dict:
        return {"source": self.name, "bundle": str(self.folder), "precision": self.segmenter.precision,
                "model": self.segmenter.model_file}


def default_checkpoint(run_dir: str = "outputs/train/segformer_b0") -> Path | None:
    """The training run's best/last checkpoint, or None when training has not produced one."""
    try:
        from engine.checkpoint import latest_checkpoint
    except ImportError:
        return None
    try:
        return Path(latest_checkpoint(run_dir))
    except (FileNotFoundError, ValueError):
        return None


def make_source(
    kind: str,
    *,
    checkpoint: str | None,
    bundle: str | None,
    has_labels: bool,
    run_dir: str = "outputs/train/segformer_b0",
    device: str = "cpu",
    precision: str = "float32",
) -> SemanticSource:
    """Build the source named by ``kind`` (auto: checkpoint if one exists, else labels, else none)."""
    if kind == "auto":
        found = Path(checkpoint) if checkpoint else default_checkpoint(run_dir)
        if found is not None and found.exists():
            kind, checkpoint = "checkpoint", str(found)
        elif has_labels:
            log.warning(
                "no segmentation checkpoint under %s yet: mapping with GROUND-TRUTH LABELS from disk", run_dir
            )
            kind = "labels"
        else:
            log.warning(
                "no checkpoint under %s and no labels in the sequence: geometry only (every cell "
                "background); train a model or set semantics.checkpoint / semantics.bundle",
                run_dir,
            )
            kind = "none"
    if kind == "labels":
        return LabelSource()
    if kind == "none":
        return GeometrySource()
    if kind == "checkpoint":
        folder = checkpoint or default_checkpoint(run_dir)
        if folder is None:
            raise FileNotFoundError(f"semantics.checkpoint: no checkpoint given and none under {run_dir}")
        return CheckpointSource(folder, device)
    if kind == "bundle":
        if not bundle:
            raise ValueError("semantics.bundle: give the robot bundle folder (e.g. outputs/export/bundle)")
        return BundleSource(bundle, precision)
    raise ValueError(f"semantics.source: unknown source {kind!r} (auto, labels, checkpoint, bundle, none)")
