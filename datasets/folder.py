"""Labelled image folders, project and mmseg layouts (docs/design.md, "Formats: segmentation data sets").

Project layout::

    root/images/NAME.png|jpg   root/labels/NAME.png (uint8 ids, 255 ignore)
    root/splits.csv            name,split,greenhouse,growth_stage (split: train/val/test)
    root/classes.yaml          optional: {names, palette} of the label ids (datasets.colour_masks writes it)

mmseg layout::

    root/img_dir/{train,val,test}/NAME.jpg|png   root/ann_dir/{train,val,test}/NAME.png
"""

from __future__ import annotations

import csv
import os
import warnings
from dataclasses import dataclass
from pathlib import Path

import yaml

from core.classes import ClassTable
from datasets.images import IMAGE_SUFFIXES, find_image, image_size

SPLITS_FILE = "splits.csv"
SPLIT_COLUMNS = ("name", "split", "greenhouse", "growth_stage")
SPLIT_NAMES = ("train", "val", "test")
CLASSES_FILE = "classes.yaml"


@dataclass(frozen=True)
class Sample:
    """One labelled image: its files, its split and its group (greenhouse, growth stage)."""

    name: str
    image: Path
    label: Path
    split: str
    group: str = ""


def check_image_sizes(samples: list[Sample]) -> None:
    """``ValueError`` naming the files when an image and its label differ in size or either is
    not an image file, from the files' headers (cheap: nothing is decoded), so that a training
    run stops before it writes anything rather than at the batch that meets the image."""
    for sample in samples:
        image, label = image_size(sample.image), image_size(sample.label)
        if image != label:
            raise ValueError(
                f"{sample.label}: label size {label} differs from image {sample.image} size {image}"
            )


def detect_layout(root: str | os.PathLike) -> str:
    """``"folder"`` (splits.csv present) or ``"mmseg"`` (img_dir/ present); error otherwise."""
    root = Path(root)
    if (root / SPLITS_FILE).is_file():
        return "folder"
    if (root / "img_dir").is_dir():
        return "mmseg"
    raise FileNotFoundError(
        f"{root}: neither {SPLITS_FILE} (project layout) nor img_dir/ (mmseg layout) found"
    )


def read_samples(root: str | os.PathLike, split: str, layout: str = "auto") -> list[Sample]:
    """The samples of ``split`` under ``root`` in the given (or detected) layout."""
    if split not in SPLIT_NAMES:
        raise ValueError(f"split {split!r} is not one of {SPLIT_NAMES}")
    root = Path(root)
    layout = detect_layout(root) if layout == "auto" else layout
    if layout == "folder":
        samples = [s for s in read_split_file(root) if s.split == split]
    elif layout == "mmseg":
        samples = _read_mmseg(root, split)
    else:
        raise ValueError(f"dataset.layout: unknown layout {layout!r}; choose auto, folder or mmseg")
    if not samples:
        raise ValueError(f"{root}: no {split} images found ({layout} layout)")
    return samples


def read_class_file(root: str | os.PathLike) -> ClassTable | None:
    """The class table stored beside the data (``root/classes.yaml``), or None when there is none."""
    path = Path(root) / CLASSES_FILE
    if not path.is_file():
        return None
    try:
        return ClassTable.from_dict(yaml.safe_load(path.read_text()))
    except (yaml.YAMLError, KeyError, TypeError, ValueError) as err:
        reason = " ".join(str(err).split())
        raise ValueError(f"{path}: not a class table {{names, palette}} ({reason})") from None


def read_split_file(root: Path) -> list[Sample]:
    """All rows of ``root/splits.csv`` as samples; errors name the file and the row."""
    path = root / SPLITS_FILE
    with path.open(newline="") as f:
        reader = csv.DictReader(f)
        missing = [c for c in SPLIT_COLUMNS if c not in (reader.fieldnames or [])]
        if missing:
            raise ValueError(
                f"{path}: missing columns {missing}; the header must be {','.join(SPLIT_COLUMNS)}"
            )
        samples = [_row_sample(root, path, line, row) for line, row in enumerate(reader, start=2)]
    _warn_straddling_groups(path, samples)
    return samples


def _row_sample(root: Path, path: Path, line: int, row: dict[str, str]) -> Sample:
    name, split = row["name"], row["split"]
    if split not in SPLIT_NAMES:
        raise ValueError(f"{path}:{line}: split {split!r} is not one of {SPLIT_NAMES}")
    image = find_image(root / "images", name)
    if image is None:
        raise FileNotFoundError(f"{path}:{line}: no image images/{name}{{{','.join(IMAGE_SUFFIXES)}}}")
    label = root / "labels" / f"{name}.png"
    if not label.is_file():
        raise FileNotFoundError(f"{path}:{line}: no label file {label}")
    return Sample(name, image, label, split, f"{row['greenhouse']}/{row['growth_stage']}")


def _warn_straddling_groups(path: Path, samples: list[Sample]) -> None:
    """The paper keeps each (greenhouse, growth stage) in one split to prevent leakage."""
    splits_of: dict[str, set[str]] = {}
    for s in samples:
        splits_of.setdefault(s.group, set()).add(s.split)
    leaking = sorted(g for g, splits in splits_of.items() if len(splits) > 1)
    if leaking:
        warnings.warn(
            f"{path}: groups {leaking[:5]} appear in more than one split (data leakage)", stacklevel=3
        )


def _read_mmseg(root: Path, split: str) -> list[Sample]:
    image_dir, label_dir = root / "img_dir" / split, root / "ann_dir" / split
    if not image_dir.is_dir():
        return []
    samples = []
    for image in sorted(p for p in image_dir.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES):
        label = label_dir / f"{image.stem}.png"
        if not label.is_file():
            raise FileNotFoundError(f"{image}: no matching label {label}")
        samples.append(Sample(image.stem, image, label, split, split))
    return samples
