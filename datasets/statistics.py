"""Per-class pixel counts of a split's labels, computed once and cached by file identity."""

from __future__ import annotations

import hashlib
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from tqdm import tqdm

from core.classes import IGNORE_LABEL
from core.io import read_json, write_json
from datasets.folder import Sample
from datasets.images import read_label

DEFAULT_CACHE_DIR = "outputs/cache/class_pixels"


def _cache_key(samples: Sequence[Sample], num_classes: int) -> str:
    """Digest of the label files (path, size, modification time) and the class count."""
    digest = hashlib.sha1(str(num_classes).encode())
    for s in sorted(samples, key=lambda s: str(s.label)):
        st = s.label.stat()
        digest.update(f"{s.label.resolve()}|{st.st_size}|{st.st_mtime_ns}\n".encode())
    return digest.hexdigest()[:16]


def class_pixel_counts(
    samples: Sequence[Sample], num_classes: int, cache_dir: str | os.PathLike | None = DEFAULT_CACHE_DIR
) -> np.ndarray:
    """Pixels of each class over the labels of ``samples`` (255 not counted), int64 ``(K,)``.

    Every label is read and checked (an out-of-range id raises naming the file). The result is
    cached in ``cache_dir/<digest>.json``; changing, adding or touching a label file changes
    the digest. ``cache_dir=None`` disables the cache.
    """
    cache = Path(cache_dir) / f"{_cache_key(samples, num_classes)}.json" if cache_dir is not None else None
    if cache is not None and cache.is_file():
        return np.asarray(read_json(cache)["pixel_counts"], dtype=np.int64)
    counts = np.zeros(num_classes, np.int64)
    for s in tqdm(samples, desc="class pixel counts", leave=False, disable=len(samples) < 50):
        label = read_label(s.label, num_classes)
        counts += np.bincount(label[label != IGNORE_LABEL].ravel(), minlength=num_classes)[:num_classes]
    if cache is not None:
        write_json(cache, {"pixel_counts": counts.tolist(), "images": len(samples)})
    return counts
