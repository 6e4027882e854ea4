"""Reading image and label files with errors that name the file and the problem."""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

from core.classes import IGNORE_LABEL

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")


def _decode(path: Path, flags: int, kind: str) -> np.ndarray:
    """``cv2.imread(path, flags)``; an error naming ``path`` and ``kind`` (image or label) when
    the file is missing or cannot be decoded."""
    if not path.is_file():
        raise FileNotFoundError(f"{path}: {kind} file not found")
    image = cv2.imread(str(path), flags)
    if image is None:
        what = "image" if kind == "image" else f"{kind} image"
        raise ValueError(f"{path}: cannot decode the {what} (corrupt or not an image file)")
    return image


def read_rgb(path: str | os.PathLike) -> np.ndarray:
    """An RGB uint8 ``(H, W, 3)`` image; ``ValueError`` naming ``path`` if missing or corrupt."""
    return cv2.cvtColor(_decode(Path(path), cv2.IMREAD_COLOR, "image"), cv2.COLOR_BGR2RGB)


def read_label(path: str | os.PathLike, num_classes: int) -> np.ndarray:
    """A class-id image ``(H, W)`` uint8 with values in ``0..num_classes-1`` or 255 (ignore).

    Raises ``ValueError`` naming ``path`` when the file is corrupt, is a colour picture, or
    holds ids outside the class table.
    """
    path = Path(path)
    label = _decode(path, cv2.IMREAD_UNCHANGED, "label")
    if label.ndim == 3:
        if not (label == label[..., :1]).all():
            raise ValueError(
                f"{path}: a label must be a single-channel image of class ids, "
                "not a colour picture (convert the palette to ids first)"
            )
        label = label[..., 0]
    bad = np.unique(label[(label >= num_classes) & (label != IGNORE_LABEL)])
    if bad.size:
        raise ValueError(
            f"{path}: label values {bad[:8].tolist()} are outside 0..{num_classes - 1} "
            f"(and {IGNORE_LABEL} = ignore)"
        )
    return label.astype(np.uint8)


def image_size(path: str | os.PathLike) -> tuple[int, int]:
    """``(H, W)`` of an image file from its header alone (nothing decoded); ``ValueError``
    naming ``path`` when it is not an image file."""
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as image:
            width, height = image.size
    except (UnidentifiedImageError, OSError, SyntaxError) as err:  # PIL's header errors
        if not Path(path).is_file():
            raise FileNotFoundError(f"{path}: image file not found") from None
        raise ValueError(f"{path}: cannot decode the image (corrupt or not an image file)") from err
    return height, width


def find_image(folder: Path, name: str) -> Path | None:
    """``folder/name`` with the first existing image suffix, or None."""
    for suffix in IMAGE_SUFFIXES:
        candidate = folder / f"{name}{suffix}"
        if candidate.is_file():
            return candidate
    return None
