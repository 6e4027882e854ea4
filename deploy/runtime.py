"""Run a robot bundle with ONNX Runtime, NumPy and OpenCV alone (no torch, no model code).

>>> seg = BundleSegmenter("outputs/export/bundle")
>>> logits, features = seg.predict(rgb)          # rgb: uint8 (H, W, 3) or (B, H, W, 3)
>>> labels = seg.labels(rgb)                      # uint8 (B, H, W) class ids at input_size
>>> scores = seg.classify_features(mean_feature)  # (..., C) -> (..., K), the network's own classifier
>>> fast = BundleSegmenter("outputs/export/bundle", precision="int8")  # the bundle's static INT8 model

Nothing is unpickled: ``metadata.json`` is JSON, the classifier is safetensors, the network ONNX.
The preprocessing is that of ``core.preprocess.prepare`` (resize to ``input_size`` with area
filtering when shrinking, bilinear otherwise, then ``(x / 255 - mean) / std``), written here in
NumPy because the robot side must not need torch; a test holds the two equal.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np
import onnxruntime as ort
from safetensors.numpy import load_file

ONNX_FILE = "model.onnx"
INT8_FILE = "model.int8.onnx"  # optional: export.py's int8.enabled (deploy.quantize)
WEIGHTS_FILE = "weights.safetensors"
CLASSIFIER_FILE = "classifier.safetensors"
METADATA_FILE = "metadata.json"
BUNDLE_FILES = (ONNX_FILE, WEIGHTS_FILE, CLASSIFIER_FILE, METADATA_FILE)
#: the network files a bundle may hold, by ``precision`` (metadata.json's ``files`` says which it has)
PRECISIONS = ("float32", "int8")


def session_options(threads: int | None = None, spinning: bool = False) -> ort.SessionOptions:
    """ONNX Runtime options: ``threads`` intra-op threads (None = its default), and no spin-waiting.

    ONNX Runtime's worker threads spin between operators by default. On a robot computer that
    also runs SLAM and mapping, and on any shared CPU, the spinning takes cores from the other
    work and from the network itself: measured on this project's 2-core machine under load,
    SegFormer-B0 ran 1.5x faster with spinning off (benchmarks/RESULTS.md).
    """
    options = ort.SessionOptions()
    if threads:
        options.intra_op_num_threads = threads
    options.add_session_config_entry("session.intra_op.allow_spinning", "1" if spinning else "0")
    return options


def preprocess(rgb: np.ndarray | Sequence[np.ndarray], input_size: Sequence[int], mean: Sequence[float],
               std: Sequence[float]) -> np.ndarray:
    """uint8 RGB ``(H, W, 3)``, ``(B, H, W, 3)`` or a list -> float32 ``(B, 3, h, w)`` network input.

    What ``BundleSegmenter.preprocess`` does with the bundle's ``input_size``, mean and std; the
    INT8 calibration (deploy.quantize) feeds its images through this same function.
    """
    images = [rgb] if isinstance(rgb, np.ndarray) and rgb.ndim == 3 else list(rgb)
    size = (int(input_size[0]), int(input_size[1]))
    batch = []
    for image in images:
        image = np.asarray(image)
        if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
            raise ValueError(f"expected uint8 RGB images (H, W, 3), got {image.dtype} {image.shape}")
        batch.append(_resize(image, size))
    x = np.stack(batch).astype(np.float32) / np.float32(255.0)
    x = (x - np.asarray(mean, np.float32)) / np.asarray(std, np.float32)
    return np.ascontiguousarray(x.transpose(0, 3, 1, 2), dtype=np.float32)


def _resize(rgb: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    h, w = size
    if rgb.shape[:2] == (h, w):
        return rgb
    shrink = h * w < rgb.shape[0] * rgb.shape[1]
    return cv2.resize(rgb, (w, h), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)


def model_file(metadata: dict, precision: str = "float32") -> str:
    """The bundle's network file for ``precision`` (``float32`` | ``int8``), from metadata.json's
    ``files`` (bundles written before it had one hold ``model.onnx`` only)."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision: {precision!r} is not one of {PRECISIONS}")
    files = metadata.get("files", {"float32": ONNX_FILE})
    if precision not in files:
        raise ValueError(f"precision: the bundle has no {precision} model (metadata.json files: {files}); "
                         "export one with `python export.py int8.enabled=true`")
    return str(files[precision])


def read_bundle_metadata(bundle_dir: str | os.PathLike) -> dict:
    """``metadata.json`` of a bundle; errors name the missing or malformed file."""
    bundle_dir = Path(bundle_dir)
    missing = [name for name in BUNDLE_FILES if not (bundle_dir / name).is_file()]
    if missing:
        raise FileNotFoundError(f"{bundle_dir}: not a robot bundle, missing {', '.join(missing)} "
                                "(make one with `python export.py`)")
    path = bundle_dir / METADATA_FILE
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise ValueError(f"{path}: not valid JSON ({err})") from None


class BundleSegmenter:
    """The exported segmentation network of a bundle folder, with its classifier and metadata.

    Attributes: ``metadata`` (the dict of metadata.json), ``class_names``, ``palette``,
    ``input_size`` (H, W), ``mean``, ``std``, ``feature_dim`` (C), ``feature_stride``,
    ``classifier_weight`` (K, C) and ``classifier_bias`` (K,) as float32 arrays, ``precision``
    and ``model_file`` (the network file run: ``model.onnx``, or ``model.int8.onnx`` with
    ``precision="int8"``; its test-split parity with the float model is in ``metadata["int8"]``).
    """

    def __init__(self, bundle_dir: str | os.PathLike, providers: Sequence[str] | None = None,
                 threads: int | None = None, spinning: bool = False, precision: str = "float32") -> None:
        self.bundle_dir = Path(bundle_dir)
        self.metadata = read_bundle_metadata(self.bundle_dir)
        meta = self.metadata
        self.class_names: tuple[str, ...] = tuple(meta["classes"]["names"])
        self.palette: tuple[tuple[int, int, int], ...] = tuple(tuple(c) for c in meta["classes"]["palette"])
        self.input_size: tuple[int, int] = (int(meta["input_size"][0]), int(meta["input_size"][1]))
        self.mean = np.asarray(meta["mean"], np.float32)
        self.std = np.asarray(meta["std"], np.float32)
        self.feature_dim = int(meta["feature_dim"])
        self.feature_stride = int(meta["feature_stride"])
        classifier = load_file(str(self.bundle_dir / CLASSIFIER_FILE))
        self.classifier_weight = classifier["weight"].astype(np.float32)
        self.classifier_bias = classifier["bias"].astype(np.float32)
        self.precision = precision
        self.model_file = model_file(meta, precision)
        path = self.bundle_dir / self.model_file
        if not path.is_file():
            raise FileNotFoundError(f"{path}: the bundle's {precision} model is missing "
                                    "(metadata.json lists it)")
        try:
            self.session = ort.InferenceSession(str(path), session_options(threads, spinning),
                                                providers=list(providers or ["CPUExecutionProvider"]))
        except Exception as err:  # onnxruntime's own exception types derive from Exception only
            opset = meta.get("onnx", {}).get("opset", "?")
            raise RuntimeError(
                f"{path}: onnxruntime {ort.__version__} cannot load this model (ONNX opset {opset}, "
                f"metadata.json): {str(err).splitlines()[0][:300]}; an older runtime needs a bundle "
                "exported with onnx.opset=18"
            ) from err

    @property
    def num_classes(self) -> int:
        return len(self.class_names)

    def preprocess(self, rgb: np.ndarray | Sequence[np.ndarray]) -> np.ndarray:
        """uint8 RGB ``(H, W, 3)``, ``(B, H, W, 3)`` or a list -> float32 ``(B, 3, h, w)`` at input_size."""
        return preprocess(rgb, self.input_size, self.mean, self.std)

    def run(self, pixel_values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Normalised ``(B, 3, H, W)`` float32 -> ``logits`` (B, K, H, W), ``features`` (B, C, H/s, W/s)."""
        logits, features = self.session.run(["logits", "features"],
                                            {"pixel_values": np.ascontiguousarray(pixel_values, np.float32)})
        return logits, features

    def predict(self, rgb: np.ndarray | Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        """uint8 RGB image(s) -> ``(logits, features)``, always with a batch axis, at ``input_size``."""
        return self.run(self.preprocess(rgb))

    def labels(self, rgb: np.ndarray | Sequence[np.ndarray]) -> np.ndarray:
        """uint8 class ids ``(B, H, W)`` at ``input_size``."""
        return self.predict(rgb)[0].argmax(axis=1).astype(np.uint8)

    def classify_features(self, features: np.ndarray) -> np.ndarray:
        """Class scores of features with channels last: ``(..., C)`` -> ``(..., K)``.

        This is the network's own 1x1 classifier, so per-pixel it reproduces the logits at the
        feature resolution (before upsampling); averaged features give averaged scores.
        """
        features = np.asarray(features, np.float32)
        if features.shape[-1] != self.feature_dim:
            raise ValueError(f"features have {features.shape[-1]} channels, the classifier expects "
                             f"{self.feature_dim} (channels last)")
        return features @ self.classifier_weight.T + self.classifier_bias
