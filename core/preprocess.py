"""The one preprocessing path from camera images to network input, shared by every stage.

Training, evaluation, export and mapping all call ``prepare`` (or ``resize_image`` then
``normalize``), so a model always sees pixels scaled exactly as during training. Mean and std
are RGB on the 0-1 scale and are stored in each checkpoint's ``greenhouse.json``.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np
import torch

# ImageNet statistics: SegFormer's and the MiT encoders' own normalisation.
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


def normalize(
    rgb: np.ndarray | torch.Tensor,
    mean: Sequence[float] = IMAGENET_MEAN,
    std: Sequence[float] = IMAGENET_STD,
) -> torch.Tensor:
    """uint8 RGB ``(H, W, 3)`` or ``(B, H, W, 3)`` -> float32 ``(B, 3, H, W)`` ``(x/255 - mean)/std``."""
    x = torch.as_tensor(rgb)
    if x.dtype != torch.uint8:
        raise TypeError(f"normalize expects uint8 RGB images, got {x.dtype}")
    if x.ndim == 3:
        x = x[None]
    if x.ndim != 4 or x.shape[-1] != 3:
        raise ValueError(f"normalize expects (B, H, W, 3) RGB, got shape {tuple(x.shape)}")
    x = x.permute(0, 3, 1, 2).float().div_(255.0)
    m = torch.tensor(mean, dtype=torch.float32, device=x.device).view(1, 3, 1, 1)
    s = torch.tensor(std, dtype=torch.float32, device=x.device).view(1, 3, 1, 1)
    return ((x - m) / s).contiguous()


def resize_image(rgb: np.ndarray, input_size: Sequence[int]) -> np.ndarray:
    """Resize an RGB image to ``input_size`` = [H, W] (area filter when shrinking, else bilinear)."""
    h, w = int(input_size[0]), int(input_size[1])
    if rgb.shape[:2] == (h, w):
        return rgb
    shrink = h * w < rgb.shape[0] * rgb.shape[1]
    return cv2.resize(rgb, (w, h), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)


def resize_label(label: np.ndarray, input_size: Sequence[int]) -> np.ndarray:
    """Resize a class-id image to ``input_size`` = [H, W] with nearest neighbour (no new ids)."""
    h, w = int(input_size[0]), int(input_size[1])
    if label.shape[:2] == (h, w):
        return label
    return cv2.resize(label, (w, h), interpolation=cv2.INTER_NEAREST)


def prepare(
    rgb: np.ndarray | Sequence[np.ndarray],
    input_size: Sequence[int],
    mean: Sequence[float] = IMAGENET_MEAN,
    std: Sequence[float] = IMAGENET_STD,
) -> torch.Tensor:
    """One image ``(H, W, 3)`` or a list/batch of them -> resized, normalised ``(B, 3, h, w)``."""
    images = [rgb] if isinstance(rgb, np.ndarray) and rgb.ndim == 3 else list(rgb)
    batch = np.stack([resize_image(np.asarray(im, dtype=np.uint8), input_size) for im in images])
    return normalize(batch, mean, std)
