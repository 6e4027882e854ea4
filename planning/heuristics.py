"""Heuristics of the searches: the Euclidean distance of eq. (13), in metres."""

from __future__ import annotations

import math

import numba as nb
import numpy as np


@nb.njit(cache=True, inline="always")
def euclidean(iy: int, ix: int, gy: int, gx: int, resolution: float) -> float:
    """Straight-line distance between two cell centres in metres."""
    return math.sqrt(float((iy - gy) * (iy - gy) + (ix - gx) * (ix - gx))) * resolution


@nb.njit(cache=True, inline="always")
def euclidean_to_box(iy: int, ix: int, box: np.ndarray, resolution: float) -> float:
    """Distance in metres from a cell centre to the nearest cell centre of the box
    ``box[1]..box[2]`` (rows) x ``box[3]..box[4]`` (columns): a lower bound for every cell in it."""
    dy = max(box[1] - iy, 0, iy - box[2])
    dx = max(box[3] - ix, 0, ix - box[4])
    return euclidean(0, 0, dy, dx, resolution)
