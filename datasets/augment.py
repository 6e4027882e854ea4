"""Training augmentation of section 2.1.3, applied to image and label together (albumentations).

Geometric: horizontal flip with p = 0.5, rotation within +/-90 degrees, scaling within
[0.8, 1.2]; photometric: brightness [0.8, 1.2], contrast [0.9, 1.1], saturation [0.9, 1.1].
The label follows every geometric step with nearest interpolation; pixels that the rotation
brings in from outside the image are ignore (255) in the label, black in the image.
"""

from __future__ import annotations

from dataclasses import dataclass

import albumentations as A
import cv2
import numpy as np

from core.classes import IGNORE_LABEL


@dataclass
class AugmentConfig:
    """Ranges of section 2.1.3 (the defaults); ``enabled: false`` turns augmentation off."""

    enabled: bool = True
    hflip_p: float = 0.5
    rotate: float = 90.0
    scale: tuple[float, float] = (0.8, 1.2)
    brightness: tuple[float, float] = (0.8, 1.2)
    contrast: tuple[float, float] = (0.9, 1.1)
    saturation: tuple[float, float] = (0.9, 1.1)


def build_augmentation(cfg: AugmentConfig) -> A.Compose:
    """The albumentations pipeline for ``cfg`` (seed it per sample with ``set_random_seed``)."""
    return A.Compose(
        [
            A.HorizontalFlip(p=cfg.hflip_p),
            A.Affine(
                rotate=(-cfg.rotate, cfg.rotate),
                scale=tuple(cfg.scale),
                interpolation=cv2.INTER_LINEAR,
                mask_interpolation=cv2.INTER_NEAREST,
                border_mode=cv2.BORDER_CONSTANT,
                fill=0,
                fill_mask=IGNORE_LABEL,
                p=1.0,
            ),
            A.ColorJitter(
                brightness=tuple(cfg.brightness),
                contrast=tuple(cfg.contrast),
                saturation=tuple(cfg.saturation),
                hue=0.0,
                p=1.0,
            ),
        ]
    )


def build_crop(crop_size: tuple[int, int]) -> A.Compose:
    """A random ``crop_size`` [H, W] window of image and label (no larger than the image)."""
    return A.Compose([A.RandomCrop(*crop_size, p=1.0)])


def augment(
    pipeline: A.Compose, image: np.ndarray, label: np.ndarray, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """Apply ``pipeline`` with a fixed ``seed`` so a sample's augmentation is reproducible."""
    pipeline.set_random_seed(seed)
    out = pipeline(image=image, mask=label)
    return out["image"], out["mask"]
