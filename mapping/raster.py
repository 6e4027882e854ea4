"""Rasterization of the ground-aligned semantic cloud (paper equations 11-12) in three forms.

Cells are squares of side ``d0`` on the ground plane; only points with ``-h0 < z < h0`` count.

- (a) ``rasterize_features``: the paper's form, the mean 256-d feature of a cell's points,
  then SegFormer's own linear classifier once per cell;
- (b) ``ScoreGrid``: the running form, per-cell sums of the points' class scores and a count,
  updated chunk by chunk (frame by frame). The classifier is affine, so
  ``W mean(f) + b = mean(W f + b)``: (b) gives the class of (a) without keeping any features;
  both take optional per-point weights (a weighted mean is as affine as a plain one);
- (c) ``rasterize_majority``: the paper's slow baseline, point-by-point statistics of the
  class proportions in each cell (majority class).

Cells without points are ``UNKNOWN`` (-1).
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Iterable
from dataclasses import dataclass
from functools import cache

import numpy as np
from numba import njit

from core.classes import UNKNOWN, ClassTable
from core.gridmap import SemanticGridMap


@dataclass(frozen=True)
class GridSpec:
    """Cells ``(iy, ix)`` of side ``resolution`` from ``origin``; ``shape = (ny, nx)``.

    The origin is a multiple of the resolution: a point's cell is ``floor(x / resolution)``
    less ``first_cell``, so it falls in the same cell of every grid (a grid grown while
    mapping and the batch's grid bin a point on a cell edge alike)."""

    origin: tuple[float, float]
    resolution: float
    shape: tuple[int, int]

    def __post_init__(self) -> None:
        cells = np.asarray(self.origin, np.float64) / self.resolution
        if np.abs(cells - np.round(cells)).max() > 1e-6:
            raise ValueError(f"grid origin {self.origin} is not a multiple of resolution {self.resolution}")

    @property
    def first_cell(self) -> tuple[int, int]:
        """Integer index ``(x, y)`` of cell (0, 0) in cells of ``resolution`` from the frame's origin."""
        return round(self.origin[0] / self.resolution), round(self.origin[1] / self.resolution)

    @classmethod
    def covering(cls, xy: np.ndarray, resolution: float, margin: int = 1) -> GridSpec:
        """The smallest grid, aligned to multiples of ``resolution``, holding all of ``xy``."""
        if len(xy) == 0:
            raise ValueError("no points inside the height band: nothing to rasterize")
        xy = np.asarray(xy, np.float64)  # as the cells are found (float64, floor)
        lo = np.floor(xy.min(axis=0) / resolution) - margin
        hi = np.floor(xy.max(axis=0) / resolution) + margin + 1
        shape = (int(hi[1] - lo[1]), int(hi[0] - lo[0]))
        return cls((float(lo[0] * resolution), float(lo[1] * resolution)), resolution, shape)

    @property
    def size(self) -> int:
        return self.shape[0] * self.shape[1]

    def flat_index(self, points: np.ndarray, h0: float) -> tuple[np.ndarray, np.ndarray]:
        """Flat cell index of each point in the band and inside the grid, and the kept mask."""
        # float64, like the per-point baseline: points on a cell edge land in the same cell.
        x0, y0 = self.first_cell
        ix = np.floor(points[:, 0].astype(np.float64) / self.resolution).astype(np.int64) - x0
        iy = np.floor(points[:, 1].astype(np.float64) / self.resolution).astype(np.int64) - y0
        keep = (
            (np.abs(points[:, 2]) < h0) & (ix >= 0) & (ix < self.shape[1]) & (iy >= 0) & (iy < self.shape[0])
        )
        return iy[keep] * self.shape[1] + ix[keep], keep

    def to_map(self, classes: np.ndarray, table: ClassTable, metadata: dict | None = None) -> SemanticGridMap:
        return SemanticGridMap(
            classes.reshape(self.shape), self.resolution, self.origin, table, metadata or {}
        )


@njit(cache=True, nogil=True, inline="always")
def grid_cell(x: float, y: float, x0: int, y0: int, res: float, nx: int, ny: int) -> int:
    """Flat index of the cell holding map point (x, y), as ``GridSpec.flat_index`` finds it
    (float64, floor, less the grid's ``first_cell`` (x0, y0)); -1 outside the grid. For kernels."""
    ix = int(np.floor(np.float64(x) / res)) - x0
    iy = int(np.floor(np.float64(y) / res)) - y0
    if ix < 0 or ix >= nx or iy < 0 or iy >= ny:
        return -1
    return iy * nx + ix


def across_bed_weights(
    points: np.ndarray, depths: np.ndarray, camera: np.ndarray, depth_noise: float, floor: float
) -> np.ndarray:
    """Inverse variance of each point's position across the beds (the map's x axis).

    A depth reading errs along its ray with std ``depth_noise * depth^2``; across the beds that
    is scaled by the ray's x component. Bed and furrow classes are constant along the beds (y),
    so only this component moves points into the wrong class: a furrow seen from far to the
    side is smeared with the wider, denser bed beside it and shrinks. ``floor`` bounds the
    weight of near, head-on points.
    """
    return _across_bed_weights(
        np.ascontiguousarray(points, np.float32),
        np.ascontiguousarray(depths, np.float32),
        np.asarray(camera, np.float64),
        depth_noise,
        floor,
    )


@njit(cache=True, nogil=True)
def _across_bed_weights(points, depths, camera, depth_noise, floor):
    """``across_bed_weights`` in one pass (float64 arithmetic, float32 result): 5x faster than
    the array expression on a keyframe's points (measured), a cost the online mapper pays per
    keyframe."""
    out = np.empty(points.shape[0], np.float32)
    for i in range(points.shape[0]):
        dx = np.float64(points[i, 0]) - camera[0]
        dy = np.float64(points[i, 1]) - camera[1]
        dz = np.float64(points[i, 2]) - camera[2]
        across = dx / max(np.sqrt(dx * dx + dy * dy + dz * dz), 1e-9)
        d = np.float64(depths[i])
        sigma = depth_noise * d * d * across
        out[i] = 1.0 / (sigma * sigma + floor * floor)
    return out


Chunk = tuple[np.ndarray, np.ndarray, np.ndarray | None]  # (points, scores or features, weights or None)


@cache
def _score_kernel(num_classes: int, weighted: bool):
    """The compiled pass of one chunk for ``num_classes`` scores, (un)weighted.

    Each point in the band adds ``w * score`` to its cell's sums and ``w`` to its total
    (``acc[cell] = [sums..., total]``). The class count and the weighting are compile-time
    constants, so the inner loop unrolls and the unweighted pass has no branch (1.3x faster
    than a generic kernel, measured). The cell index is computed as ``GridSpec.flat_index``
    does (float64, floor, less the grid's ``first_cell``).
    """
    K = num_classes

    @njit(cache=True, nogil=True)
    def accumulate(points, scores, weights, x0, y0, res, nx, ny, h0, acc):
        n = 0
        for i in range(points.shape[0]):
            z = points[i, 2]
            if not (-h0 < z < h0):
                continue
            cell = grid_cell(points[i, 0], points[i, 1], x0, y0, res, nx, ny)
            if cell < 0:
                continue
            w = weights[i] if weighted else np.float32(1.0)
            for k in range(K):
                acc[cell, k] += w * scores[i, k]
            acc[cell, K] += w
            n += 1
        return n

    return accumulate


@njit(cache=True, nogil=True)
def _accumulate_features(cell, feats, weights, sums, totals):
    """``sums[cell[i]] += w_i f_i`` and ``totals[cell[i]] += w_i`` over one chunk's points."""
    for i in range(cell.shape[0]):
        c, w = cell[i], weights[i]
        totals[c] += w
        for k in range(feats.shape[1]):
            sums[c, k] += w * feats[i, k]


class ScoreGrid:
    """(b) Running per-cell (weighted) sums of class scores and of the point weights."""

    def __init__(self, spec: GridSpec, num_classes: int, h0: float = 0.5) -> None:
        self.spec, self.h0, self.num_classes = spec, h0, num_classes
        # Per cell: K score sums, then the weight. float32 halves the memory traffic of this
        # random-access pass (1.6x faster, measured) and matches (a)'s float32 feature sums.
        self.acc = np.zeros((spec.size, num_classes + 1), np.float32)

    @property
    def sums(self) -> np.ndarray:
        """``(K, cells)`` (weighted) sums of the class scores (a view)."""
        return self.acc[:, : self.num_classes].T

    @property
    def weights(self) -> np.ndarray:
        """``(cells,)`` total point weight per cell (a view)."""
        return self.acc[:, self.num_classes]

    def add(self, points: np.ndarray, scores: np.ndarray, weights: np.ndarray | None = None) -> int:
        """Accumulate one chunk (e.g. a keyframe); returns the number of points that counted."""
        spec = self.spec
        return _score_kernel(self.num_classes, weights is not None)(
            np.ascontiguousarray(points, np.float32),
            np.ascontiguousarray(scores, np.float32),
            np.ones(1, np.float32) if weights is None else np.ascontiguousarray(weights, np.float32),
            *spec.first_cell,
            spec.resolution,
            spec.shape[1],
            spec.shape[0],
            self.h0,
            self.acc,
        )

    def mean_scores(self) -> np.ndarray:
        """``(K, ny, nx)`` (weighted) mean class scores, NaN in unobserved cells."""
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = self.sums / self.weights
        return mean.reshape(-1, *self.spec.shape)

    def classes(self) -> np.ndarray:
        """``(ny, nx)`` int8: the class of the largest score sum per cell, ``UNKNOWN`` where no
        point fell (argmax of the sums = argmax of the means wherever the weight is positive)."""
        return _argmax_classes(self.acc, self.num_classes).reshape(self.spec.shape)


@njit(cache=True, nogil=True)
def _argmax_classes(acc: np.ndarray, num_classes: int) -> np.ndarray:
    """Per cell the first index of the largest of ``acc[cell, :K]`` (as ``np.argmax``), -1 where
    ``acc[cell, K]`` (the weight) is 0: the whole of (b)'s conversion once the sums exist."""
    out = np.empty(acc.shape[0], np.int8)
    for c in range(acc.shape[0]):
        if acc[c, num_classes] == 0:
            out[c] = UNKNOWN
            continue
        best = 0
        for k in range(1, num_classes):
            if acc[c, k] > acc[c, best]:
                best = k
        out[c] = best
    return out


def rasterize_scores(chunks: Iterable[Chunk], spec: GridSpec, num_classes: int, h0: float = 0.5) -> ScoreGrid:
    """(b) over ``(points, scores, weights)`` chunks, one ``ScoreGrid.add`` per chunk."""
    grid = ScoreGrid(spec, num_classes, h0)
    for points, scores, weights in chunks:
        grid.add(points, scores, weights)
    return grid


def rasterize_features(
    chunks: Iterable[Chunk], spec: GridSpec, weight: np.ndarray, bias: np.ndarray, h0: float = 0.5
) -> tuple[np.ndarray, np.ndarray]:
    """(a) (Weighted) mean feature per cell, then the classifier once per cell:
    ``(classes (ny, nx), scores (K, ny, nx))``.

    Feature sums are kept only for observed cells (float32), so memory is ``observed cells x C``
    rather than ``grid x C``.
    """
    idx_parts, feat_parts, w_parts = [], [], []
    for points, feats, w in chunks:
        idx, keep = spec.flat_index(points, h0)
        idx_parts.append(idx)
        feat_parts.append(feats[keep])
        w_parts.append(np.ones(len(idx), np.float32) if w is None else w[keep].astype(np.float32))
    idx = np.concatenate(idx_parts) if idx_parts else np.zeros(0, np.int64)
    cells, inverse = np.unique(idx, return_inverse=True)
    inverse = inverse.astype(np.int64).reshape(-1)
    sums = np.zeros((len(cells), weight.shape[1]), np.float32)  # observed cells x C
    totals = np.zeros(len(cells), np.float64)
    start = 0
    for feats, w in zip(feat_parts, w_parts):
        # Numba has no float16: one chunk at a time in float32.
        _accumulate_features(inverse[start : start + len(feats)], feats.astype(np.float32), w, sums, totals)
        start += len(feats)
    sums /= np.maximum(totals, 1e-30)[:, None].astype(np.float32)  # in place: the mean feature per cell
    mean = sums
    cell_scores = mean @ weight.T.astype(np.float64) + bias.astype(np.float64)
    classes = np.full(spec.size, UNKNOWN, np.int8)
    classes[cells] = cell_scores.argmax(axis=1)
    scores = np.full((weight.shape[0], spec.size), np.nan)
    scores[:, cells] = cell_scores.T
    return classes.reshape(spec.shape), scores.reshape(-1, *spec.shape)


def rasterize_majority(
    chunks: Iterable[tuple[np.ndarray, np.ndarray]], spec: GridSpec, num_classes: int, h0: float = 0.5
) -> np.ndarray:
    """(c) The paper's point-by-point statistics: count each point's class in its cell, then take
    the class with the largest share (ties: the smaller id). Deliberately per point, as the
    baseline the paper timed at over 300 s per greenhouse."""
    stats: dict[tuple[int, int], list[int]] = defaultdict(lambda: [0] * num_classes)
    res, (x0, y0) = spec.resolution, spec.first_cell
    ny, nx = spec.shape
    for points, labels in chunks:
        for (x, y, z), label in zip(points.tolist(), labels.tolist()):
            if not -h0 < z < h0:
                continue
            ix, iy = math.floor(x / res) - x0, math.floor(y / res) - y0
            if 0 <= ix < nx and 0 <= iy < ny:
                stats[(iy, ix)][label] += 1
    classes = np.full(spec.shape, UNKNOWN, np.int8)
    for (iy, ix), counts in stats.items():
        classes[iy, ix] = max(range(num_classes), key=lambda k: (counts[k], -k))
    return classes
