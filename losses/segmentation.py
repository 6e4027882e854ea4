"""Loss = alpha * weighted cross-entropy + (1 - alpha) * Dice, equations (2), (3) and (5).

Both terms are defined per image ("for an image with M categories and N pixels") over its
labelled pixels (label 255 is left out of every sum) and then averaged over the images of the
batch. Averaging per-image losses also makes data-parallel training exact: each rank's mean
over its images, averaged over equal-sized ranks, is the mean over the combined batch.
Plain cross-entropy (alpha = 1, unit weights) and plain Dice (alpha = 0) are the same loss
with other settings, for the paper's loss ablation (conf/loss/ce.yaml, conf/loss/dice.yaml).
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

from core.classes import IGNORE_LABEL


def _valid_targets(
    logits: torch.Tensor, target: torch.Tensor, ignore_index: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """``valid`` (B, H, W) bool mask and targets with ignored pixels set to class 0 (masked later)."""
    if logits.shape[-2:] != target.shape[-2:]:
        raise ValueError(
            f"logits {tuple(logits.shape)} and target {tuple(target.shape)} differ in size; "
            "upsample the logits to the label size first"
        )
    valid = target != ignore_index
    return valid, torch.where(valid, target, torch.zeros_like(target)).long()


def weighted_cross_entropy(
    logits: torch.Tensor,
    target: torch.Tensor,
    class_weights: torch.Tensor | None = None,
    ignore_index: int = IGNORE_LABEL,
) -> torch.Tensor:
    """Equation (3) per image, ``-1/N sum_i sum_m t_im w_m log p_im``, averaged over the batch.

    ``N`` is the image's number of labelled pixels (weights do not enter the normaliser, as in
    the paper); an image without labelled pixels contributes 0.
    """
    valid, safe = _valid_targets(logits, target, ignore_index)
    log_p = F.log_softmax(logits.float(), dim=1)
    nll = -log_p.gather(1, safe[:, None]).squeeze(1)
    if class_weights is not None:
        nll = nll * class_weights.to(nll)[safe]
    nll = nll * valid
    per_image = nll.flatten(1).sum(1) / valid.flatten(1).sum(1).clamp(min=1)
    return per_image.mean()


def dice_loss(
    logits: torch.Tensor,
    target: torch.Tensor,
    epsilon: float = 1.0,
    ignore_index: int = IGNORE_LABEL,
) -> torch.Tensor:
    """Equation (5) per image, ``1/M sum_m [1 - (2 sum p t + eps) / (sum p + sum t + eps)]``, batch mean."""
    valid, safe = _valid_targets(logits, target, ignore_index)
    num_classes = logits.shape[1]
    prob = F.softmax(logits.float(), dim=1) * valid[:, None]
    onehot = F.one_hot(safe, num_classes).permute(0, 3, 1, 2).to(prob) * valid[:, None]
    intersection = (prob * onehot).flatten(2).sum(2)
    denominator = prob.flatten(2).sum(2) + onehot.flatten(2).sum(2)
    dice = (2 * intersection + epsilon) / (denominator + epsilon)
    return (1 - dice).mean(1).mean()


class SegmentationLoss(nn.Module):
    """Equation (2): ``alpha * L_WCE + (1 - alpha) * L_Dice``; ``forward`` returns all terms.

    ``class_weights`` None gives plain (unweighted) cross-entropy. A term whose factor is 0 is
    not computed.
    """

    def __init__(
        self,
        alpha: float = 0.7,
        class_weights: torch.Tensor | None = None,
        epsilon: float = 1.0,
        ignore_index: int = IGNORE_LABEL,
    ) -> None:
        super().__init__()
        if not 0.0 <= alpha <= 1.0:
            raise ValueError(f"loss.alpha: {alpha} is outside [0, 1]")
        self.alpha = alpha
        self.epsilon = epsilon
        self.ignore_index = ignore_index
        self.register_buffer("class_weights", class_weights, persistent=False)

    def forward(self, logits: torch.Tensor, target: torch.Tensor) -> dict[str, torch.Tensor]:
        """``{"loss": total, "wce": cross-entropy term, "dice": Dice term}`` (unweighted by alpha)."""
        zero = logits.new_zeros((), dtype=torch.float32)
        ce = (
            weighted_cross_entropy(logits, target, self.class_weights, self.ignore_index)
            if self.alpha > 0
            else zero
        )
        dice = dice_loss(logits, target, self.epsilon, self.ignore_index) if self.alpha < 1 else zero
        return {"loss": self.alpha * ce + (1 - self.alpha) * dice, "wce": ce, "dice": dice}
