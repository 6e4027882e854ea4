"""Losses of equations (2)-(5) against hand-computed values, and the class weights (eq. 4)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from torch.nn import functional as F

from losses import SegmentationLoss, dice_loss, inverse_frequency_weights, weighted_cross_entropy

# One image, two classes, three pixels: A = logits (0, 0) truth 0 -> p = (1/2, 1/2);
# B = logits (ln 3, 0) truth 1 -> p = (3/4, 1/4); C is ignored (255) with wild logits.
LOGITS = torch.tensor([[[[0.0, math.log(3.0), 9.0]], [[0.0, 0.0, -9.0]]]])
TARGET = torch.tensor([[[0, 1, 255]]])
WEIGHTS = torch.tensor([1.0, 2.0])


def test_weighted_cross_entropy_by_hand():
    # -(1/N) sum w_m t log p = -(1/2) (1 * ln 1/2 + 2 * ln 1/4) = 2.5 ln 2
    assert weighted_cross_entropy(LOGITS, TARGET, WEIGHTS).item() == pytest.approx(
        2.5 * math.log(2), rel=1e-6
    )
    # Unit weights: the mean of -ln p = (ln 2 + ln 4) / 2 = 1.5 ln 2
    assert weighted_cross_entropy(LOGITS, TARGET).item() == pytest.approx(1.5 * math.log(2), rel=1e-6)


def test_dice_by_hand():
    # class 0: p = (1/2, 3/4), t = (1, 0): (2 * 1/2 + 1) / (5/4 + 1 + 1) = 8/13
    # class 1: p = (1/2, 1/4), t = (0, 1): (2 * 1/4 + 1) / (3/4 + 1 + 1) = 6/11
    expected = ((1 - 8 / 13) + (1 - 6 / 11)) / 2
    assert dice_loss(LOGITS, TARGET, epsilon=1.0).item() == pytest.approx(expected, rel=1e-6)
    # epsilon -> 0: class 0: 1 / 2.25, class 1: 0.5 / 1.75
    tiny = ((1 - 1 / 2.25) + (1 - 0.5 / 1.75)) / 2
    assert dice_loss(LOGITS, TARGET, epsilon=1e-9).item() == pytest.approx(tiny, rel=1e-6)


def test_combined_loss_is_equation_2():
    terms = SegmentationLoss(alpha=0.7, class_weights=WEIGHTS, epsilon=1.0)(LOGITS, TARGET)
    dice = ((1 - 8 / 13) + (1 - 6 / 11)) / 2
    assert terms["wce"].item() == pytest.approx(2.5 * math.log(2), rel=1e-6)
    assert terms["dice"].item() == pytest.approx(dice, rel=1e-6)
    assert terms["loss"].item() == pytest.approx(0.7 * 2.5 * math.log(2) + 0.3 * dice, rel=1e-6)
    with pytest.raises(ValueError, match="loss.alpha"):
        SegmentationLoss(alpha=1.5)


def test_plain_ce_matches_torch_and_batch_is_the_mean_of_images():
    torch.manual_seed(0)
    logits = torch.randn(3, 4, 5, 6)
    target = torch.randint(0, 4, (3, 5, 6))
    ce = SegmentationLoss(alpha=1.0)(logits, target)
    assert ce["dice"].item() == 0.0
    torch.testing.assert_close(ce["loss"], F.cross_entropy(logits, target))
    # Per-image definition: the batch loss is the mean of the single-image losses.
    dice_each = torch.stack([dice_loss(logits[i : i + 1], target[i : i + 1]) for i in range(3)])
    torch.testing.assert_close(dice_loss(logits, target), dice_each.mean())


def test_ignore_pixels_change_nothing():
    torch.manual_seed(1)
    logits = torch.randn(1, 4, 4, 4)
    target = torch.randint(0, 4, (1, 4, 4))
    padded_logits = torch.cat([logits, torch.randn(1, 4, 4, 4) * 50], dim=-1)
    padded_target = torch.cat([target, torch.full((1, 4, 4), 255)], dim=-1)
    loss = SegmentationLoss(alpha=0.7, class_weights=torch.tensor([1.0, 2.0, 3.0, 4.0]))
    a, b = loss(logits, target), loss(padded_logits, padded_target)
    for key in a:
        torch.testing.assert_close(a[key], b[key])


def test_inverse_frequency_weights_by_hand_and_absent_class():
    # N_t = 10, N_class = 4: w = 10 / (4 * N_m); an absent class gets 0, not inf.
    weights = inverse_frequency_weights([6, 3, 1, 0])
    torch.testing.assert_close(weights, torch.tensor([10 / 24, 10 / 12, 10 / 4, 0.0]))
    assert torch.isfinite(weights).all()
    logits = torch.randn(2, 4, 3, 3, requires_grad=True)
    target = torch.randint(0, 3, (2, 3, 3))  # class 3 never appears
    terms = SegmentationLoss(alpha=0.7, class_weights=weights)(logits, target)
    terms["loss"].backward()
    assert torch.isfinite(terms["loss"]) and torch.isfinite(logits.grad).all()
    with pytest.raises(ValueError, match="no labelled pixel"):
        inverse_frequency_weights(np.zeros(4))


def test_square_root_weights_by_hand():
    # power 0.5: sqrt(10 / (4 * N_m)); the absent class stays 0.
    weights = inverse_frequency_weights([6, 3, 1, 0], power=0.5)
    torch.testing.assert_close(weights, torch.tensor([(10 / 24) ** 0.5, (10 / 12) ** 0.5, 2.5**0.5, 0.0]))


def test_size_mismatch_is_refused():
    with pytest.raises(ValueError, match="upsample"):
        weighted_cross_entropy(torch.zeros(1, 2, 4, 4), torch.zeros(1, 8, 8, dtype=torch.long))
