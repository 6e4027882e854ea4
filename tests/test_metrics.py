import numpy as np
import pytest
import torch

from core.metrics import confusion_matrix, segmentation_metrics


def test_confusion_matrix_ignores_255():
    target = torch.tensor([[0, 1, 255], [2, 2, 1]])
    pred = torch.tensor([[0, 2, 3], [2, 1, 1]])
    cm = confusion_matrix(target, pred, 4)
    expected = np.zeros((4, 4), int)
    expected[0, 0] = 1
    expected[1, 2] = 1
    expected[1, 1] = 1
    expected[2, 2] = 1
    expected[2, 1] = 1
    np.testing.assert_array_equal(cm, expected)


def test_metrics_by_hand():
    # truth rows, prediction columns
    cm = np.array([[5, 1, 0], [2, 6, 2], [0, 0, 0]])
    m = segmentation_metrics(cm, ("a", "b", "c"))
    assert m["overall_accuracy"] == pytest.approx(11 / 16)
    assert m["per_class"]["a"]["iou"] == pytest.approx(5 / (6 + 7 - 5))
    assert m["per_class"]["b"]["iou"] == pytest.approx(6 / (10 + 7 - 6))
    assert m["per_class"]["b"]["precision"] == pytest.approx(6 / 7)
    assert m["per_class"]["b"]["accuracy"] == pytest.approx(6 / 10)
    assert m["per_class"]["a"]["f1"] == pytest.approx(2 * 5 / (6 + 7))
    # class c: absent from truth, predicted twice -> IoU 0, recall undefined
    assert m["per_class"]["c"]["iou"] == 0.0
    assert np.isnan(m["per_class"]["c"]["accuracy"])
    assert m["miou"] == pytest.approx((5 / 8 + 6 / 11 + 0) / 3)


def test_target_out_of_range_raises():
    with pytest.raises(ValueError, match="outside"):
        confusion_matrix(torch.tensor([4]), torch.tensor([0]), 4)
