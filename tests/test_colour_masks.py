"""Colour-coded masks -> project layout (datasets.colour_masks), and a 3-class table end to end."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from PIL import Image
from seg_data import tiny_train_config

from core.classes import IGNORE_LABEL, ClassTable
from core.config import ConfigError
from datasets.colour_masks import ConversionError, convert_folder, main, read_class_table
from datasets.folder import read_class_file, read_samples
from datasets.segmentation import SegmentationDataset
from engine import trainer as trainer_module
from engine.checkpoint import read_metadata
from engine.config import ClassesConfig, LossConfig, TrainConfig
from engine.schedule import ScheduleConfig
from evaluation.pipeline import EvaluateConfig, ProfileConfig, run_evaluation

REPO = Path(__file__).resolve().parents[1]
FIELD = ClassTable(("soil", "crop", "weed"), ((0, 0, 0), (0, 255, 0), (255, 0, 0)))
H, W = 24, 32


def _ids(seed: int) -> np.ndarray:
    """Soil everywhere, a crop block and a weed block whose places depend on ``seed``."""
    ids = np.zeros((H, W), np.uint8)
    r, c = 2 + seed % 5, 3 + (3 * seed) % 9
    ids[r : r + 8, c : c + 6] = FIELD.id("crop")
    ids[14:20, 20 + seed % 6 :] = FIELD.id("weed")
    return ids


def _write_image(path: Path, seed: int) -> None:
    rng = np.random.default_rng(seed)
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), rng.integers(0, 256, (H, W, 3), np.uint8))


def _write_rgb_mask(path: Path, ids: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    rgb = np.asarray(FIELD.palette, np.uint8)[ids]
    cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))


def _write_palette_mask(path: Path, ids: np.ndarray) -> None:
    """A palette PNG whose indices are NOT the class ids (index 0 = weed red, 1 = soil, 2 = crop)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    index_of_class = np.array([1, 2, 0], np.uint8)
    picture = Image.fromarray(index_of_class[ids], mode="P")
    picture.putpalette([255, 0, 0, 0, 0, 0, 0, 255, 0] + [0] * (253 * 3))
    picture.save(path)
    assert Image.open(path).mode == "P"


def _field_set(root: Path, count: int = 6) -> tuple[Path, Path, dict[str, np.ndarray]]:
    """``count`` images ``NNN_image.png`` with masks ``NNN_annotation.png``, odd ones as palette PNGs."""
    truth = {}
    for i in range(1, count + 1):
        name, ids = f"{i:03d}", _ids(i)
        _write_image(root / "images" / f"{name}_image.png", i)
        write = _write_palette_mask if i % 2 else _write_rgb_mask
        write(root / "masks" / f"{name}_annotation.png", ids)
        truth[name] = ids
    return root / "images", root / "masks", truth


def _convert(images: Path, masks: Path, out: Path, **options) -> dict:
    options.setdefault("ratios", (0.5, 0.34, 0.16))
    return convert_folder(images, masks, out, FIELD, "_image", "_annotation", progress=False, **options)


def test_rgb_and_palette_masks_become_class_ids(tmp_path):
    images, masks, truth = _field_set(tmp_path / "src")
    report = _convert(images, masks, tmp_path / "out")
    out = tmp_path / "out"
    for name, ids in truth.items():
        label = cv2.imread(str(out / "labels" / f"{name}.png"), cv2.IMREAD_UNCHANGED)
        assert label.dtype == np.uint8 and label.ndim == 2
        np.testing.assert_array_equal(label, ids, err_msg=name)
        # the image is the source file, unchanged
        assert (out / "images" / f"{name}.png").read_bytes() == (images / f"{name}_image.png").read_bytes()
    counts = np.bincount(np.concatenate([t.ravel() for t in truth.values()]), minlength=3)
    assert report["class_pixels"] == dict(zip(FIELD.names, counts.tolist()))
    assert report["ignored_pixels"] == 0 and report["unknown_colours"] == {}
    assert read_class_file(out) == FIELD
    rows = (out / "splits.csv").read_text().splitlines()
    assert rows[0] == "name,split,greenhouse,growth_stage" and len(rows) == 1 + len(truth)
    assert {s: len(read_samples(out, s)) for s in ("train", "val", "test")} == report["split_counts"]
    assert report["split_counts"] == {"train": 3, "val": 2, "test": 1}
    assert json.loads((out / "conversion.json").read_text())["class_pixels"] == report["class_pixels"]


def test_unknown_colours_are_reported_with_pixel_counts(tmp_path):
    images, masks, truth = _field_set(tmp_path / "src", count=3)
    rgb = np.asarray(FIELD.palette, np.uint8)[truth["002"]]
    rgb[0, :5] = (10, 20, 30)
    rgb[1, :3] = (255, 255, 255)
    cv2.imwrite(str(masks / "002_annotation.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    with pytest.warns(UserWarning) as caught:
        report = _convert(images, masks, tmp_path / "out")
    (message,) = [str(w.message) for w in caught if "002_annotation.png" in str(w.message)]
    assert "(10, 20, 30) x 5 px" in message and "(255, 255, 255) x 3 px" in message and "\n" not in message
    assert report["unknown_colours"] == {"002": {"10,20,30": 5, "255,255,255": 3}}
    label = cv2.imread(str(tmp_path / "out" / "labels" / "002.png"), cv2.IMREAD_UNCHANGED)
    assert (label[0, :5] == IGNORE_LABEL).all() and (label[1, :3] == IGNORE_LABEL).all()
    assert report["ignored_pixels"] == 8

    # white declared "not labelled": only the other colour is reported
    with pytest.warns(UserWarning, match=r"\(10, 20, 30\) x 5 px") as caught:
        _convert(images, masks, tmp_path / "out2", ignore_colours=[(255, 255, 255)])
    assert not any("255, 255, 255" in str(w.message) for w in caught)

    with pytest.raises(ConversionError, match=r"002_annotation\.png: .*\(10, 20, 30\) x 5 px.*--strict"):
        _convert(images, masks, tmp_path / "out3", strict=True)
    assert not (tmp_path / "out3").exists()  # nothing half-written


def test_one_line_errors_name_the_file(tmp_path, capsys):
    images, masks, _ = _field_set(tmp_path / "src", count=3)
    out = tmp_path / "out"
    _convert(images, masks, out)
    before = (out / "splits.csv").read_text()

    cv2.imwrite(str(masks / "002_annotation.png"), np.zeros((H + 1, W, 3), np.uint8))
    with pytest.raises(
        ConversionError, match=r"002_annotation\.png: mask is 32x25 but its image .*002_image\.png is 32x24"
    ):
        _convert(images, masks, out)
    assert (out / "splits.csv").read_text() == before  # the previous data set is intact

    (masks / "002_annotation.png").unlink()
    with pytest.raises(ConversionError, match=r"002_image\.png: no mask .*002_annotation\.png"):
        _convert(images, masks, out)

    (masks / "002_annotation.png").write_bytes(b"not a png")
    with pytest.raises(ValueError, match=r"002_annotation\.png: cannot decode"):
        _convert(images, masks, out)

    # the command line: one line on stderr, exit status 2 (core.cli)
    argv = [
        str(images),
        str(masks),
        str(tmp_path / "cli"),
        "--image-suffix",
        "_image",
        "--mask-suffix",
        "_annotation",
        "--no-progress",
    ]
    capsys.readouterr()
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    text = capsys.readouterr().err.splitlines()[-1]  # after the warnings about unknown colours
    assert exit_info.value.code == 2
    assert text.startswith("python -m datasets.colour_masks: ") and "002_annotation.png" in text

    with pytest.raises(ConversionError, match="not a data set folder"):
        _convert(images, masks, tmp_path / "src")  # never replaces a folder that is not a data set


def test_split_file_numbers_duplicates_and_val_share(tmp_path):
    images, masks, _ = _field_set(tmp_path / "src", count=6)
    splits = tmp_path / "split.yaml"
    splits.write_text("train: [1, 2, 3, 4, 5]\ntest: [5, '006']\n")
    with pytest.warns(UserWarning, match=r"005 \(train and test\) listed in two splits"):
        report = _convert(images, masks, tmp_path / "out", splits=splits, val_ratio=0.25)
    assert report["split_counts"] == {"train": 3, "val": 1, "test": 2}
    assert {s.name for s in read_samples(tmp_path / "out", "test")} == {"005", "006"}

    splits.write_text("train: [1, 2]\nval: [3]\ntest: [4]\n")
    with pytest.warns(UserWarning, match="2 images are in no split"):
        report = _convert(images, masks, tmp_path / "out", splits=splits)
    assert report["split_counts"] == {"train": 2, "val": 1, "test": 1} and report["left_out"] == [
        "005",
        "006",
    ]

    splits.write_text("train: [1, 7]\ntest: [2]\n")
    with pytest.raises(ConversionError, match=r"split\.yaml: train entries \[7\] match no image"):
        _convert(images, masks, tmp_path / "out", splits=splits)


def test_class_table_files(tmp_path):
    assert read_class_table(REPO / "conf" / "dataset" / "cwfid.yaml") == FIELD  # read under classes:
    bad = tmp_path / "bad.yaml"
    bad.write_text("names: [soil, crop]\npalette: [[0, 0, 0], [0, 0, 0]]\n")
    with pytest.raises(ConversionError, match=r"bad\.yaml: 'crop' and 'soil' share the colour"):
        read_class_table(bad)
    bad.write_text("names: [soil, crop]\npalette: [[0, 0, 0], [0, 300, 0]]\n")
    with pytest.raises(ConversionError, match=r"bad\.yaml: colour of 'crop' must be \[r, g, b\]"):
        read_class_table(bad)


def _three_class_config(data: Path, run_dir: Path, classes: ClassesConfig) -> TrainConfig:
    cfg = tiny_train_config(
        data,
        run_dir,
        loss=LossConfig(class_weights="sqrt_inverse_frequency"),
        schedule=ScheduleConfig(max_iters=2, warmup_iters=1),
        val_every=2,
    )
    cfg.dataset.classes = classes
    cfg.dataset.generate_synthetic = False
    return cfg


def test_three_class_table_trains_evaluates_without_furrow(tmp_path):
    images, masks, truth = _field_set(tmp_path / "src", count=6)
    data = tmp_path / "data"
    _convert(images, masks, data)
    samples = read_samples(data, "train")
    item = SegmentationDataset(samples, len(FIELD), [32, 32])[0]
    assert item["label"].max() <= 2 and set(item["label"].unique().tolist()) <= {0, 1, 2}

    # forgetting dataset.classes (the 4-class greenhouse default) is refused, naming the fix
    with pytest.raises(
        ConfigError,
        match=r"classes\.yaml has the classes \['soil', 'crop', 'weed'\].*"
        r"dataset\.classes\.names=\[soil,crop,weed\]",
    ):
        trainer_module.run_training(_three_class_config(data, tmp_path / "wrong", ClassesConfig()))

    classes = ClassesConfig(names=list(FIELD.names), palette=[list(c) for c in FIELD.palette])
    torch.manual_seed(0)
    summary = trainer_module.run_training(_three_class_config(data, tmp_path / "run", classes))
    meta = read_metadata(tmp_path / "run" / "checkpoints" / "best")
    assert summary["iterations"] == 2 and meta["classes"] == FIELD.to_dict()
    assert len(meta["class_weights"]) == 3 and set(meta["metrics"]["per_class"]) == set(FIELD.names)
    config = json.loads((tmp_path / "run" / "checkpoints" / "best" / "config.json").read_text())
    assert config["id2label"] == {"0": "soil", "1": "crop", "2": "weed"}

    profile = ProfileConfig(input_size=[32, 32], flops=False, fps=False)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        result = run_evaluation(
            EvaluateConfig(
                run_dir=str(tmp_path / "run"),
                output_dir=str(tmp_path / "eval"),
                progress=False,
                examples=1,
                profile=profile,
            )
        )
    (entry,) = result["entries"]
    assert "furrow_iou" not in entry["metrics"] and set(entry["metrics"]["per_class"]) == set(FIELD.names)
    assert entry["metrics"]["pixels"] == sum(truth[s.name].size for s in read_samples(data, "test"))
    table = json.loads((tmp_path / "eval" / "comparison.json").read_text())
    assert "furrow_iou" not in table["columns"]
    assert table["columns"][5:9] == ["miou", "iou_soil", "iou_crop", "iou_weed"]
    assert "| mIoU | IoU soil | IoU crop | IoU weed |" in (tmp_path / "eval" / "comparison.md").read_text()


def test_cwfid_colours_convert_exactly(shared_data, tmp_path):
    """Two real CWFID images: every annotation pixel is a table colour, the counts are the published ones."""
    cwfid = shared_data / "cwfid"
    if not (cwfid / "annotations").is_dir():
        pytest.skip(f"{cwfid} is absent")
    for folder, suffix in (("images", "image"), ("annotations", "annotation")):
        (tmp_path / folder).mkdir()
        for n in ("001", "002"):
            (tmp_path / folder / f"{n}_{suffix}.png").symlink_to(cwfid / folder / f"{n}_{suffix}.png")
    classes = read_class_table(REPO / "conf" / "dataset" / "cwfid.yaml")
    report = convert_folder(
        tmp_path / "images",
        tmp_path / "annotations",
        tmp_path / "out",
        classes,
        "_image",
        "_annotation",
        strict=True,
        progress=False,
    )
    label = cv2.imread(str(tmp_path / "out" / "labels" / "001.png"), cv2.IMREAD_UNCHANGED)
    assert label.shape == (966, 1296)
    assert np.bincount(label.ravel(), minlength=3).tolist() == [1047760, 30589, 173587]  # soil, crop, weed
    assert report["ignored_pixels"] == 0
