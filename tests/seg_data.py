"""Tiny labelled datasets on disk for the training tests (project and mmseg layouts), and the
training config that trains on one in seconds."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from core.classes import GREENHOUSE
from engine.config import DatasetConfig, LossConfig, ModelConfig, TrainConfig
from engine.schedule import OptimizerConfig, ScheduleConfig

#: train.py overrides for a run of two iterations at 32 x 32 on the CPU (the CLI tests' tiny run)
TINY_TRAINING = [
    "dataset.input_size=[32,32]",
    "schedule.max_iters=2",
    "schedule.warmup_iters=1",
    "val_every=2",
    "checkpoint_every=2",
    "batch_size=2",
    "dataset.num_workers=0",
    "progress=false",
]

COLOURS = np.array([[40, 40, 40], [40, 160, 40], [140, 90, 50], [170, 170, 160]], np.uint8)


def scene(rng: np.random.Generator, size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """A paved path at the bottom, then alternating bed / furrow stripes, background at the top."""
    h, w = size
    label = np.zeros((h, w), np.uint8)
    path_top = int(h * rng.uniform(0.7, 0.85))
    label[path_top:] = GREENHOUSE.id("paved_path")
    horizon = int(h * rng.uniform(0.1, 0.25))
    period = int(rng.integers(10, 18))
    cols = (np.arange(w) + int(rng.integers(0, period))) % period
    stripes = np.where(cols < period * 0.7, GREENHOUSE.id("planting_bed"), GREENHOUSE.id("furrow"))
    label[horizon:path_top] = stripes[None, :]
    image = COLOURS[label].astype(np.int16) + rng.integers(-20, 21, (h, w, 3))
    return np.clip(image, 0, 255).astype(np.uint8), label


def write_folder_dataset(
    root: Path, counts: dict[str, int], size: tuple[int, int] = (64, 64), seed: int = 0
) -> Path:
    """images/, labels/ and splits.csv with ``counts[split]`` images per split."""
    rng = np.random.default_rng(seed)
    (root / "images").mkdir(parents=True, exist_ok=True)
    (root / "labels").mkdir(exist_ok=True)
    rows = ["name,split,greenhouse,growth_stage"]
    for split, n in counts.items():
        for i in range(n):
            name = f"{split}_{i:03d}"
            image, label = scene(rng, size)
            cv2.imwrite(str(root / "images" / f"{name}.png"), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
            cv2.imwrite(str(root / "labels" / f"{name}.png"), label)
            rows.append(f"{name},{split},gh_{split},7")
    (root / "splits.csv").write_text("\n".join(rows) + "\n")
    return root


def tiny_train_config(data: Path, run_dir: Path, **overrides) -> TrainConfig:
    """SegFormer-B0 on ``data`` (folder layout, 32 x 32, CPU) for 6 iterations; ``overrides`` set
    top-level fields of the config."""
    cfg = TrainConfig(
        model=ModelConfig(options={}),
        dataset=DatasetConfig(root=str(data), layout="folder", input_size=[32, 32], num_workers=0),
        loss=LossConfig(),
        optimizer=OptimizerConfig(lr=1e-3),
        schedule=ScheduleConfig(max_iters=6, warmup_iters=1),
        batch_size=2,
        val_every=3,
        checkpoint_every=2,
        overlays=1,
        log_every=1,
        device="cpu",
        run_dir=str(run_dir),
        progress=False,
    )
    for key, value in overrides.items():
        setattr(cfg, key, value)
    return cfg
