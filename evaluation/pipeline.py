"""What ``evaluate.py`` does: checkpoints -> test metrics, cost, one comparison table, pictures."""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from core.classes import ClassTable
from core.config import ConfigError, require, to_plain
from core.io import write_json, write_text
from datasets.folder import CLASSES_FILE, SPLIT_NAMES, read_class_file, read_samples
from engine.checkpoint import DEFAULT_RUN_DIR, load_checkpoint, read_metadata, resolve_checkpoint
from evaluation.profiling import (
    PAPER_INPUT_SIZE,
    device_name,
    gflops,
    measure_fps,
    parameter_count,
    resolve_device,
)
from evaluation.report import csv_table, plot_confusion, plot_overlays, write_comparison
from evaluation.testset import SplitResult, evaluate_split


@dataclass
class DataConfig:
    root: str | None = None  # null = the dataset the (first) checkpoint was trained on
    layout: str | None = None  # auto | folder | mmseg; null = the checkpoint's
    split: str = "test"
    max_images: int | None = None  # evaluate only the first N images (quick looks)
    batch_size: int = 4

    def __post_init__(self) -> None:
        require(self.split in SPLIT_NAMES, "data.split", f"{self.split!r} is not one of {SPLIT_NAMES}")
        require(self.layout in (None, "auto", "folder", "mmseg"), "data.layout",
                f"{self.layout!r} is not auto/folder/mmseg")
        require(self.max_images is None or self.max_images > 0, "data.max_images", "must be positive or null")
        require(self.batch_size > 0, "data.batch_size", f"must be positive, got {self.batch_size}")


@dataclass
class ProfileConfig:
    input_size: list[int] = field(default_factory=lambda: list(PAPER_INPUT_SIZE))  # [H, W]
    flops: bool = True
    fps: bool = True
    warmup: int = 3
    repeats: int = 10

    def __post_init__(self) -> None:
        require(len(self.input_size) == 2 and min(self.input_size) >= 32, "profile.input_size",
                f"must be [H, W] with both >= 32, got {self.input_size}")
        require(self.warmup >= 0, "profile.warmup", f"must be >= 0, got {self.warmup}")
        require(self.repeats >= 1, "profile.repeats", f"must be >= 1, got {self.repeats}")


@dataclass
class EvaluateConfig:
    """Schema of conf/evaluate.yaml."""

    checkpoints: list[str] = field(default_factory=list)  # empty = latest of run_dir
    names: list[str] = field(default_factory=list)  # table labels, one per checkpoint; empty = automatic
    run_dir: str = DEFAULT_RUN_DIR
    output_dir: str = "outputs/evaluate"
    device: str = "auto"  # auto | cpu | cuda | cuda:N
    examples: int = 4  # test images drawn in the overlay grids
    progress: bool = True
    data: DataConfig = field(default_factory=DataConfig)
    profile: ProfileConfig = field(default_factory=ProfileConfig)

    def __post_init__(self) -> None:
        require(not self.names or len(self.names) == len(self.checkpoints), "names",
                f"give one name per checkpoint ({len(self.checkpoints)}), got {len(self.names)}")
        require(len(set(self.names)) == len(self.names), "names", "must be unique")
        require(self.device == "auto" or self.device == "cpu" or self.device.startswith("cuda"), "device",
                f"{self.device!r} is not auto, cpu or cuda[:N]")
        require(self.examples >= 0, "examples", f"must be >= 0, got {self.examples}")


def _labels(checkpoints: list[Path], models: list[str], names: list[str]) -> list[str]:
    """Table labels: the given names, else the model name, made unique with the run folder."""
    if names:
        return names
    labels = list(models)
    for i, (model, checkpoint) in enumerate(zip(models, checkpoints)):
        if models.count(model) > 1:
            labels[i] = f"{model} ({checkpoint.parent.parent.name}/{checkpoint.name})"
    return labels


def _slug(label: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", label).strip("_")


def _dataset(cfg: DataConfig, metadata: dict) -> tuple[Path, str]:
    trained_on = metadata.get("config", {}).get("dataset", {})
    root = cfg.root or trained_on.get("root")
    if root is None:
        raise ValueError("data.root: the checkpoint does not record its dataset; give data.root=<folder>")
    if not Path(root).exists():
        raise FileNotFoundError(f"data.root: {root} does not exist (train.py renders the synthetic dataset "
                                "there on first use, or give data.root=<folder>)")
    return Path(root), cfg.layout or trained_on.get("layout", "auto")


def evaluate_checkpoint(checkpoint: Path, label: str, cfg: EvaluateConfig, *, samples: list,
                        classes: ClassTable, device: torch.device) -> tuple[dict, SplitResult]:
    """Metrics and cost of one checkpoint; the entry is what the comparison table is made of."""
    model, metadata = load_checkpoint(checkpoint, device)
    result = evaluate_split(model, samples, classes, input_size=metadata["input_size"], mean=metadata["mean"],
                            std=metadata["std"], device=device, batch_size=cfg.data.batch_size,
                            examples=cfg.examples, progress=cfg.progress)
    entry = {"label": label, "model": metadata.get("model", model.name), "checkpoint": str(checkpoint),
             "input_size": metadata["input_size"], "step": metadata.get("step"),
             "params": parameter_count(model), "metrics": result.metrics,
             "confusion_matrix": result.confusion.tolist(), "device": device_name(device)}
    size = cfg.profile.input_size
    entry["gflops"] = gflops(model, size, device) if cfg.profile.flops else None
    entry["speed"] = (measure_fps(model, size, device, warmup=cfg.profile.warmup, repeats=cfg.profile.repeats)
                      if cfg.profile.fps else None)
    return entry, result


def _write_checkpoint_outputs(entry: dict, result: SplitResult, classes: ClassTable, folder: Path) -> None:
    write_json(folder / "metrics.json", entry)
    rows = [{"truth": name, **dict(zip(classes.names, map(int, counts)))}
            for name, counts in zip(classes.names, result.confusion)]
    write_text(folder / "confusion_matrix.csv", csv_table(rows, ["truth", *classes.names]))
    plot_confusion(result.confusion, classes.names, path=folder / "confusion_matrix.png",
                   title=f"{entry['label']}: mIoU {entry['metrics']['miou']:.3f}")
    if result.examples:
        images, labels, predictions = zip(*result.examples)
        plot_overlays(images, labels, {entry["label"]: predictions}, classes=classes,
                      path=folder / "overlays.png")


def run_evaluation(cfg: EvaluateConfig) -> dict:
    """Evaluate every checkpoint on the same split; write per-checkpoint files and the comparison."""
    checkpoints = ([resolve_checkpoint(c, cfg.run_dir) for c in cfg.checkpoints] if cfg.checkpoints
                   else [resolve_checkpoint(None, cfg.run_dir)])
    device = resolve_device(cfg.device)
    metadata = [read_metadata(c) for c in checkpoints]
    classes = ClassTable.from_dict(metadata[0]["classes"])
    for checkpoint, meta in zip(checkpoints, metadata):
        if tuple(meta["classes"]["names"]) != classes.names:
            raise ValueError(f"{checkpoint}: classes {meta['classes']['names']} differ from the first "
                             f"checkpoint's {list(classes.names)}; compare networks of one class table")
    root, layout = _dataset(cfg.data, metadata[0])
    try:
        stored = read_class_file(root)
    except ValueError as err:
        raise ConfigError(f"data.root: {err}") from None
    if stored is not None and stored.names != classes.names:
        raise ConfigError(f"data.root: {root / CLASSES_FILE} has the classes {list(stored.names)} but the "
                          f"checkpoint {checkpoints[0]} was trained on {list(classes.names)}")
    samples = read_samples(root, cfg.data.split, layout)[: cfg.data.max_images]
    models = [m["model"] for m in metadata]
    labels = _labels(checkpoints, models, cfg.names)
    out_dir = Path(cfg.output_dir)
    entries, results = [], []
    for checkpoint, label in zip(checkpoints, labels):
        entry, result = evaluate_checkpoint(checkpoint, label, cfg, samples=samples, classes=classes,
                                            device=device)
        _write_checkpoint_outputs(entry, result, classes, out_dir / _slug(label))
        entries.append(entry)
        results.append(result)
        fps = entry["speed"]["fps"] if entry["speed"] else float("nan")
        metrics = entry["metrics"]
        ious = (f"furrow IoU {metrics['furrow_iou']:.4f}" if "furrow_iou" in metrics else
                ", ".join(f"{name} IoU {per['iou']:.4f}" for name, per in metrics["per_class"].items()))
        print(f"{label}: OA {metrics['overall_accuracy']:.4f}, mIoU {metrics['miou']:.4f}, {ious}, "
              f"{entry['params'] / 1e6:.2f} M params, {fps:.2f} FPS on {entry['device']}")
    if len(entries) > 1 and cfg.examples:
        images, truths, _ = zip(*results[0].examples)
        predictions = {e["label"]: [p for _, _, p in r.examples] for e, r in zip(entries, results)}
        plot_overlays(images, truths, predictions, classes=classes, path=out_dir / "comparison_overlays.png")
    context = {"dataset": str(root), "split": cfg.data.split, "images": len(samples),
               "profile_size": cfg.profile.input_size, "device": device_name(device), "config": to_plain(cfg)}
    paths = write_comparison(entries, classes.names, out_dir=out_dir, context=context)
    print(paths["markdown"].read_text())
    print(f"tables -> {paths['markdown']}, {paths['csv']}, {paths['json']}; pictures under {out_dir}/")
    return {"entries": entries, "paths": {k: str(v) for k, v in paths.items()}, "context": context,
            "confusion_matrices": [np.asarray(r.confusion) for r in results]}
