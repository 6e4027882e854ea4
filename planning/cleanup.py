"""Map cleanup: the explicit, logged step between mapping and planning.

The planner plans on the map it is given and never edits it. A map built from images carries
errors that block a tracked robot for reasons that are not there in the greenhouse; this stage
repairs four kinds of them and adds two margins, each optional, and writes what it changed as a
layer beside the cleaned map (``cleanup_layer.npy``: 0 = unchanged, ``SEAM_FILLED``,
``SPECK_REMOVED``, ``ROW_FITTED``, ``BREAK_CLOSED``, ``BED_PADDED``, ``POLE_PADDED``), so that the
plan's picture and any count of crushed crop can tell an edit from a measurement. The two
described here, and ``remove_path_specks``, ``fit_furrow_rows`` (off on the cleaned map; the repair
of the fallback map, ``fallback_config``), ``pad_beds`` and ``pad_poles`` (the margins, last; the
second off by default), whose docstrings say what they do;
docs/planning.md ("Map cleanup") gives what each is worth on maps the planner was not tuned on.

Thin unknown seams. A map built by ``infer_rgbd.py`` from a drive along the paved path holds, at
the mouth of every furrow, a pocket of unknown cells a few cells thick between the path and the
beds. Theta treats unknown as forbidden, so these seams alone block every bed. A seam is a
connected group of unknown cells (8-connected) that does not touch the map's border and is at
most ``fill_unknown_seams_m`` thick along the *fill axis*, the axis along which the map's
classes change least (along the beds on a greenhouse map). Each of its cells takes the class of
the nearer of the two known cells that bound it along that axis, so a furrow is continued down
to the path instead of being cut by the beds beside it (which a nearest-cell fill in 2-D would
do). Unknown areas that reach the border or are thicker stay unknown, hence forbidden.

Short furrow breaks. A furrow is continuous along the beds, from the paved path to the bed's
far end, but on a map built from images it comes with breaks: single planting_bed cells where
the furrow is a few pixels wide far from the camera, and a band of planting_bed a few cells long
at its mouth, right behind the path's edge, where the camera sees the furrow floor only past the
occluding edge and the network's 1/4-resolution output bleeds the bed ends into it.
``close_furrow_breaks`` relabels as furrow every run of planting_bed cells along the fill axis no
longer than ``close_furrow_breaks_m`` that has furrow on one end and furrow or paved path on the
other. A bed (metres long) never qualifies, a bed's end at the path has bed beyond it, and
background (poles, walls) is never touched, so no obstacle is removed.

    python -m planning.cleanup map=outputs/infer_rgbd/survey_56m_given/grid_map.yaml
"""

from __future__ import annotations

import hashlib
import logging
import os
import shutil
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from scipy import ndimage

from core.classes import UNKNOWN
from core.config import require
from core.gridmap import SemanticGridMap
from core.io import atomic_path, save_png, write_json
from planning.greenhouse import bed_area_frame, detect_layout, furrow_edge_fit

log = logging.getLogger(__name__)

UNCHANGED, SEAM_FILLED, BREAK_CLOSED, ROW_FITTED, SPECK_REMOVED, BED_PADDED, POLE_PADDED = 0, 1, 2, 3, 4, 5, 6
LAYER_FILE = "cleanup_layer.npy"
FALLBACK_DIR = "fallback"  # the row-fitted map, beside the cleaned one (``fallback_config``)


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


def fit_furrow_rows(
    grid: SemanticGridMap, margin_m: float, window_m: float = 0.15
) -> tuple[SemanticGridMap, int]:
    """The map with each furrow made the straight band fitted to it, and the cells changed.

    A furrow of a built map has edges that wander by a cell or two from row to row, breaks and a
    ragged mouth, while the furrow itself is a straight channel of one width, at its own slight
    angle. In the layout's frame (bed area sheared by the rows' slope, ``planning.greenhouse``),
    each furrow's centre line and width are fitted to its cells within ``window_m`` of the strip
    the layout found, from the path's edge to the furrow's last observed row
    (``planning.greenhouse.furrow_edge_fit``). The band becomes the furrow: a cell whose centre
    lies at least ``margin_m`` inside the band's edges is furrow (planting_bed cells there become
    furrow), furrow cells beside it (within the window) planting_bed. The margin keeps the tracks
    off the crop where a true furrow is a centimetre or two narrower than the straight band: the
    twin's bed edges wave by about 2 cm. Background (poles), paved path and unknown cells are
    never changed.
    """
    try:
        layout = detect_layout(grid)
    except ValueError:
        return grid, 0
    table = grid.class_table
    furrow, bed = table.id("furrow"), table.id("planting_bed")
    res = grid.resolution
    margin, window = margin_m / res, int(round(window_m / res))
    nx = grid.shape[1]
    rows, frame = bed_area_frame(grid, layout)
    fitted = frame.copy()
    cols = np.arange(nx)
    for strip in layout.furrows:
        fit = furrow_edge_fit(frame, strip, furrow, window)
        if fit is None:
            continue
        reach = np.arange(fit.reach)
        # a cell is furrow when its centre lies ``margin`` inside the band's edges (half a cell
        # beyond the first and last fitted columns' centres)
        first = np.ceil(fit.first_column(reach) - 0.5 + margin - 1e-9).astype(int)
        last = np.floor(fit.last_column(reach) + 0.5 - margin + 1e-9).astype(int)
        inside = (cols[None, :] >= first[:, None]) & (cols[None, :] <= last[:, None])
        near = (cols[None, :] >= strip.ix0 - window) & (cols[None, :] <= strip.ix1 + window)
        fitted[reach] = np.where(inside & (frame[reach] == bed), furrow, fitted[reach])
        fitted[reach] = np.where(near & ~inside & (frame[reach] == furrow), bed, fitted[reach])
    changed = fitted != frame
    if not changed.any():
        return grid, 0
    # back from the layout's frame: frame column c of map row iy is map column c + row_shift(iy)
    d, c = np.nonzero(changed)
    iy = rows[d]
    ix = c + layout.row_shift(iy)
    ok = (ix >= 0) & (ix < nx)
    classes = grid.classes.copy()
    classes[iy[ok], ix[ok]] = fitted[d[ok], c[ok]]
    return (
        SemanticGridMap(classes, grid.resolution, grid.origin, table, dict(grid.metadata or {})),
        int(ok.sum()),
    )


def remove_path_specks(grid: SemanticGridMap, max_area_m2: float) -> tuple[SemanticGridMap, int]:
    """The map with background specks on the paved path's edges relabelled, and the cells changed.

    A built map carries single background cells where the path's edge (a kerb, a shadow, a
    depth drop-out) was labelled background; the robot's body may not be over background, so a
    speck alone closes the entry of a bed. A speck is a group of background cells (8-connected)
    no larger than ``max_area_m2`` that touches paved path; each of its cells takes the class of
    the nearest cell that is not background. Keep ``max_area_m2`` below the cross-section of the
    thinnest real obstacle (a 10 cm support pole is 0.008 m^2): a larger group is never touched.
    """
    table = grid.class_table
    background = grid.classes == table.id("background")
    labels, n = ndimage.label(background, structure=np.ones((3, 3), bool))
    if n == 0:
        return grid, 0
    area = ndimage.sum_labels(np.ones(grid.shape), labels, np.arange(1, n + 1)) * grid.resolution**2
    near_path = ndimage.binary_dilation(grid.classes == table.id("paved_path"), np.ones((3, 3), bool))
    touches = np.zeros(n + 1, bool)
    touches[np.unique(labels[near_path & background])] = True
    small = np.concatenate([[False], area <= max_area_m2 + 1e-12]) & touches
    specks = small[labels]
    if not specks.any():
        return grid, 0
    _, (iy, ix) = ndimage.distance_transform_edt(background, return_indices=True)
    classes = grid.classes.copy()
    classes[specks] = grid.classes[iy[specks], ix[specks]]
    return (
        SemanticGridMap(classes, grid.resolution, grid.origin, table, dict(grid.metadata or {})),
        int(specks.sum()),
    )


def pad_beds(grid: SemanticGridMap, margin_m: float) -> tuple[SemanticGridMap, int]:
    """The map with the paved path's cells within ``margin_m`` of a bed's end relabelled
    planting_bed, and the cells relabelled.

    Where a built map's bed meets the path, its end is uncertain by a cell: on the twin's 56 m
    survey one bed column in seven ends a cell short of the true bed, and a robot turning in place
    in front of it sweeps a track corner over the true bed's first row. The margin is a keep-out
    for the tracks, not a repair (the body may pass over it, as over any bed). It runs along the
    fill axis only (along the beds, ``margin_m`` rounded down to whole cells): a path cell in front
    of a furrow has furrow beyond it, so it stays path, and a track driving straight into the
    furrow crosses no padded cell.
    """
    cells = int(np.floor(margin_m / grid.resolution + 1e-9))
    if cells < 1:
        return grid, 0
    table = grid.class_table
    bed, path = table.id("planting_bed"), table.id("paved_path")
    reach = np.ones((2 * cells + 1, 1) if fill_axis(grid.classes) == 0 else (1, 2 * cells + 1), bool)
    padded = ndimage.binary_dilation(grid.classes == bed, reach) & (grid.classes == path)
    return _relabelled(grid, padded, bed)


def _relabelled(grid: SemanticGridMap, cells: np.ndarray, class_id: int) -> tuple[SemanticGridMap, int]:
    """``grid`` with its ``cells`` (a mask) given ``class_id``, and how many there are: a margin's
    result (``pad_beds``, ``pad_poles``)."""
    if not cells.any():
        return grid, 0
    classes = grid.classes.copy()
    classes[cells] = class_id
    return (
        SemanticGridMap(classes, grid.resolution, grid.origin, grid.class_table, dict(grid.metadata or {})),
        int(cells.sum()),
    )


#: Widest background blob (m, along either axis) that ``pad_poles`` takes for a pole: a 20 cm post
#: with a cell of blur on each side; walls, kerbs and the hall's ends run for metres.
POLE_MAX_SIZE_M = 0.4


def pad_poles(grid: SemanticGridMap, margin_m: float) -> tuple[SemanticGridMap, int]:
    """The map with the furrow and planting_bed cells within ``margin_m`` of a pole relabelled
    background, and the cells relabelled.

    A pole is a background blob at most ``POLE_MAX_SIZE_M`` across that touches no paved path (a
    support post standing in a furrow or a bed). A built map places it to within a cell and often
    draws it a cell thin, and a track that passes it by the width of that cell on the map clips it
    in the greenhouse. The margin is a keep-out, not a repair: the cells under it are not said to
    be a pole, only too near one for the tracks and the body. ``margin_m`` is rounded down to
    whole cells and grown in every direction (8-connected).
    """
    cells = int(np.floor(margin_m / grid.resolution + 1e-9))
    if cells < 1:
        return grid, 0
    table = grid.class_table
    background, path = table.id("background"), table.id("paved_path")
    ground = np.isin(grid.classes, (table.id("furrow"), table.id("planting_bed")))
    labels, n = ndimage.label(grid.classes == background, np.ones((3, 3), bool))
    if n == 0:
        return grid, 0
    widest = int(np.floor(POLE_MAX_SIZE_M / grid.resolution + 1e-9))
    is_pole = np.zeros(n + 1, bool)
    for k, box in enumerate(ndimage.find_objects(labels), start=1):
        is_pole[k] = max(box[0].stop - box[0].start, box[1].stop - box[1].start) <= widest
    is_pole[np.unique(labels[ndimage.binary_dilation(grid.classes == path, np.ones((3, 3), bool))])] = False
    is_pole[0] = False
    poles = is_pole[labels]
    padded = ndimage.binary_dilation(poles, np.ones((3, 3), bool), iterations=cells) & ground
    return _relabelled(grid, padded, background)


@dataclass
class CleanupConfig:
    """Which repairs run (``null`` turns one off) and how large an error each may repair, metres."""

    fill_unknown_seams_m: float | None = 0.5
    remove_path_specks_m2: float | None = 0.005
    fit_furrow_rows_margin_m: float | None = None
    close_furrow_breaks_m: float | None = 0.2
    pad_beds_m: float | None = 0.05
    pad_poles_m: float | None = None
    fallback_fit_furrow_rows_margin_m: float | None = 0.0125
    fallback_close_furrow_breaks_m: float | None = 0.2  # its own: on also where the cleaned map has it off

    def __post_init__(self) -> None:
        for key in ("fit_furrow_rows_margin_m", "fallback_fit_furrow_rows_margin_m"):
            value = getattr(self, key)
            require(value is None or value >= 0, key, "must be null (off) or >= 0")
        for key in ("fill_unknown_seams_m", "remove_path_specks_m2", "close_furrow_breaks_m", "pad_beds_m",
                    "pad_poles_m", "fallback_close_furrow_breaks_m"):
            value = getattr(self, key)
            require(value is None or value > 0, key, "must be null (off) or positive")


@dataclass
class CleanupCLIConfig(CleanupConfig):
    """``python -m planning.cleanup`` (conf/cleanup.yaml): the map to clean and where to write."""

    map: str = "outputs/infer_rgbd/survey_56m_given/grid_map.yaml"
    output_dir: str | None = None  # null = a folder "cleaned" beside the map


@dataclass
class CleanupResult:
    """The cleaned map and the layer of edits (``UNCHANGED``, ``SEAM_FILLED``, ``SPECK_REMOVED``,
    ``ROW_FITTED``, ``BREAK_CLOSED``, ``BED_PADDED`` per cell)."""

    grid: SemanticGridMap
    layer: np.ndarray

    @property
    def counts(self) -> dict[str, int]:
        return {
            "seam_cells_filled": int((self.layer == SEAM_FILLED).sum()),
            "path_speck_cells_removed": int((self.layer == SPECK_REMOVED).sum()),
            "furrow_row_cells_fitted": int((self.layer == ROW_FITTED).sum()),
            "furrow_break_cells_closed": int((self.layer == BREAK_CLOSED).sum()),
            "path_cells_padded": int((self.layer == BED_PADDED).sum()),
            "pole_cells_padded": int((self.layer == POLE_PADDED).sum()),
        }


def clean_map(grid: SemanticGridMap, cfg: CleanupConfig) -> CleanupResult:
    """Run the enabled repairs in order: seams first (a filled seam can reveal a furrow break), then
    the furrow-row fit, then the breaks it left; the bed padding last, on the repaired beds."""
    layer = np.full(grid.shape, UNCHANGED, np.int8)
    cleaned = grid
    steps = (
        (cfg.fill_unknown_seams_m, fill_unknown_seams, SEAM_FILLED),
        (cfg.remove_path_specks_m2, remove_path_specks, SPECK_REMOVED),
        (cfg.fit_furrow_rows_margin_m, fit_furrow_rows, ROW_FITTED),
        (cfg.close_furrow_breaks_m, close_furrow_breaks, BREAK_CLOSED),
        (cfg.pad_beds_m, pad_beds, BED_PADDED),
        (cfg.pad_poles_m, pad_poles, POLE_PADDED),
    )
    for size, repair, code in steps:
        if size is None:
            continue
        repaired, _ = repair(cleaned, size)
        layer[repaired.classes != cleaned.classes] = code
        cleaned = repaired
    return CleanupResult(cleaned, layer)


def fallback_config(cfg: CleanupConfig) -> CleanupConfig | None:
    """The cleanup of the fallback map: ``cfg`` with the furrow-row fit at
    ``fallback_fit_furrow_rows_margin_m``, the break closing at ``fallback_close_furrow_breaks_m``
    and without the bed padding; None when that margin is off or ``cfg`` fits the rows itself.

    Both changes let the robot through where the cleaned map is cautious, and both cost crop
    where it was right. The row fit lets the tracks through furrows whose mapped edges wander, and
    on a map whose edges are right it leads them a centimetre or two onto the crop more often
    (docs/experiments/2026-12-24-row-fit-margin.md). The padding keeps a turning track off a bed's
    corners, the very cells where a track running along a furrow's outer edge enters it: on the
    authors' map it blocks most beds (docs/experiments/2026-12-24-fallback-map.md). So neither
    change is made to the whole map; ``python -m planning`` plans a bed on this second map only
    where the cleaned map does not let the robot work it (``fallback_map``), and says so.
    The break closing has a setting of its own so that a cleaned map made without it (``make
    demo``'s) still has a fallback that opens a furrow whose mouth the map calls bed
    (docs/experiments/2026-12-25-fallback-breaks.md).
    """
    if cfg.fallback_fit_furrow_rows_margin_m is None or cfg.fit_furrow_rows_margin_m is not None:
        return None
    margin = cfg.fallback_fit_furrow_rows_margin_m
    return replace(cfg, fit_furrow_rows_margin_m=margin, pad_beds_m=None,
                   close_furrow_breaks_m=cfg.fallback_close_furrow_breaks_m,
                   fallback_fit_furrow_rows_margin_m=None, fallback_close_furrow_breaks_m=None)


def map_digest(grid: SemanticGridMap) -> str:
    """A short fingerprint of a map's cells and grid, to tell whether two cleaned maps share a source."""
    h = hashlib.sha256(repr((grid.shape, float(grid.resolution), tuple(map(float, grid.origin)))).encode())
    h.update(np.ascontiguousarray(grid.classes).tobytes())
    return h.hexdigest()[:16]


def source_digest(grid: SemanticGridMap) -> str | None:
    """The fingerprint of the map ``grid`` was cleaned from (``map_digest``), its own when it was not
    cleaned, None for a map cleaned before the fingerprint was written."""
    info = (grid.metadata or {}).get("cleanup")
    return map_digest(grid) if not info else info.get("source_digest")


def load_layer(grid: SemanticGridMap, map_path: str | os.PathLike) -> np.ndarray | None:
    """The cleanup layer a cleaned map names in its metadata (None for a map that was not cleaned)."""
    info = (grid.metadata or {}).get("cleanup")
    if not info:
        return None
    path = Path(map_path).parent / info["layer"]
    if not path.is_file():
        raise FileNotFoundError(f"{path}: cleanup layer named by {map_path} not found")
    layer = np.load(path)
    if layer.shape != grid.shape:
        raise ValueError(f"{path}: cleanup layer of shape {layer.shape} for a map of shape {grid.shape}")
    return layer


def write_cleaned(
    result: CleanupResult, source: str, cfg: CleanupConfig, out_dir: str | os.PathLike, digest: str
) -> Path:
    """``grid_map.{yaml,npy,png}`` (the cleaned map, naming its source, the source's ``map_digest``
    and the layer), the layer,
    ``cleanup.json`` (settings and counts) and ``cleanup.png`` (the edits drawn on the map)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    info = {
        "source": str(source),
        "source_digest": digest,
        "layer": LAYER_FILE,
        **result.counts,
        "fill_unknown_seams_m": cfg.fill_unknown_seams_m,
        "remove_path_specks_m2": cfg.remove_path_specks_m2,
        "fit_furrow_rows_margin_m": cfg.fit_furrow_rows_margin_m,
        "close_furrow_breaks_m": cfg.close_furrow_breaks_m,
        "pad_beds_m": cfg.pad_beds_m,
        "pad_poles_m": cfg.pad_poles_m,
        "fallback_fit_furrow_rows_margin_m": cfg.fallback_fit_furrow_rows_margin_m,
        "fallback_close_furrow_breaks_m": cfg.fallback_close_furrow_breaks_m,
    }
    with atomic_path(out / LAYER_FILE) as tmp:
        with open(tmp, "wb") as f:
            np.save(f, result.layer)
    grid = result.grid
    meta = {**(grid.metadata or {}), "cleanup": info}
    cleaned = SemanticGridMap(grid.classes, grid.resolution, grid.origin, grid.class_table, meta)
    cleaned.save(out / "grid_map.yaml")
    write_json(out / "cleanup.json", info)
    draw_cleanup(grid, result.layer, out / "cleanup.png", f"{source}: cleaned")
    return out


LAYER_COLOURS = {SEAM_FILLED: (1.0, 0.0, 1.0), SPECK_REMOVED: (1.0, 1.0, 0.0), ROW_FITTED: (1.0, 0.6, 0.0),
                 BREAK_CLOSED: (0.0, 0.9, 1.0), BED_PADDED: (0.1, 0.3, 1.0), POLE_PADDED: (1.0, 0.2, 0.2)}
LAYER_NAMES = {SEAM_FILLED: "unknown seam filled", SPECK_REMOVED: "path-edge speck removed",
               ROW_FITTED: "furrow row fitted", BREAK_CLOSED: "furrow break closed",
               BED_PADDED: "path padded as bed", POLE_PADDED: "ground padded around a pole"}


def layer_overlay(layer: np.ndarray) -> np.ndarray:
    """RGBA image of the edits (transparent where unchanged), top row = largest y like ``to_rgb``."""
    rgba = np.zeros((*layer.shape, 4))
    for code, colour in LAYER_COLOURS.items():
        rgba[layer == code] = (*colour, 0.8)
    return rgba[::-1]


def draw_cleanup(grid: SemanticGridMap, layer: np.ndarray, path: str | os.PathLike, title: str) -> Path:
    """The cleaned map with every edited cell drawn in its edit's colour."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    x0, x1, y0, y1 = grid.extent
    width = 12.0
    fig, ax = plt.subplots(figsize=(width, max(2.5, width * (y1 - y0) / max(x1 - x0, 1e-9)) + 0.6))
    ax.imshow(grid.to_rgb(), extent=(x0, x1, y0, y1), interpolation="nearest")
    ax.imshow(layer_overlay(layer), extent=(x0, x1, y0, y1), interpolation="nearest")
    counts = {code: int((layer == code).sum()) for code in LAYER_COLOURS}
    ax.legend(handles=[Patch(color=LAYER_COLOURS[c], label=f"{LAYER_NAMES[c]} ({n} cells)")
                       for c, n in counts.items()], fontsize=7, loc="upper right")
    ax.set_title(title, fontsize=9)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    fig.tight_layout()
    return save_png(fig, path)


def run(cfg: CleanupCLIConfig) -> tuple[Path, CleanupResult]:
    """Clean the map of ``cfg`` and write the outputs, with the fallback map in ``fallback/``
    (``fallback_config``) when it is on; returns the output folder and the main result."""
    source = Path(cfg.map)
    grid = SemanticGridMap.load(source)
    result = clean_map(grid, cfg)
    out = Path(cfg.output_dir) if cfg.output_dir else source.parent / "cleaned"
    digest = map_digest(grid)
    write_cleaned(result, str(source), cfg, out, digest)
    for key, n in result.counts.items():
        log.info("cleanup: %s: %d", key, n)
    fallback = fallback_config(cfg)
    if fallback is not None:
        rows = clean_map(grid, fallback)
        write_cleaned(rows, str(source), fallback, out / FALLBACK_DIR, digest)
        log.info("cleanup: fallback map (furrow rows fitted, %d cells) in %s",
                 rows.counts["furrow_row_cells_fitted"], out / FALLBACK_DIR)
    elif (out / FALLBACK_DIR).exists():  # a fallback left by an earlier run would no longer match
        shutil.rmtree(out / FALLBACK_DIR)
    return out, result


def cli() -> None:
    """``python -m planning.cleanup``: clean a map given on the command line (Hydra overrides)."""
    from hydra.core.config_store import ConfigStore
    from omegaconf import DictConfig

    from core.cli import hydra_main
    from core.config import to_typed

    ConfigStore.instance().store(name="cleanup_schema", node=CleanupCLIConfig)

    @hydra_main("python -m planning.cleanup", "cleanup")
    def main(cfg: DictConfig) -> None:
        out, result = run(to_typed(cfg, CleanupCLIConfig))
        counts = ", ".join(f"{k} {v}" for k, v in result.counts.items())
        print(f"python -m planning.cleanup: {counts}; wrote {out}")

    main()


if __name__ == "__main__":
    cli()
