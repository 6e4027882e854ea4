"""From the dataset config to training and validation loaders (shared by every rank)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch
from torch.utils.data import DataLoader, Subset

from core.config import ConfigError
from datasets.folder import CLASSES_FILE, Sample, read_class_file, read_samples
from datasets.segmentation import SegmentationDataset
from engine.config import SYNTHETIC_ROOT, DatasetConfig
from engine.distributed import World, barrier
from engine.sampler import StepSampler

#: Renders a segmentation data set into a folder from the ``dataset.synthetic`` overrides: the
#: twin's, which ``train.py`` passes in (``datasets.synthetic.generate.render_segmentation_dataset``).
DatasetRenderer = Callable[[dict[str, Any], Path], object]


def ensure_dataset(cfg: DatasetConfig, world: World, render: DatasetRenderer | None = None) -> Path:
    """``cfg.root``; when missing and ``generate_synthetic`` is set, rank 0 renders it with ``render``.

    ``generate_synthetic`` null renders only into ``SYNTHETIC_ROOT``: a mistyped root is an
    error, never a new data set rendered there."""
    root = Path(cfg.root)
    generate = cfg.generate_synthetic
    if generate is None:
        generate = root.absolute() == Path(SYNTHETIC_ROOT).absolute()
    if not root.exists() and generate and render is not None:
        if world.is_main:
            print(f"[train] {root} is missing: generating the synthetic greenhouse dataset there (once)")
            render(cfg.synthetic, root)
        barrier(world)
    if not root.exists():
        if generate:
            hint = (" (dataset.generate_synthetic renders the twin's data set there only when the caller "
                    "passes a renderer in, as train.py does)")
        elif cfg.generate_synthetic is None:
            hint = (f" (the twin's data set is rendered on first use only into {SYNTHETIC_ROOT}; "
                    f"give dataset.generate_synthetic=true to render it into {root})")
        else:
            hint = ""
        raise FileNotFoundError(f"dataset.root: {root} does not exist{hint}")
    return root


def check_classes(cfg: DatasetConfig, root: Path) -> None:
    """``ConfigError`` when ``root/classes.yaml`` (datasets.colour_masks writes it) names other classes.

    Without it a 3-class data set would train silently as a 4-class greenhouse network (its ids
    0..2 are valid greenhouse ids too).
    """
    try:
        stored = read_class_file(root)
    except ValueError as err:
        raise ConfigError(f"dataset.root: {err}") from None
    if stored is None or list(stored.names) == list(cfg.classes.names):
        return
    palette = ",".join(f"[{r},{g},{b}]" for r, g, b in stored.palette)
    raise ConfigError(
        f"dataset.classes: {root / CLASSES_FILE} has the classes {list(stored.names)} but "
        f"dataset.classes.names is {list(cfg.classes.names)}; give "
        f"'dataset.classes.names=[{','.join(stored.names)}]' 'dataset.classes.palette=[{palette}]'"
        " (or a conf/dataset/*.yaml holding that table)"
    )


def split_samples(cfg: DatasetConfig, root: Path) -> tuple[list[Sample], list[Sample]]:
    return read_samples(root, cfg.train_split, cfg.layout), read_samples(root, cfg.val_split, cfg.layout)


def train_loader(
    cfg: DatasetConfig, samples: list[Sample], global_batch: int, world: World, seed: int, start_step: int
) -> DataLoader:
    """Endless augmented batches of this rank's share, starting at ``start_step`` (see StepSampler)."""
    dataset = SegmentationDataset(
        samples, len(cfg.classes.names), cfg.input_size, cfg.augment, cfg.expansion, cfg.offline,
        cfg.crop_size,
    )
    sampler = StepSampler(len(dataset), global_batch, world.rank, world.size, seed, start_step)
    return DataLoader(
        dataset,
        batch_size=global_batch // world.size,
        sampler=sampler,
        num_workers=cfg.num_workers,
        pin_memory=world.device.type == "cuda",
        persistent_workers=cfg.num_workers > 0,
        # Its own generator: creating the iterator must not draw from the global RNG, or a
        # resumed run would see different dropout masks than an uninterrupted one.
        generator=torch.Generator().manual_seed(seed),
    )


def val_loader(cfg: DatasetConfig, samples: list[Sample], batch: int, world: World) -> DataLoader:
    """Un-augmented validation images; each rank takes every ``world.size``-th one."""
    dataset = SegmentationDataset(samples, len(cfg.classes.names), cfg.input_size)
    shard = Subset(dataset, list(range(world.rank, len(dataset), world.size)))
    return DataLoader(
        shard,
        batch_size=batch,
        shuffle=False,
        num_workers=cfg.num_workers,
        pin_memory=world.device.type == "cuda",
        persistent_workers=cfg.num_workers > 0,
        generator=torch.Generator().manual_seed(0),
    )
