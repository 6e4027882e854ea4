"""Segmentation metrics from one confusion matrix (rows = truth, columns = prediction)."""

from __future__ import annotations

import numpy as np
import torch

from core.classes import IGNORE_LABEL


def confusion_matrix(
    target: torch.Tensor | np.ndarray,
    prediction: torch.Tensor | np.ndarray,
    num_classes: int,
    ignore_index: int = IGNORE_LABEL,
) -> np.ndarray:
    """``(K, K)`` int64 counts; pixels whose target is ``ignore_index`` are left out."""
    t = torch.as_tensor(target).reshape(-1).long()
    p = torch.as_tensor(prediction).reshape(-1).long()
    keep = t != ignore_index
    t, p = t[keep], p[keep]
    if t.numel() and (t.min() < 0 or t.max() >= num_classes):
        raise ValueError(f"target holds class ids outside 0..{num_classes - 1} (and {ignore_index})")
    counts = torch.bincount(t * num_classes + p.clamp(0, num_classes - 1), minlength=num_classes**2)
    return counts.reshape(num_classes, num_classes).cpu().numpy().astype(np.int64)


def _ratio(num: np.ndarray, den: np.ndarray) -> np.ndarray:
    """num / den with NaN where den is 0 (a class absent from truth and prediction)."""
    num = num.astype(np.float64)
    den = den.astype(np.float64)
    return np.divide(num, den, out=np.full_like(num, np.nan), where=den > 0)


def segmentation_metrics(cm: np.ndarray, class_names: tuple[str, ...] | list[str]) -> dict:
    """Overall accuracy, mIoU, mean accuracy and per-class IoU, accuracy (recall), precision, F1.

    Means are over the classes present in the truth or the prediction (NaN classes skipped).
    """
    cm = np.asarray(cm, dtype=np.int64)
    tp = np.diag(cm)
    truth = cm.sum(axis=1)
    predicted = cm.sum(axis=0)
    iou = _ratio(tp, truth + predicted - tp)
    recall = _ratio(tp, truth)
    precision = _ratio(tp, predicted)
    f1 = _ratio(2 * tp, truth + predicted)
    per_class = {
        name: {"iou": iou[k], "accuracy": recall[k], "precision": precision[k], "f1": f1[k]}
        for k, name in enumerate(class_names)
    }
    return {
        "overall_accuracy": float(tp.sum() / max(cm.sum(), 1)),
        "miou": float(np.nanmean(iou)) if np.isfinite(iou).any() else float("nan"),
        "mean_accuracy": float(np.nanmean(recall)) if np.isfinite(recall).any() else float("nan"),
        "mean_f1": float(np.nanmean(f1)) if np.isfinite(f1).any() else float("nan"),
        "per_class": {n: {k: float(v) for k, v in d.items()} for n, d in per_class.items()},
        "pixels": int(cm.sum()),
    }
