"""Dataset readers (project and mmseg layouts), label checks, augmentation, LabelMe (issue 3)."""

from __future__ import annotations

import base64
import json
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from seg_data import write_folder_dataset

from core.classes import GREENHOUSE, IGNORE_LABEL
from datasets.augment import AugmentConfig
from datasets.folder import read_samples
from datasets.labelme import assign_splits, convert_folder
from datasets.segmentation import SegmentationDataset
from datasets.statistics import class_pixel_counts

REPO = Path(__file__).resolve().parents[1]
K = len(GREENHOUSE)


@pytest.fixture()
def folder(tmp_path) -> Path:
    return write_folder_dataset(tmp_path / "data", {"train": 4, "val": 2, "test": 1}, size=(32, 48))


def test_folder_layout_splits_and_groups(folder):
    train = read_samples(folder, "train")
    assert [s.name for s in train] == [f"train_{i:03d}" for i in range(4)]
    assert train[0].group == "gh_train/7" and train[0].image.suffix == ".png"
    assert len(read_samples(folder, "val")) == 2
    with pytest.raises(ValueError, match="split"):
        read_samples(folder, "holdout")


def test_mmseg_layout(folder, tmp_path):
    root = tmp_path / "mmseg"
    for split in ("train", "val"):
        (root / "img_dir" / split).mkdir(parents=True)
        (root / "ann_dir" / split).mkdir(parents=True)
        for s in read_samples(folder, split):
            shutil.copy(s.image, root / "img_dir" / split / f"{s.name}.png")
            shutil.copy(s.label, root / "ann_dir" / split / f"{s.name}.png")
    samples = read_samples(root, "train")
    assert len(samples) == 4 and samples[0].label.parent.name == "train"
    dataset = SegmentationDataset(samples, K, [32, 48])
    assert dataset[0]["image"].shape == (32, 48, 3)


def test_label_value_out_of_range_names_the_file(folder):
    bad = folder / "labels" / "train_002.png"
    label = cv2.imread(str(bad), cv2.IMREAD_UNCHANGED)
    label[0, 0] = 7
    cv2.imwrite(str(bad), label)
    dataset = SegmentationDataset(read_samples(folder, "train"), K, [32, 48])
    with pytest.raises(ValueError, match=r"train_002\.png.*\[7\]"):
        dataset[2]
    with pytest.raises(ValueError, match=r"train_002\.png"):
        class_pixel_counts(dataset.samples, K, cache_dir=None)


def test_corrupt_image_names_the_file(folder):
    (folder / "images" / "train_001.png").write_bytes(b"\x89PNG\r\n\x1a\n not really")
    dataset = SegmentationDataset(read_samples(folder, "train"), K, [32, 48])
    with pytest.raises(ValueError, match=r"train_001\.png: cannot decode"):
        dataset[1]


def test_missing_split_columns_names_the_file(folder):
    (folder / "splits.csv").write_text("name,split\ntrain_000,train\n")
    with pytest.raises(ValueError, match=r"splits\.csv: missing columns \['greenhouse', 'growth_stage'\]"):
        read_samples(folder, "train")


def test_augmentation_keeps_labels_valid_and_is_reproducible(folder):
    samples = read_samples(folder, "train")
    dataset = SegmentationDataset(samples, K, [32, 48], AugmentConfig())
    a, b = dataset[(0, 123)], dataset[(0, 123)]
    assert (a["image"] == b["image"]).all() and (a["label"] == b["label"]).all()
    values = set()
    for seed in range(12):
        values |= set(np.unique(dataset[(1, seed)]["label"].numpy()).tolist())
    # Nearest interpolation invents no ids; rotated-in corners are ignore.
    assert values <= {0, 1, 2, 3, IGNORE_LABEL} and IGNORE_LABEL in values
    plain = SegmentationDataset(samples, K, [32, 48])
    assert not (dataset[(0, 5)]["image"] == plain[0]["image"]).all()


def test_offline_expansion_is_fixed_and_keeps_the_original(folder):
    samples = read_samples(folder, "train")
    expanded = SegmentationDataset(samples, K, [32, 48], AugmentConfig(), expansion=5, offline=True)
    plain = SegmentationDataset(samples, K, [32, 48])
    assert len(expanded) == 20
    assert (expanded[(1, 99)]["image"] == plain[1]["image"]).all()  # copy 0 = original
    copy = len(samples) * 3 + 1  # the fourth copy of image 1: same whatever the sampler's seed
    assert (expanded[(copy, 1)]["label"] == expanded[(copy, 2)]["label"]).all()
    assert not (expanded[(copy, 1)]["image"] == plain[1]["image"]).all()


def _window(full: np.ndarray, crop: np.ndarray) -> tuple[int, int] | None:
    """Where ``crop`` lies in ``full`` (top-left corner), or None."""
    h, w = crop.shape[:2]
    for y in range(full.shape[0] - h + 1):
        for x in range(full.shape[1] - w + 1):
            if np.array_equal(full[y : y + h, x : x + w], crop):
                return y, x
    return None


def test_training_crops_are_windows_that_move_with_the_seed(folder):
    samples = read_samples(folder, "train")
    plain = SegmentationDataset(samples, K, [32, 48])
    cropped = SegmentationDataset(samples, K, [32, 48], crop_size=[16, 32])
    full, a = plain[2], cropped[(2, 7)]
    assert a["image"].shape == (16, 32, 3) and a["label"].shape == (16, 32)
    corner = _window(full["image"].numpy(), a["image"].numpy())
    assert corner is not None  # a window of the resized image, label cut at the same place
    y, x = corner
    assert (a["label"] == full["label"][y : y + 16, x : x + 32]).all()
    assert (cropped[(2, 7)]["image"] == a["image"]).all()  # reproducible per seed
    corners = {_window(full["image"].numpy(), cropped[(2, s)]["image"].numpy()) for s in range(8)}
    assert len(corners) > 1
    # with offline copies, copy 0 stays un-augmented but its window still moves per epoch
    expanded = SegmentationDataset(samples, K, [32, 48], AugmentConfig(), 5, True, crop_size=[16, 32])
    assert _window(full["image"].numpy(), expanded[(2, 3)]["image"].numpy()) is not None


def test_class_pixel_counts_and_cache(folder, tmp_path):
    samples = read_samples(folder, "train")
    truth = np.zeros(K, np.int64)
    for s in samples:
        truth += np.bincount(cv2.imread(str(s.label), cv2.IMREAD_UNCHANGED).ravel(), minlength=K)
    cache = tmp_path / "cache"
    np.testing.assert_array_equal(class_pixel_counts(samples, K, cache), truth)
    assert len(list(cache.glob("*.json"))) == 1
    np.testing.assert_array_equal(class_pixel_counts(samples, K, cache), truth)  # from the cache


def _labelme(path: Path, image: np.ndarray, shapes: list[dict], embed: bool) -> None:
    ok, png = cv2.imencode(".png", cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    doc = {
        "version": "5.4.1",
        "shapes": shapes,
        "imageHeight": image.shape[0],
        "imageWidth": image.shape[1],
        "imagePath": path.with_suffix(".png").name,
        "imageData": None,
    }
    if embed:
        doc["imageData"] = base64.b64encode(png.tobytes()).decode()
    else:
        path.with_suffix(".png").write_bytes(png.tobytes())
    path.write_text(json.dumps(doc))


def test_labelme_conversion(tmp_path):
    src = tmp_path / "labelme"
    image = np.full((20, 30, 3), 90, np.uint8)
    shapes = [
        {"label": "Planting surface", "shape_type": "rectangle", "points": [[0, 0], [29, 9]]},
        {"label": "ridge", "shape_type": "polygon", "points": [[10, 0], [14, 0], [14, 19], [10, 19]]},
        {"label": "paved path", "shape_type": "circle", "points": [[25, 15], [25, 18]]},
    ]
    for group in ("gh1_d7", "gh2_d14"):
        (src / group).mkdir(parents=True)
        _labelme(src / group / "a.json", image, shapes, embed=group == "gh1_d7")
    out = convert_folder(src, tmp_path / "out")
    label = cv2.imread(str(out / "labels" / "gh1_d7__a.png"), cv2.IMREAD_UNCHANGED)
    assert label[5, 2] == GREENHOUSE.id("planting_bed")
    assert label[15, 12] == label[5, 12] == GREENHOUSE.id("furrow")  # drawn later, on top
    assert label[15, 25] == GREENHOUSE.id("paved_path") and label[15, 2] == GREENHOUSE.id("background")
    assert (cv2.imread(str(out / "images" / "gh2_d14__a.png")) == 90).all()
    rows = (out / "splits.csv").read_text().splitlines()
    assert rows[0] == "name,split,greenhouse,growth_stage" and len(rows) == 3
    assert len(read_samples(out, "train")) >= 1
    shapes.append({"label": "tractor", "shape_type": "polygon", "points": [[0, 0], [1, 0], [1, 1]]})
    _labelme(src / "gh1_d7" / "a.json", image, shapes, embed=True)
    with pytest.raises(ValueError, match=r"a\.json: shape label 'tractor'"):
        convert_folder(src, tmp_path / "out2")


def test_group_splits_keep_groups_whole():
    groups = [f"g{i // 10}" for i in range(100)]
    split_of = assign_splits(groups, (0.7, 0.2, 0.1), seed=3)
    counts = {s: sum(split_of[g] == s for g in groups) for s in ("train", "val", "test")}
    assert counts == {"train": 70, "val": 20, "test": 10}


def test_transformers_imports_beside_our_datasets_package():
    """Our top-level ``datasets`` must not break transformers (docs/design.md, "Known pitfalls")."""
    code = (
        "import datasets.folder, transformers; "
        "from transformers import SegformerForSemanticSegmentation; "
        "import datasets; print(datasets.__file__)"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, check=True, timeout=300
    )
    assert Path(out.stdout.strip()).parent == REPO / "datasets"
