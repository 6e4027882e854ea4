"""Inverse-frequency class weights, equation (4): ``w_m = N_t / (N_class * N_m)``."""

from __future__ import annotations

import numpy as np
import torch


def inverse_frequency_weights(pixel_counts: np.ndarray | list[int], power: float = 1.0) -> torch.Tensor:
    """Weights from per-class pixel counts of the training labels (ignore pixels not counted).

    ``N_t`` is the total of the counts and ``N_class`` the number of classes. A class absent
    from the training set (``N_m = 0``) gets weight 0 instead of infinity: no training pixel
    carries it, so its weight never enters the loss, and the others keep their equation-(4) values.
    ``power`` raises every weight to that power: 1 is equation (4), 0.5 the square-root
    weighting that tempers the rare classes' weights (the CPU default, docs/training.md).
    """
    counts = np.asarray(pixel_counts, dtype=np.float64)
    if counts.ndim != 1 or (counts < 0).any():
        raise ValueError(f"pixel counts must be a 1-D array of non-negative numbers, got {counts}")
    total = counts.sum()
    if total == 0:
        raise ValueError("the training labels hold no labelled pixel (all ignore?)")
    weights = np.divide(total, len(counts) * counts, out=np.zeros_like(counts), where=counts > 0)
    return torch.tensor(weights**power, dtype=torch.float32)
