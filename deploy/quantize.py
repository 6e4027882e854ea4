"""Static INT8 quantization of a bundle's ONNX model with ONNX Runtime's own tools, and its parity.

``export.py`` with ``int8.enabled`` (docs/evaluation.md, "INT8 model") writes ``model.int8.onnx``
beside ``model.onnx``: ``onnxruntime.quantization.quantize_static`` with activation ranges
calibrated on training-split images, each prepared by ``deploy.runtime.preprocess`` (what
``BundleSegmenter`` does to a camera image), never on test images. The float and INT8 models are
then both scored on the test split (``parity``), and the bundle's metadata.json records which
file is which and the figures.

The settings (``Int8Config``: QDQ format, unsigned 8-bit activations with signed 8-bit weights,
one scale per weight tensor, MinMax calibration, every operator quantized except the attention's
activation-by-activation products and LayerNorm) were chosen by measurement on this project's CPU
(benchmarks/bench_segmentation_int8.py, RESULTS.md).
"""

from __future__ import annotations

import contextlib
import logging
import os
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import torch
import torch.nn.functional as F
from onnxruntime.quantization import (
    CalibrationDataReader,
    CalibrationMethod,
    QuantFormat,
    QuantType,
    quantize_static,
)

from core.classes import IGNORE_LABEL, ClassTable
from core.config import ConfigError, require
from core.metrics import confusion_matrix, segmentation_metrics
from datasets.folder import CLASSES_FILE, Sample, read_class_file, read_samples
from datasets.images import read_label, read_rgb
from deploy.formats import INPUT_NAME
from deploy.runtime import preprocess, session_options

FORMATS = ("qdq", "qoperator")
CALIBRATION_METHODS = ("minmax", "entropy", "percentile")
#: which nodes are quantized: ``all`` (every operator ONNX Runtime has an INT8 form of) or
#: ``no_attention`` (all but the attention's MatMuls of two activations, its Softmax and the
#: scaling in between, whose INT8 forms ran slower than float here); either way less the
#: operator types of ``float_op_types``
NODE_SETS = ("all", "no_attention")
#: operator types left in float by default: ONNX Runtime's CPU provider has no 8-bit LayerNorm, so
#: a quantized one only dequantizes its int8 scale and bias on every call (measured: as fast or
#: faster in float, docs/experiments/2026-12-25-int8-shapes.md)
FLOAT_OP_TYPES = ("LayerNormalization",)
CALIBRATION_SPLIT = "train"


@dataclass
class Int8DataConfig:
    root: str | None = None  # null = the data set the checkpoint was trained on
    layout: str | None = None  # auto | folder | mmseg; null = the checkpoint's

    def __post_init__(self) -> None:
        require(
            self.layout in (None, "auto", "folder", "mmseg"),
            "int8.data.layout",
            f"{self.layout!r} is not auto/folder/mmseg",
        )


@dataclass
class Int8Config:
    """``int8`` in conf/export.yaml."""

    enabled: bool = True
    calibration_images: int = 32  # training-split images the activation ranges are taken from
    parity_split: str = "test"  # the split both models are scored on
    format: str = "qdq"  # qdq | qoperator
    per_channel: bool = False  # one weight scale per output channel (measured: slower, no more accurate)
    calibrate_method: str = "minmax"  # minmax | entropy | percentile
    nodes: str = "no_attention"  # all | no_attention (NODE_SETS)
    float_op_types: list[str] = field(default_factory=lambda: list(FLOAT_OP_TYPES))  # never quantized
    data: Int8DataConfig = field(default_factory=Int8DataConfig)

    def __post_init__(self) -> None:
        require(
            self.calibration_images >= 1,
            "int8.calibration_images",
            f"must be >= 1 (got {self.calibration_images})",
        )
        require(
            self.parity_split in ("val", "test"),
            "int8.parity_split",
            f"{self.parity_split!r} is not val or test (the calibration uses train)",
        )
        require(self.format in FORMATS, "int8.format", f"{self.format!r} is not one of {FORMATS}")
        require(
            self.calibrate_method in CALIBRATION_METHODS,
            "int8.calibrate_method",
            f"{self.calibrate_method!r} is not one of {CALIBRATION_METHODS}",
        )
        require(self.nodes in NODE_SETS, "int8.nodes", f"{self.nodes!r} is not one of {NODE_SETS}")
        for op_type in self.float_op_types:
            require(onnx.defs.has(op_type), "int8.float_op_types", f"{op_type!r} is not an ONNX operator")


@dataclass(frozen=True)
class Int8Plan:
    """What a bundle's INT8 model is made from, checked before anything is written."""

    config: Int8Config
    root: Path
    calibration: list[Sample]
    parity: list[Sample]
    classes: ClassTable


def plan_int8(cfg: Int8Config, checkpoint_metadata: dict, checkpoint: str | os.PathLike) -> Int8Plan:
    """The calibration and parity images of ``cfg``, refused (``ValueError``/``OSError`` naming the
    key and the file) when the data set is missing, has another class table, lacks the train or
    the parity split, or a calibration label holds ids outside the model's classes."""
    classes = ClassTable.from_dict(checkpoint_metadata["classes"])
    trained_on = checkpoint_metadata.get("config", {}).get("dataset", {})
    root = cfg.data.root or trained_on.get("root")
    if root is None:
        raise ConfigError(
            "int8.data.root: the checkpoint does not record its training data; give "
            "int8.data.root=<folder> (or int8.enabled=false)"
        )
    root = Path(root)
    if not root.exists():
        raise FileNotFoundError(
            f"int8.data.root: {root} does not exist (the INT8 calibration needs the "
            "training images; give int8.data.root=<folder> or int8.enabled=false)"
        )
    layout = cfg.data.layout or trained_on.get("layout", "auto")
    try:
        stored = read_class_file(root)
    except ValueError as err:
        raise ConfigError(f"int8.data.root: {err}") from None
    if stored is not None and stored.names != classes.names:
        raise ConfigError(
            f"int8.data.root: {root / CLASSES_FILE} has the classes {list(stored.names)} but the "
            f"checkpoint {checkpoint} was trained on {list(classes.names)}"
        )
    splits = {}
    for split, purpose in (
        (CALIBRATION_SPLIT, "the INT8 calibration"),
        (cfg.parity_split, "the parity figure"),
    ):
        try:
            splits[split] = read_samples(root, split, layout)
        except ValueError as err:
            raise ConfigError(f"int8.data.root: {err}: {purpose} needs the {split} split") from None
    calibration = spread(splits[CALIBRATION_SPLIT], cfg.calibration_images)
    for sample in calibration:  # ids outside the class table: labelled with another table
        read_label(sample.label, len(classes))
    return Int8Plan(cfg, root, calibration, splits[cfg.parity_split], classes)


def spread(samples: Sequence[Sample], count: int) -> list[Sample]:
    """``count`` samples spread evenly over ``samples`` (all of them when there are fewer)."""
    if count >= len(samples):
        return list(samples)
    return [samples[int(i)] for i in np.linspace(0, len(samples) - 1, count).round()]


class ImageCalibrationReader(CalibrationDataReader):
    """``onnxruntime.quantization.CalibrationDataReader`` over image files, one image per batch,
    each read when ONNX Runtime asks for it and prepared by ``deploy.runtime.preprocess``."""

    def __init__(
        self,
        images: Sequence[str | os.PathLike],
        input_size: Sequence[int],
        mean: Sequence[float],
        std: Sequence[float],
        input_name: str = INPUT_NAME,
    ) -> None:
        self.images = [Path(p) for p in images]
        self.input_size, self.mean, self.std, self.input_name = list(input_size), mean, std, input_name
        self._next: Iterator[Path] = iter(self.images)

    def get_next(self) -> dict[str, np.ndarray] | None:
        path = next(self._next, None)
        if path is None:
            return None
        return {self.input_name: preprocess(read_rgb(path), self.input_size, self.mean, self.std)}

    def rewind(self) -> None:
        self._next = iter(self.images)

    def __len__(self) -> int:
        return len(self.images)


def attention_nodes(model) -> list[str]:
    """Names of the nodes ``no_attention`` leaves in float: MatMuls of two activations (no weight
    input: the attention's Q.K^T and its product with V), Softmax, and the Mul/Div scaling an
    input of such a MatMul."""
    constants = {i.name for i in model.graph.initializer}
    constants |= {o for n in model.graph.node if n.op_type == "Constant" for o in n.output}
    producer = {o: n for n in model.graph.node for o in n.output}
    names = []
    for node in model.graph.node:
        if node.op_type == "Softmax":
            names.append(node.name)
        elif node.op_type == "MatMul" and not any(i in constants for i in node.input):
            names.append(node.name)
            for tensor in node.input:
                source = producer.get(tensor)
                if source is not None and source.op_type in ("Mul", "Div"):
                    names.append(source.name)
    return sorted(set(names))


class _QuantizerNoise(logging.Filter):
    """ONNX Runtime's quantizer warns on the root logger about choices that are ours: per-channel
    scales for 1-D (LayerNorm) weights fall back to one scale, and its shape-inference and
    optimisation pre-pass (``quant_pre_process``) is not run (measured: no faster here)."""

    NOISE = ("Please consider pre-processing", "Please consider to run pre-processing")

    def filter(self, record: logging.LogRecord) -> bool:
        text = record.getMessage()
        return not (
            text.startswith(self.NOISE) or ("is out-of-range for weight" in text and "rank 1" in text)
        )


@contextlib.contextmanager
def _quiet_quantizer() -> Iterator[None]:
    noise = _QuantizerNoise()
    logging.getLogger().addFilter(noise)
    try:
        yield
    finally:
        logging.getLogger().removeFilter(noise)


def shapes_from_quantized(model: onnx.ModelProto) -> int:
    """Point every ``Shape`` that reads a ``DequantizeLinear`` output at its 8-bit input instead;
    returns how many moved, and drops the dequantize steps left unread.

    The exported graph takes its reshapes' sizes from ``Shape`` nodes (the batch is dynamic), and
    the QDQ quantizer feeds those a dequantized copy of the tensor. ONNX Runtime keeps a separate
    dequantize for each such reader, so whole activations were converted to float only for their
    size: on SegFormer-B0, 82 of the 210 dequantize steps ONNX Runtime ran
    (docs/experiments/2026-12-25-int8-shapes.md). The 8-bit tensor has the same size, so the
    outputs do not change.
    """
    producer = {o: n for n in model.graph.node for o in n.output}
    moved = 0
    for node in model.graph.node:
        source = producer.get(node.input[0]) if node.op_type == "Shape" else None
        if source is not None and source.op_type == "DequantizeLinear":
            node.input[0] = source.input[0]
            moved += 1
    read = {name for n in model.graph.node for name in n.input} | {o.name for o in model.graph.output}
    unread = [n for n in model.graph.node if n.op_type == "DequantizeLinear" and not set(n.output) & read]
    for node in unread:
        model.graph.node.remove(node)
    return moved


def float_nodes(model: onnx.ModelProto, cfg: Int8Config) -> list[str]:
    """Names of the nodes ``cfg`` leaves in float: the attention's (``nodes: no_attention``) and
    every node of ``cfg.float_op_types``."""
    names = set(attention_nodes(model)) if cfg.nodes == "no_attention" else set()
    names |= {n.name for n in model.graph.node if n.op_type in cfg.float_op_types}
    return sorted(names)


def quantize_model(
    float_path: str | os.PathLike,
    int8_path: str | os.PathLike,
    reader: ImageCalibrationReader,
    cfg: Int8Config,
) -> dict:
    """Write the static INT8 form of ``float_path``; returns what was done (for metadata.json)."""
    model = onnx.load(str(float_path))
    excluded = float_nodes(model, cfg)
    method = {
        "minmax": CalibrationMethod.MinMax,
        "entropy": CalibrationMethod.Entropy,
        "percentile": CalibrationMethod.Percentile,
    }[cfg.calibrate_method]
    try:
        with _quiet_quantizer():
            quantize_static(
                str(float_path),
                str(int8_path),
                reader,
                quant_format=QuantFormat.QDQ if cfg.format == "qdq" else QuantFormat.QOperator,
                per_channel=cfg.per_channel,
                activation_type=QuantType.QUInt8,
                weight_type=QuantType.QInt8,
                nodes_to_exclude=excluded or None,
                calibrate_method=method,
            )
    except (AttributeError, KeyError, TypeError) as err:
        if cfg.format != "qoperator":
            raise
        # its QOperator pass needs every Conv bias as an initializer (an exporter's shared
        # initializer behind an Identity node is not one); the QDQ pass has no such limit
        raise ConfigError(
            f"int8.format: ONNX Runtime's QOperator quantizer failed on {float_path} "
            f"({type(err).__name__}: {err}); int8.format=qdq quantizes this graph"
        ) from err
    quantized = onnx.load(str(int8_path))
    moved = shapes_from_quantized(quantized)
    if moved:
        onnx.save(quantized, str(int8_path))
    return {
        "tool": "onnxruntime.quantization.quantize_static",
        "format": cfg.format,
        "activations": "uint8",
        "weights": "int8",
        "per_channel": cfg.per_channel,
        "calibrate_method": cfg.calibrate_method,
        "nodes": cfg.nodes,
        "float_op_types": list(cfg.float_op_types),
        "float_nodes": excluded,
        "shapes_from_int8": moved,
    }


def parity(
    float_path: str | os.PathLike,
    int8_path: str | os.PathLike,
    samples: Sequence[Sample],
    classes: ClassTable,
    input_size: Sequence[int],
    mean: Sequence[float],
    std: Sequence[float],
) -> dict:
    """mIoU of both models over ``samples`` (scored like evaluate.py: logits resized bilinearly to
    the label's size, 255 ignored) and the share of scored pixels where their labels agree."""
    sessions = [
        ort.InferenceSession(str(p), session_options(), providers=["CPUExecutionProvider"])
        for p in (float_path, int8_path)
    ]
    k = len(classes)
    matrices = [np.zeros((k, k), np.int64) for _ in sessions]
    agree = scored = 0
    for sample in samples:
        image, label = read_rgb(sample.image), read_label(sample.label, k)
        if image.shape[:2] != label.shape:
            raise ValueError(
                f"{sample.label}: label size {label.shape} differs from image {sample.image} "
                f"size {image.shape[:2]}"
            )
        x = preprocess(image, input_size, mean, std)
        predictions = []
        for session, matrix in zip(sessions, matrices):
            logits = torch.from_numpy(session.run(["logits"], {INPUT_NAME: x})[0])
            if tuple(logits.shape[-2:]) != label.shape:
                logits = F.interpolate(logits, size=label.shape, mode="bilinear", align_corners=False)
            predictions.append(logits.argmax(1)[0].numpy())
            matrix += confusion_matrix(label, predictions[-1], k)
        keep = label != IGNORE_LABEL
        agree += int((predictions[0][keep] == predictions[1][keep]).sum())
        scored += int(keep.sum())
    float_miou, int8_miou = (segmentation_metrics(m, classes.names)["miou"] for m in matrices)
    return {
        "images": len(samples),
        "float32_miou": float_miou,
        "int8_miou": int8_miou,
        "miou_drop_points": 100.0 * (float_miou - int8_miou),
        "pixel_agreement": agree / scored if scored else float("nan"),
    }
