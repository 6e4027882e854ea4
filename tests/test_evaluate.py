"""evaluate.py: metrics over a split (hand-made and torchmetrics references), cost, tables, pictures."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from torch import nn
from torchmetrics.classification import (
    MulticlassAccuracy,
    MulticlassF1Score,
    MulticlassJaccardIndex,
    MulticlassPrecision,
    MulticlassRecall,
)

from core.classes import GREENHOUSE, IGNORE_LABEL
from core.preprocess import IMAGENET_MEAN, IMAGENET_STD
from datasets.folder import Sample
from engine.checkpoint import save_checkpoint
from evaluation.pipeline import DataConfig, EvaluateConfig, ProfileConfig, run_evaluation
from evaluation.profiling import gflops, measure_fps, parameter_count
from evaluation.report import comparison_columns
from evaluation.testset import evaluate_split, example_indices
from models.registry import SegmentationModel, SegmentationOutput, build_model
from tests.seg_data import write_folder_dataset

REPO = Path(__file__).resolve().parents[1]
K = len(GREENHOUSE)
STEP = 60  # the oracle images store "class id * STEP" in their red channel


class ColourOracle(SegmentationModel):
    """Predicts the class id written into the red channel of the (normalised) image."""

    name = "oracle"

    def __init__(self) -> None:
        super().__init__()
        self.probe = nn.Parameter(torch.zeros(1))

    def forward(self, pixel_values: torch.Tensor) -> SegmentationOutput:
        red = (pixel_values[:, 0] * IMAGENET_STD[0] + IMAGENET_MEAN[0]) * 255.0
        ids = torch.arange(K, dtype=red.dtype).view(1, K, 1, 1)
        return SegmentationOutput(logits=-(red[:, None] - ids * STEP).abs() + self.probe)


def _write(root: Path, name: str, prediction: np.ndarray, label: np.ndarray) -> Sample:
    """An image whose red channel encodes ``prediction``, and its ground-truth ``label``."""
    image = np.zeros((*prediction.shape, 3), np.uint8)
    image[..., 0] = prediction * STEP
    (root / "images").mkdir(parents=True, exist_ok=True)
    (root / "labels").mkdir(exist_ok=True)
    cv2.imwrite(str(root / "images" / f"{name}.png"), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    cv2.imwrite(str(root / "labels" / f"{name}.png"), label)
    return Sample(name, root / "images" / f"{name}.png", root / "labels" / f"{name}.png", "test")


def _evaluate(samples: list[Sample], input_size: list[int] | None = None, examples: int = 0):
    size = input_size or list(cv2.imread(str(samples[0].label), cv2.IMREAD_UNCHANGED).shape)
    return evaluate_split(ColourOracle(), samples, GREENHOUSE, input_size=size, mean=IMAGENET_MEAN,
                          std=IMAGENET_STD, device=torch.device("cpu"), batch_size=2, examples=examples,
                          progress=False)


def test_hand_made_confusion_matrix_and_metrics(tmp_path: Path) -> None:
    bg, bed, furrow, path = (GREENHOUSE.id(n) for n in GREENHOUSE.names)
    ign = IGNORE_LABEL
    label = np.array([[bg, bg, bed, bed, bed], [furrow, furrow, furrow, path, ign]], np.uint8)
    pred = np.array([[bg, bed, bed, bed, furrow], [furrow, furrow, bed, path, bg]], np.uint8)
    result = _evaluate([_write(tmp_path, "a", pred, label)])
    expected = np.zeros((K, K), np.int64)
    pairs = [(bg, bg), (bg, bed), (bed, bed), (bed, bed), (bed, furrow), (furrow, furrow), (furrow, furrow),
             (furrow, bed), (path, path)]
    for t, p in pairs:
        expected[t, p] += 1  # the ignored pixel (predicted background) is not counted
    np.testing.assert_array_equal(result.confusion, expected)
    m, per = result.metrics, result.metrics["per_class"]
    assert m["pixels"] == 9
    assert m["overall_accuracy"] == pytest.approx(6 / 9)
    # IoU = TP / (TP + FP + FN): background 1/2, bed 2/5, furrow 2/4, path 1/1.
    assert [per[n]["iou"] for n in GREENHOUSE.names] == pytest.approx([1 / 2, 2 / 5, 2 / 4, 1.0])
    assert m["miou"] == pytest.approx((1 / 2 + 2 / 5 + 2 / 4 + 1) / 4)
    assert m["furrow_iou"] == pytest.approx(0.5)
    assert per["planting_bed"]["accuracy"] == pytest.approx(2 / 3)  # recall
    assert per["planting_bed"]["precision"] == pytest.approx(2 / 4)
    assert per["planting_bed"]["f1"] == pytest.approx(2 * 2 / (3 + 4))
    assert per["furrow"]["precision"] == pytest.approx(2 / 3)


def test_metrics_agree_with_torchmetrics(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    labels, preds, samples = [], [], []
    for i in range(5):
        label = rng.integers(0, K, (24, 32)).astype(np.uint8)
        label[rng.random(label.shape) < 0.1] = IGNORE_LABEL
        noise = rng.integers(0, K, label.shape)
        pred = np.where(rng.random(label.shape) < 0.6, np.minimum(label, K - 1), noise).astype(np.uint8)
        samples.append(_write(tmp_path, f"im{i}", pred, label))
        labels.append(label)
        preds.append(pred)
    m = _evaluate(samples).metrics
    target, prediction = torch.from_numpy(np.stack(labels)).long(), torch.from_numpy(np.stack(preds)).long()
    reference = {
        "iou": MulticlassJaccardIndex(K, average="none", ignore_index=IGNORE_LABEL),
        "accuracy": MulticlassRecall(K, average="none", ignore_index=IGNORE_LABEL),
        "precision": MulticlassPrecision(K, average="none", ignore_index=IGNORE_LABEL),
        "f1": MulticlassF1Score(K, average="none", ignore_index=IGNORE_LABEL),
    }
    for key, metric in reference.items():
        ours = [m["per_class"][n][key] for n in GREENHOUSE.names]
        np.testing.assert_allclose(ours, metric(prediction, target).numpy(), rtol=1e-6, err_msg=key)
    oa = MulticlassAccuracy(K, average="micro", ignore_index=IGNORE_LABEL)(prediction, target)
    assert m["overall_accuracy"] == pytest.approx(float(oa))
    miou = MulticlassJaccardIndex(K, average="macro", ignore_index=IGNORE_LABEL)(prediction, target)
    assert m["miou"] == pytest.approx(float(miou))


def test_logits_are_scored_at_the_label_resolution(tmp_path: Path) -> None:
    label = np.repeat(np.array([[0, 1, 2, 3]], np.uint8), 8, axis=1).repeat(16, axis=0)  # 16 x 32
    result = _evaluate([_write(tmp_path, "wide", label, label)], input_size=[8, 16], examples=1)
    assert result.confusion.sum() == label.size
    assert result.metrics["overall_accuracy"] > 0.9  # only pixels at class borders can differ
    image, kept_label, prediction = result.examples[0]
    assert prediction.shape == kept_label.shape == label.shape and image.shape == (16, 32, 3)


def test_example_indices_spread_over_the_split() -> None:
    assert example_indices(10, 4) == {0, 3, 6, 9}
    assert example_indices(2, 4) == {0, 1}
    assert example_indices(5, 0) == set()


def test_parameters_and_flops_of_a_known_convolution() -> None:
    class Conv(SegmentationModel):
        def __init__(self) -> None:
            super().__init__()
            self.conv = nn.Conv2d(3, K, kernel_size=3, padding=1)

        def forward(self, pixel_values: torch.Tensor) -> SegmentationOutput:
            return SegmentationOutput(logits=self.conv(pixel_values))

    model = Conv()
    assert parameter_count(model) == 3 * K * 9 + K
    # One multiply-add per weight and output pixel, counted as 2 FLOPs.
    assert gflops(model, (48, 64)) == pytest.approx(2 * 3 * K * 9 * 48 * 64 / 1e9)
    speed = measure_fps(model, (48, 64), "cpu", warmup=1, repeats=3)
    assert speed["fps"] == pytest.approx(1 / speed["median_s"]) and speed["repeats"] == 3
    assert speed["min_s"] <= speed["median_s"] <= speed["max_s"]
    assert "threads" in speed["device"] and speed["input_size"] == [48, 64]


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A tiny dataset and two train.py-like run folders holding random networks trained on it."""
    root = tmp_path_factory.mktemp("evaluate")
    data = write_folder_dataset(root / "data", {"train": 1, "val": 1, "test": 3}, size=(48, 64))
    for run, name, options in [("segformer_b0", "segformer_b0", {}),
                               ("deeplab", "deeplabv3plus", {"encoder": "resnet18"})]:
        torch.manual_seed(0)
        metadata = {"classes": GREENHOUSE.to_dict(), "mean": list(IMAGENET_MEAN), "std": list(IMAGENET_STD),
                    "input_size": [32, 64], "step": 1,
                    "config": {"dataset": {"root": str(data), "layout": "folder"}}}
        save_checkpoint(root / run / "checkpoints" / "best", build_model(name, K, **options), metadata)
    return root


def _config(runs: Path, out: str, **kwargs) -> EvaluateConfig:
    profile = ProfileConfig(input_size=[64, 96], warmup=1, repeats=2)
    return EvaluateConfig(run_dir=str(runs / "segformer_b0"), output_dir=str(runs / out), progress=False,
                          profile=profile, examples=2, **kwargs)


def test_evaluate_latest_checkpoint_by_default(runs: Path) -> None:
    result = run_evaluation(_config(runs, "default"))
    (entry,) = result["entries"]
    assert entry["checkpoint"] == str(runs / "segformer_b0" / "checkpoints" / "best")
    assert entry["metrics"]["pixels"] == 3 * 48 * 64
    assert entry["params"] == parameter_count(build_model("segformer_b0", K))
    assert entry["gflops"] > 0 and entry["speed"]["fps"] > 0 and entry["speed"]["input_size"] == [64, 96]
    folder = runs / "default" / "segformer_b0"
    for name in ("metrics.json", "confusion_matrix.csv", "confusion_matrix.png", "overlays.png"):
        assert (folder / name).is_file(), name
    with (folder / "confusion_matrix.csv").open() as f:
        counts = [[int(v) for v in row[1:]] for row in list(csv.reader(f))[1:]]
    assert counts == entry["confusion_matrix"] and sum(map(sum, counts)) == 3 * 48 * 64
    assert cv2.imread(str(folder / "overlays.png")) is not None


def test_several_checkpoints_give_one_comparison_table(runs: Path) -> None:
    checkpoints = [str(runs / "segformer_b0"), str(runs / "deeplab" / "checkpoints" / "best")]
    cfg = _config(runs, "compare", checkpoints=checkpoints,
                  names=["SegFormer-B0", "DeepLabV3+"], data=DataConfig(max_images=2))
    result = run_evaluation(cfg)
    out = runs / "compare"
    table = json.loads((out / "comparison.json").read_text())
    assert [row["model"] for row in table["rows"]] == ["SegFormer-B0", "DeepLabV3+"]
    assert table["columns"] == comparison_columns(GREENHOUSE.names)
    assert table["context"]["images"] == 2
    with (out / "comparison.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [r["model"] for r in rows] == ["SegFormer-B0", "DeepLabV3+"]
    for row, entry in zip(rows, result["entries"]):
        assert float(row["miou"]) == pytest.approx(entry["metrics"]["miou"])
        assert float(row["furrow_iou"]) == pytest.approx(entry["metrics"]["per_class"]["furrow"]["iou"])
        assert float(row["params_m"]) == pytest.approx(entry["params"] / 1e6)
    markdown = (out / "comparison.md").read_text()
    assert "| model | params (M) | GFLOPs | FPS | OA | mIoU | furrow IoU |" in markdown
    assert "SegFormer-B0" in markdown and "DeepLabV3+" in markdown
    assert (out / "comparison_overlays.png").is_file()
    assert (out / "SegFormer-B0" / "metrics.json").is_file()
    assert (out / "DeepLabV3" / "metrics.json").is_file()


def test_checkpoints_of_another_class_table_are_refused(runs: Path, tmp_path: Path) -> None:
    other = {"classes": {"names": ["a", "b"], "palette": [[0, 0, 0], [9, 9, 9]]}, "mean": list(IMAGENET_MEAN),
             "std": list(IMAGENET_STD), "input_size": [32, 64]}
    save_checkpoint(tmp_path / "two", build_model("segformer_b0", 2), other)
    cfg = _config(runs, "mixed", checkpoints=[str(runs / "segformer_b0"), str(tmp_path / "two")])
    with pytest.raises(ValueError, match="differ from the first"):
        run_evaluation(cfg)
    assert not (runs / "mixed").exists()  # refused before any work


# evaluate.py without a checkpoint: tests/test_cli_errors.py, row evaluate-no-checkpoint


def test_bad_config_values_name_the_key() -> None:
    from core.config import ConfigError

    with pytest.raises(ConfigError, match="data.split"):
        DataConfig(split="training")
    with pytest.raises(ConfigError, match="names"):
        EvaluateConfig(checkpoints=["a", "b"], names=["only one"])
    with pytest.raises(ConfigError, match="profile.repeats"):
        ProfileConfig(repeats=0)
