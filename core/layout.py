"""Where the paved path is on a greenhouse map and on which side the beds lie: one rule for all.

The convention (docs/design.md, "Formats: world frame"): the paved path runs along x, the beds
and furrows run away from it along y. Three stages read this off a semantic grid: the bed yaw of
the alignment (``mapping.ground.bed_yaw``, on a raster of the cloud), the measurements
(``mapping.measure``) and the planner's layout (``planning.greenhouse.detect_layout``). They
all call ``path_band``, so that they agree on one map:

- a row is a path row when it has at least ``MIN_ROW_CELLS`` known cells and at least
  ``PATH_ROW_SHARE`` of them are paved path;
- the path band is the longest run of path rows (the first of equally long ones);
- the beds lie on the side of the band with more bed cells (ties: towards larger y).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.classes import UNKNOWN
from core.gridmap import SemanticGridMap

#: share of a row's known cells that must be paved path for the row to be a path row
PATH_ROW_SHARE = 0.5
#: known cells a row needs to count as a path row (fewer: a fringe of the observed area)
MIN_ROW_CELLS = 10


@dataclass(frozen=True)
class PathBand:
    """The paved path's rows ``[iy0, iy1]`` (inclusive) and the side of the beds (+1: larger y)."""

    iy0: int
    iy1: int
    beds_towards_y: int

    @property
    def edge_row(self) -> int:
        """The first row of the bed area, next to the path (may lie outside the map)."""
        return self.iy1 + 1 if self.beds_towards_y > 0 else self.iy0 - 1

    def edge_y(self, grid: SemanticGridMap) -> float:
        """y (map frame) of the path's edge on the beds' side."""
        return grid.origin[1] + (self.iy1 + 1 if self.beds_towards_y > 0 else self.iy0) * grid.resolution

    def y_range(self, grid: SemanticGridMap) -> tuple[float, float]:
        """``(y_min, y_max)`` of the band in the map frame."""
        return grid.origin[1] + self.iy0 * grid.resolution, grid.origin[1] + (self.iy1 + 1) * grid.resolution


def path_rows(path: np.ndarray, known: np.ndarray) -> np.ndarray:
    """Which rows are path rows, from each row's count of paved-path cells and of known cells."""
    path, known = np.asarray(path), np.asarray(known)
    return (known >= MIN_ROW_CELLS) & (path >= PATH_ROW_SHARE * np.maximum(known, 1))


def band_from_counts(path: np.ndarray, known: np.ndarray, beds: np.ndarray) -> PathBand | None:
    """The path band from per-row counts of paved-path, known and bed cells (None: no path row)."""
    rows = path_rows(path, known)
    if not rows.any():
        return None
    padded = np.concatenate([[0], rows.astype(np.int8), [0]])
    starts = np.flatnonzero(np.diff(padded) == 1)
    ends = np.flatnonzero(np.diff(padded) == -1) - 1
    k = int(np.argmax(ends - starts))  # the first of the longest runs
    iy0, iy1 = int(starts[k]), int(ends[k])
    beds = np.asarray(beds)
    towards = 1 if beds[iy1 + 1 :].sum() >= beds[:iy0].sum() else -1
    return PathBand(iy0, iy1, towards)


def path_band(grid: SemanticGridMap) -> PathBand | None:
    """The paved path band of ``grid`` and the beds' side (see the module docstring)."""
    known = (grid.classes != UNKNOWN).sum(axis=1)
    return band_from_counts(grid.mask("paved_path").sum(axis=1), known, grid.mask("planting_bed").sum(axis=1))
