"""The torch dataset for segmentation training and validation.

With ``crop_size`` set, training items are random windows of that size cut from the resized,
augmented image (the usual MMSegmentation schedule: train on crops, validate and infer on the
whole image at ``input_size``), so the network sees finer detail for the cost of a smaller input.

Items are addressed as ``(index, seed)``: ``seed`` drives the sample's augmentation, so a run
gives the same batches whichever worker loads them and after a resume (engine.sampler hands
out the pairs). With ``expansion = k`` and ``offline = true`` the set holds each image plus
``k - 1`` augmented copies fixed once by (image, copy): the paper's 5x offline expansion,
identical in every epoch and run, without writing the copies to disk.
"""

from __future__ import annotations

import zlib
from collections.abc import Sequence

import numpy as np
import torch
from torch.utils.data import Dataset

from core.preprocess import resize_image, resize_label
from datasets.augment import AugmentConfig, augment, build_augmentation, build_crop
from datasets.folder import Sample
from datasets.images import read_label, read_rgb


class SegmentationDataset(Dataset):
    """Images resized to ``input_size`` [H, W] with their labels, augmented when configured.

    An item is ``{"image": uint8 (H, W, 3), "label": int64 (H, W), "index": int}``;
    normalisation happens on the device (core.preprocess.normalize).
    """

    def __init__(
        self,
        samples: Sequence[Sample],
        num_classes: int,
        input_size: Sequence[int],
        augmentation: AugmentConfig | None = None,
        expansion: int = 1,
        offline: bool = False,
        crop_size: Sequence[int] | None = None,
    ) -> None:
        if expansion < 1:
            raise ValueError(f"dataset.expansion: {expansion} must be >= 1")
        self.samples = list(samples)
        self.num_classes = num_classes
        self.input_size = tuple(int(v) for v in input_size)
        self.pipeline = build_augmentation(augmentation) if augmentation and augmentation.enabled else None
        self.expansion = expansion
        self.offline = offline
        self.crop = build_crop(tuple(int(v) for v in crop_size)) if crop_size else None

    def __len__(self) -> int:
        return len(self.samples) * self.expansion

    def load(self, index: int) -> tuple[np.ndarray, np.ndarray]:
        """Image and label of sample ``index`` at the input size (no augmentation)."""
        sample = self.samples[index % len(self.samples)]
        image = read_rgb(sample.image)
        label = read_label(sample.label, self.num_classes)
        if image.shape[:2] != label.shape:
            raise ValueError(
                f"{sample.label}: label size {label.shape} differs from image {sample.image} "
                f"size {image.shape[:2]}"
            )
        return resize_image(image, self.input_size), resize_label(label, self.input_size)

    def __getitem__(self, item: int | tuple[int, int]) -> dict:
        index, sampler_seed = item if isinstance(item, tuple) else (item, None)
        image, label = self.load(index)
        copy = index // len(self.samples)
        seed = sampler_seed
        if self.pipeline is not None:
            if self.offline:
                # Copy 0 is the original image; copies 1..k-1 are fixed by (image, copy).
                seed = zlib.crc32(f"{index}".encode()) if copy > 0 else None
            if seed is not None:
                image, label = augment(self.pipeline, image, label, seed)
        if self.crop is not None:
            # The window moves every epoch, offline copies included (as MMSegmentation's RandomCrop),
            # drawn from its own seed so that it does not follow the flip and rotation draws.
            image, label = augment(self.crop, image, label, zlib.crc32(f"crop {sampler_seed}".encode()))
        return {
            "image": torch.from_numpy(np.ascontiguousarray(image)),
            "label": torch.from_numpy(label.astype(np.int64)),
            "index": index,
        }
