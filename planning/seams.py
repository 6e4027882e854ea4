"""Fill thin seams of unknown cells that observed cells enclose, before planning.

A map built by ``infer_rgbd.py`` from a drive along the paved path holds, at the mouth of every
furrow, a pocket of unknown cells a few cells thick between the path and the beds. Theta treats
unknown as forbidden, so these seams alone block every bed. A seam is a connected group of
unknown cells (8-connected) that does not touch the map's border and is at most
``max_thickness_m`` thick along the *fill axis*, the axis along which the map's classes change
least (along the beds on a greenhouse map). Each of its cells takes the class of the nearer of
the two known cells that bound it along that axis, so a furrow is continued down to the path
instead of being cut by the beds beside it (which a nearest-cell fill in 2-D would do).
Unknown areas that reach the border or are thicker stay unknown, hence forbidden.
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
