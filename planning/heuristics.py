"""Heuristics of the searches: the Euclidean distance of eq. (13), in metres."""

from __future__ import annotations

import math

import numba as nb


@nb.njit(cache=True, inline="always")
def euclidean(iy: int, ix: int, gy: int, gx: int, resolution: float) -> float:
    """Straight-line distance between two cell centres in metres."""
    return math.sqrt(float((iy - gy) * (iy - gy) + (ix - gx) * (ix - gx))) * resolution
