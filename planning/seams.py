"""Repairs of a reconstructed map before planning: thin unknown seams and short furrow breaks.

A map built by ``infer_rgbd.py`` from a drive along the paved path holds, at the mouth of every
furrow, a pocket of unknown cells a few cells thick between the path and the beds. Theta treats
unknown as forbidden, so these seams alone block every bed. A seam is a connected group of
unknown cells (8-connected) that does not touch the map's border and is at most
``max_thickness_m`` thick along the *fill axis*, the axis along which the map's classes change
least (along the beds on a greenhouse map). Each of its cells takes the class of the nearer of
the two known cells that bound it along that axis, so a furrow is continued down to the path
instead of being cut by the beds beside it (which a nearest-cell fill in 2-D would do).
Unknown areas that reach the border or are thicker stay unknown, hence forbidden.

A furrow is continuous along the beds, from the paved path to the bed's far end, but on a map
built from images it comes with breaks: single planting_bed cells where the furrow is a few
pixels wide far from the camera, and a band of planting_bed a few cells long at its mouth, right
behind the path's edge, where the camera sees the furrow floor only past the occluding edge and
the network's 1/4-resolution output bleeds the bed ends into it. ``close_furrow_breaks`` relabels
as furrow every run of planting_bed cells along the fill axis no longer than ``max_break_m``
that has furrow on one end and furrow or paved path on the other. A bed (metres long) never
qualifies, a bed's end at the path has bed beyond it, and background (poles, walls) is never
touched, so no obstacle is removed.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from core.classes import UNKNOWN
from core.gridmap import SemanticGridMap


def fill_axis(classes: np.ndarray) -> int:
    """0 (along y, the map's rows) or 1 (along x): the axis with fewer class changes between known cells."""
    known = classes != UNKNOWN
    changes = []
    for axis in (0, 1):
        a, b = (np.moveaxis(x, axis, 0) for x in (classes, known))
        changes.append(int(((a[1:] != a[:-1]) & b[1:] & b[:-1]).sum()))
    return 0 if changes[0] <= changes[1] else 1


def seam_mask(classes: np.ndarray, resolution: float, max_thickness_m: float, axis: int) -> np.ndarray:
    """Unknown cells in enclosed groups no thicker than ``max_thickness_m`` along ``axis``."""
    labels, n = ndimage.label(classes == UNKNOWN, structure=np.ones((3, 3), bool))
    if n == 0:
        return np.zeros(classes.shape, bool)
    thick = np.array([(s[axis].stop - s[axis].start) * resolution for s in ndimage.find_objects(labels)])
    keep = np.concatenate([[False], thick <= max_thickness_m + 1e-9])
    border = np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]])
    keep[border] = False
    return keep[labels]


def fill_unknown_seams(grid: SemanticGridMap, max_thickness_m: float) -> tuple[SemanticGridMap, int]:
    """The map with its enclosed unknown seams filled (see the module docstring) and the cells filled."""
    axis = fill_axis(grid.classes)
    seams = seam_mask(grid.classes, grid.resolution, max_thickness_m, axis)
    if not seams.any():
        return grid, 0
    classes = np.moveaxis(grid.classes, axis, 0)
    known = classes != UNKNOWN
    n = classes.shape[0]
    idx = np.broadcast_to(np.arange(n)[:, None], classes.shape)
    # index of the nearest known cell before / after each cell along the axis
    before = np.maximum.accumulate(np.where(known, idx, -1), axis=0)
    after = np.minimum.accumulate(np.where(known, idx, n)[::-1], axis=0)[::-1]
    source = np.where(idx - before <= after - idx, before, after)  # ties: the cell before
    seams_t = np.moveaxis(seams, axis, 0)
    filled = classes.copy()
    cols = np.broadcast_to(np.arange(classes.shape[1])[None, :], classes.shape)
    # an enclosed seam has known cells on both sides along the axis, so source is in range
    filled[seams_t] = classes[source[seams_t], cols[seams_t]]
    out = np.ascontiguousarray(np.moveaxis(filled, 0, axis))
    return (
        SemanticGridMap(out, grid.resolution, grid.origin, grid.class_table, dict(grid.metadata or {})),
        int(seams.sum()),
    )


def furrow_break_mask(classes: np.ndarray, furrow: int, bed: int, path: int, max_cells: int) -> np.ndarray:
    """Bed cells in runs of at most ``max_cells`` along axis 0 between furrow and furrow-or-path."""
    n = classes.shape[0]
    is_bed = classes == bed
    prefix = np.concatenate([np.zeros((1, classes.shape[1]), np.int64), np.cumsum(is_bed, axis=0)])
    marks = np.zeros((n + 1, classes.shape[1]), np.int64)  # +1 where a break starts, -1 past its end
    for k in range(1, min(max_cells, n - 2) + 1):
        s = np.arange(1, n - k)  # run rows s .. s+k-1, bounded by rows s-1 and s+k
        run = (prefix[s + k] - prefix[s]) == k
        lo, hi = classes[s - 1], classes[s + k]
        ends = ((lo == furrow) & ((hi == furrow) | (hi == path))) | ((hi == furrow) & (lo == path))
        rows, cols = np.nonzero(run & ends)  # ends are never bed, so the run is maximal
        np.add.at(marks, (s[rows], cols), 1)
        np.add.at(marks, (s[rows] + k, cols), -1)
    return np.cumsum(marks, axis=0)[:n] > 0


def close_furrow_breaks(grid: SemanticGridMap, max_break_m: float) -> tuple[SemanticGridMap, int]:
    """The map with short planting_bed breaks in its furrows relabelled furrow (module docstring),
    and the number of cells relabelled."""
    table = grid.class_table
    axis = fill_axis(grid.classes)
    classes = np.moveaxis(grid.classes, axis, 0)
    max_cells = int(np.floor(max_break_m / grid.resolution + 1e-9))
    breaks = furrow_break_mask(
        classes, table.id("furrow"), table.id("planting_bed"), table.id("paved_path"), max_cells
    )
    if not breaks.any():
        return grid, 0
    closed = classes.copy()
    closed[breaks] = table.id("furrow")
    out = np.ascontiguousarray(np.moveaxis(closed, 0, axis))
    return (
        SemanticGridMap(out, grid.resolution, grid.origin, table, dict(grid.metadata or {})),
        int(breaks.sum()),
    )
