"""Seeded imperfect greenhouse maps: ``(truth, observed)`` pairs made from the digital twin's raster.

The twin's true raster is perfect: beds and furrows run exactly along +y, edges sit where the
layout says and every cell is known. Maps reconstructed from images are not like that, and
planners should be measured on maps that are not either. From a twin raster this module makes

- ``truth``: the greenhouse as it really is, its rows slanted against the grid: one
  greenhouse-wide angle uniform in ``+/- max_slant_deg * severity`` plus, per furrow, a
  deviation uniform in ``+/- furrow_slant_deg * severity``. Only the bed area (rows beyond the
  paved path's far edge ``y_edge``) is warped, along x: the class at output cell ``(x, y)`` is
  the twin's class at ``x - u(x, y)``, ``u = (y - y_edge) tan(theta(x, y))``. ``theta`` is the
  furrow's own angle across each furrow (its mean edges plus a margin for their waviness) and
  linear in x across each bed between two furrows, on that row: furrows (and the poles in them)
  move rigidly, keeping their width, and the bed between two furrows of different angles widens
  or narrows smoothly.
- ``observed``: ``truth`` degraded as a map built from images is (see ``Degradation``), every
  effect scaled by ``severity`` in [0, 1]; severity 0 gives ``observed == truth``.

``imperfect_maps`` yields the benchmark set (5 seeds x 5 severities x 2 resolutions = 50 maps
by default), cropped to the first ``depth_m`` metres of beds and to ``x_range_m`` along the path,
kerb, path and walls kept. All randomness comes from ``np.random.default_rng`` seeded per map and
per effect, so any one map can be rebuilt alone, and turning one effect off leaves the others
as they were.

    .venv/bin/python -m benchmarks.imperfect_maps   # builds the default set, prints a summary
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field, replace
from functools import lru_cache

import numpy as np
from scipy import ndimage

from core.classes import GREENHOUSE, UNKNOWN
from core.gridmap import SemanticGridMap
from datasets.synthetic.config import GreenhouseConfig
from datasets.synthetic.layout import build_layout

BACKGROUND = GREENHOUSE.id("background")
BED = GREENHOUSE.id("planting_bed")
FURROW = GREENHOUSE.id("furrow")
PATH = GREENHOUSE.id("paved_path")

DEFAULT_SEEDS: tuple[int, ...] = (0, 1, 2, 3, 4)
DEFAULT_SEVERITIES: tuple[float, ...] = (0.0, 0.25, 0.5, 0.75, 1.0)
DEFAULT_RESOLUTIONS: tuple[float, ...] = (0.05, 0.025)

# Random streams, one per effect: a map's draws for one effect do not depend on the others.
_SLANT, _JITTER, _BREAKS, _SPECKS, _MOUTH, _PATH_SPECKS, _HOLES = range(7)


@dataclass(frozen=True)
class Degradation:
    """How imperfect a map is: ``severity`` in [0, 1] scales every effect; the rest are the rates
    at severity 1. Cell counts are in cells of the map (whatever its resolution), lengths in metres.
    """

    severity: float = 1.0
    # truth: rows slanted against the grid
    max_slant_deg: float = 5.0  # greenhouse-wide slant, uniform in +/- this
    furrow_slant_deg: float = 1.0  # each furrow's own deviation from it, uniform in +/- this
    # edge jitter: every bed/furrow edge moved along x by smooth noise along y
    jitter_cells: float = 2.0  # largest shift (cells); the noise's std is 0.75 of it, so most shifts are 1-2
    jitter_correlation_m: tuple[float, float] = (0.5, 1.5)  # per-edge correlation length (2 sigma), uniform
    # bed cells inside furrows
    speck_rate: float = 0.005  # probability of a furrow cell turning into a one-cell planting_bed speck
    breaks_per_m: float = 0.5  # planting_bed breaks across a furrow, per metre of furrow (Poisson)
    break_cells: tuple[int, int] = (1, 4)  # length of a break along y, cells, uniform inclusive
    # ragged furrow mouths at the path's edge
    mouth_depth_m: tuple[float, float] = (0.05, 0.3)  # band depth per furrow, uniform (times severity)
    mouth_fill: float = 0.5  # share of the band's furrow cells turned
    mouth_unknown_share: float = 0.5  # of the turned cells, the share that become unknown (else bed)
    # background specks on the paved path's two edge rows
    path_speck_rate: float = 0.02  # probability per edge cell of a speck; half of them are 2 cells long
    # unknown holes in the bed area
    holes_per_m2: float = 0.03  # enclosed unknown discs per square metre of bed area (Poisson)
    hole_radius_cells: tuple[int, int] = (1, 4)  # uniform inclusive
    # not a noise: the survey's depth; beyond y_edge + this the map is unknown, at every severity
    survey_reach_m: float | None = None

    def __post_init__(self) -> None:
        if not 0.0 <= self.severity <= 1.0:
            raise ValueError(f"Degradation.severity must be in [0, 1], got {self.severity}")
        rates = ("max_slant_deg", "furrow_slant_deg", "jitter_cells", "speck_rate", "breaks_per_m",
                 "mouth_fill", "mouth_unknown_share", "path_speck_rate", "holes_per_m2")
        for name in rates:
            if getattr(self, name) < 0:
                raise ValueError(f"Degradation.{name} must be non-negative, got {getattr(self, name)}")
        for name in ("speck_rate", "mouth_fill", "mouth_unknown_share", "path_speck_rate"):
            if getattr(self, name) > 1:
                raise ValueError(f"Degradation.{name} is a probability, got {getattr(self, name)}")
        for name in ("jitter_correlation_m", "break_cells", "mouth_depth_m", "hole_radius_cells"):
            lo, hi = getattr(self, name)
            if not 0 < lo <= hi:
                raise ValueError(f"Degradation.{name} must be a range 0 < low <= high, got {(lo, hi)}")
        if self.survey_reach_m is not None and self.survey_reach_m <= 0:
            raise ValueError(f"Degradation.survey_reach_m must be positive or None, "
                             f"got {self.survey_reach_m}")


@dataclass(frozen=True)
class ImperfectMap:
    """One benchmark map: the real greenhouse (``truth``), what a survey made of it (``observed``),
    and the scene (entrance/exit points, path band, drawn slant angles, the twin's scene.json)."""

    seed: int
    severity: float
    resolution: float
    truth: SemanticGridMap
    observed: SemanticGridMap
    scene: dict = field(repr=False)
    degradation: Degradation = field(repr=False, default_factory=Degradation)

    @property
    def name(self) -> str:
        return f"seed{self.seed}_sev{self.severity:.2f}_res{self.resolution * 1000:g}mm"

    @property
    def truth_scene(self) -> dict:
        """The scene on the truth: ``truth`` shares the observed map's frame and grid."""
        return self.scene

    @property
    def truth_from_map(self) -> np.ndarray:
        """A path planned on ``observed`` lies on ``truth`` as it is."""
        return np.eye(4)


# ---------------------------------------------------------------------- randomness and geometry
def map_rng(seed: int, stream: int, severity: float | None = None, resolution: float | None = None,
            ) -> np.random.Generator:
    """The generator of one effect of one map; keys left None are not part of the seed."""
    key = [int(seed), int(stream)]
    if severity is not None:
        key.append(int(round(severity * 1_000_000)))
    if resolution is not None:
        key.append(int(round(resolution * 1_000_000_000)))
    return np.random.default_rng(key)


def first_row_above(grid: SemanticGridMap, y: float) -> int:
    """Index of the first row whose centre lies above ``y`` (the bed area starts there for y_edge)."""
    centres = grid.origin[1] + (np.arange(grid.shape[0]) + 0.5) * grid.resolution
    return int(np.searchsorted(centres, y, side="right"))


def crop(grid: SemanticGridMap, x_range: tuple[float, float], y_range: tuple[float, float],
         ) -> SemanticGridMap:
    """The cells whose centres lie in ``[x0, x1) x [y0, y1)``; world coordinates of cells unchanged."""
    res = grid.resolution
    cx = grid.origin[0] + (np.arange(grid.shape[1]) + 0.5) * res
    cy = grid.origin[1] + (np.arange(grid.shape[0]) + 0.5) * res
    ix = np.nonzero((cx >= x_range[0]) & (cx < x_range[1]))[0]
    iy = np.nonzero((cy >= y_range[0]) & (cy < y_range[1]))[0]
    if ix.size == 0 or iy.size == 0:
        raise ValueError(f"crop x {x_range} y {y_range} holds no cell of a map with extent {grid.extent}")
    classes = grid.classes[iy[0] : iy[-1] + 1, ix[0] : ix[-1] + 1].copy()
    # rounded so that 0.05 * 480 does not come back as 23.999999999999996
    origin = (round(grid.origin[0] + ix[0] * res, 9), round(grid.origin[1] + iy[0] * res, 9))
    return SemanticGridMap(classes, res, origin, grid.class_table, dict(grid.metadata))


# ---------------------------------------------------------------------- truth: slanted rows
def draw_slant(seed: int, n_furrows: int, deg: Degradation) -> tuple[float, np.ndarray]:
    """``(greenhouse-wide angle, per-furrow angles)`` in degrees, per-furrow = wide + own deviation.

    Drawn from the seed alone as unit numbers then scaled by the severity, so one seed slants the
    same way at every severity and resolution, only more or less.
    """
    rng = map_rng(seed, _SLANT)
    wide = rng.uniform(-1.0, 1.0) * deg.max_slant_deg * deg.severity
    own = rng.uniform(-1.0, 1.0, n_furrows) * deg.furrow_slant_deg * deg.severity
    return float(wide), wide + own


def slant(twin: SemanticGridMap, y_edge: float, furrow_spans: np.ndarray, furrow_deg: np.ndarray,
          margin_m: float = 0.08) -> SemanticGridMap:
    """The twin with its bed area (rows above ``y_edge``) slanted: furrow ``f``, spanning
    ``furrow_spans[f] = (x_min, x_max)`` at ``y_edge``, runs at ``furrow_deg[f]`` from +y
    (positive towards +x), rigidly over its span widened by ``margin_m`` on both sides (the
    twin's edges wander up to ~0.07 m from their means); across beds the angle is linear in x.

    Nearest-neighbour resampling along x; cells read from beyond the map are background.
    """
    spans = np.asarray(furrow_spans, float).reshape(-1, 2)
    order = np.argsort(spans[:, 0])
    spans, angles = spans[order], np.radians(np.asarray(furrow_deg, float)[order])
    res, (ox, oy) = twin.resolution, twin.origin
    ny, nx = twin.shape
    row0 = first_row_above(twin, y_edge)
    out = twin.classes.copy()
    if row0 >= ny or len(spans) == 0:
        return SemanticGridMap(out, res, twin.origin, twin.class_table, dict(twin.metadata))
    # the margin may use at most a third of each bed, so the knots stay in order
    beds = spans[1:, 0] - spans[:-1, 1]
    pad = np.minimum(margin_m, np.concatenate([[np.inf], beds / 3]))
    lo = spans[:, 0] - pad
    hi = spans[:, 1] + np.minimum(margin_m, np.concatenate([beds / 3, [np.inf]]))
    knots = np.stack([lo, hi], axis=1).ravel()  # x_min, x_max of furrow 0, of furrow 1, ...
    values = np.repeat(angles, 2)
    depth = oy + (np.arange(row0, ny) + 0.5) * res - y_edge  # (rows,) y - y_edge
    xc = ox + (np.arange(nx) + 0.5) * res
    # where the knots are on each row: every furrow has moved by its own angle
    moved = knots[None, :] + depth[:, None] * np.tan(values)[None, :]
    theta = np.stack([np.interp(xc, k, values) for k in moved])
    x_src = xc[None, :] - depth[:, None] * np.tan(theta)
    ix = np.floor((x_src - ox) / res).astype(np.int64)
    inside = (ix >= 0) & (ix < nx)
    rows = np.arange(row0, ny)[:, None]
    out[row0:] = np.where(inside, twin.classes[rows, np.clip(ix, 0, nx - 1)], BACKGROUND)
    return SemanticGridMap(out, res, twin.origin, twin.class_table, dict(twin.metadata))


# ---------------------------------------------------------------------- observed: the effects
def furrow_labels(area: np.ndarray) -> tuple[np.ndarray, int]:
    """4-connected furrows of a bed-area array: labels 1..n (0 elsewhere) and n."""
    labels, n = ndimage.label(area == FURROW)
    return labels, int(n)


def smooth_noise(rng: np.random.Generator, length: int, sigma_cells: np.ndarray) -> np.ndarray:
    """``(len(sigma_cells), length)`` unit-std Gaussian noise, row ``k`` smoothed with ``sigma_cells[k]``."""
    out = np.empty((len(sigma_cells), length))
    for k, sigma in enumerate(sigma_cells):
        white = rng.standard_normal(length)
        # the filter shrinks the std by the kernel's L2 norm; divide it back out
        t = np.arange(-int(4 * sigma + 0.5), int(4 * sigma + 0.5) + 1)
        kernel = np.exp(-0.5 * (t / sigma) ** 2)
        norm = np.sqrt(np.sum((kernel / kernel.sum()) ** 2))
        out[k] = ndimage.gaussian_filter1d(white, sigma, mode="wrap") / norm
    return out


def jitter_edges(classes: np.ndarray, row0: int, resolution: float, deg: Degradation,
                 rng: np.random.Generator) -> np.ndarray:
    """Bed/furrow edges of the rows from ``row0`` moved along x by smooth per-edge noise.

    Every furrow has a left and a right edge; each gets its own noise along y (correlation length
    drawn from ``jitter_correlation_m``), std ``0.75 jitter_cells severity`` rounded to cells and
    clipped to ``ceil(jitter_cells severity)``. A shift paints the side it grows over, and only
    cells of the class it replaces, so walls and poles stay.
    """
    out = classes.copy()
    max_shift = math.ceil(deg.jitter_cells * deg.severity - 1e-9)
    area = classes[row0:]
    labels, n = furrow_labels(area)
    if max_shift <= 0 or n == 0:
        return out
    corr = rng.uniform(*deg.jitter_correlation_m, 2 * n)
    noise = smooth_noise(rng, area.shape[0], corr / 2 / resolution)  # correlation length = 2 sigma
    shifts = np.clip(np.rint(noise * 0.75 * deg.jitter_cells * deg.severity), -max_shift, max_shift)
    left, right = area[:, :-1], area[:, 1:]
    # a boundary lies between columns xb - 1 and xb; edge 2 (f - 1) is furrow f's left, 2 f - 1 its right
    iy_l, jx_l = np.nonzero((left == BED) & (right == FURROW))
    iy_r, jx_r = np.nonzero((left == FURROW) & (right == BED))
    iy = np.concatenate([iy_l, iy_r])
    xb = np.concatenate([jx_l, jx_r]) + 1
    edge = np.concatenate([2 * (labels[iy_l, jx_l + 1] - 1), 2 * labels[iy_r, jx_r] - 1])
    d = shifts[edge, iy].astype(np.int64)
    low_class, high_class = area[iy, xb - 1], area[iy, xb]
    view = out[row0:]
    for k in range(1, max_shift + 1):
        # d >= k: the low-x side grows over cell xb + k - 1; d <= -k: the high-x side over xb - k
        grow = (d >= k) & (xb + k - 1 < area.shape[1])
        tx = xb[grow] + k - 1
        ok = area[iy[grow], tx] == high_class[grow]
        view[iy[grow][ok], tx[ok]] = low_class[grow][ok]
        grow = (d <= -k) & (xb - k >= 0)
        tx = xb[grow] - k
        ok = area[iy[grow], tx] == low_class[grow]
        view[iy[grow][ok], tx[ok]] = high_class[grow][ok]
    return out


def furrow_breaks(classes: np.ndarray, row0: int, resolution: float, deg: Degradation,
                  rng: np.random.Generator) -> np.ndarray:
    """Short planting_bed runs across furrows: ``Poisson(breaks_per_m * severity * length)`` per
    furrow, each ``break_cells`` rows long and spanning the furrow's whole width in those rows."""
    out = classes.copy()
    area = out[row0:]
    labels, n = furrow_labels(area)
    if n == 0 or deg.breaks_per_m * deg.severity <= 0:
        return out
    broken = np.zeros((n + 1, area.shape[0]), bool)  # broken[f, row]
    for f, box in enumerate(ndimage.find_objects(labels), start=1):
        r0, r1 = box[0].start, box[0].stop
        count = rng.poisson(deg.breaks_per_m * deg.severity * (r1 - r0) * resolution)
        starts = rng.integers(r0, r1, count)
        lengths = rng.integers(deg.break_cells[0], deg.break_cells[1] + 1, count)
        for s, length in zip(starts, lengths):
            broken[f, s : s + length] = True
    rows = np.arange(area.shape[0])[:, None]
    area[(labels > 0) & broken[labels, rows]] = BED
    return out


def furrow_specks(classes: np.ndarray, row0: int, deg: Degradation, rng: np.random.Generator) -> np.ndarray:
    """One-cell planting_bed specks: each furrow cell of the bed area with ``speck_rate * severity``."""
    out = classes.copy()
    area = out[row0:]
    area[(area == FURROW) & (rng.random(area.shape) < deg.speck_rate * deg.severity)] = BED
    return out


def ragged_mouths(classes: np.ndarray, row0: int, resolution: float, deg: Degradation,
                  rng: np.random.Generator) -> np.ndarray:
    """The first ``mouth_depth_m * severity`` of each furrow behind the path's edge made ragged.

    Each furrow draws a band depth, each column scales it by U(0.5, 1) so the band's far side is
    ragged; in the band ``mouth_fill`` of the furrow cells turn into unknown
    (``mouth_unknown_share`` of them) or planting_bed, as a survey that sees the mouths at a
    grazing angle from the path maps them.
    """
    out = classes.copy()
    band_rows = int(math.ceil(deg.mouth_depth_m[1] * deg.severity / resolution))
    band = out[row0 : row0 + band_rows]
    labels, n = furrow_labels(out[row0:])
    if n == 0 or band.shape[0] == 0:
        return out
    labels = labels[: band.shape[0]]
    depth_m = np.concatenate([[0.0], rng.uniform(*deg.mouth_depth_m, n) * deg.severity])
    column = rng.uniform(0.5, 1.0, band.shape[1])
    depth_rows = depth_m[labels] * column[None, :] / resolution
    inside = (labels > 0) & (np.arange(band.shape[0])[:, None] < depth_rows)
    turned = inside & (rng.random(band.shape) < deg.mouth_fill)
    unknown = rng.random(band.shape) < deg.mouth_unknown_share
    band[turned & unknown] = UNKNOWN
    band[turned & ~unknown] = BED
    return out


def path_edge_specks(classes: np.ndarray, path_rows: tuple[int, int], deg: Degradation,
                     rng: np.random.Generator) -> np.ndarray:
    """Background specks of 1-2 cells on the paved path's first and last rows (its two edges):
    each path cell there with ``path_speck_rate * severity``, half of them taking the next cell
    along x too."""
    out = classes.copy()
    nx = out.shape[1]
    for iy in sorted(set(path_rows)):
        if not 0 <= iy < out.shape[0]:
            continue
        row = out[iy]
        seeds = np.nonzero((row == PATH) & (rng.random(nx) < deg.path_speck_rate * deg.severity))[0]
        pairs = seeds[(rng.random(seeds.size) < 0.5) & (seeds + 1 < nx)] + 1
        cells = np.concatenate([seeds, pairs[row[pairs] == PATH]])
        row[cells] = BACKGROUND
    return out


def unknown_holes(classes: np.ndarray, row0: int, row_end: int, resolution: float, deg: Degradation,
                  rng: np.random.Generator) -> np.ndarray:
    """Enclosed unknown discs in the bed rows ``[row0, row_end)``: ``Poisson(holes_per_m2 *
    severity * area)`` of them, radius ``hole_radius_cells``, kept one cell off the map border."""
    out = classes.copy()
    ny, nx = out.shape
    area_m2 = max(row_end - row0, 0) * nx * resolution**2
    count = rng.poisson(deg.holes_per_m2 * deg.severity * area_m2)
    radii = rng.integers(deg.hole_radius_cells[0], deg.hole_radius_cells[1] + 1, count)
    for r in radii:
        # the disc must fit in the bed rows and leave a ring of cells to the border
        lo_y, hi_y = row0 + r, min(row_end, ny - 1) - r - 1
        lo_x, hi_x = r + 1, nx - r - 2
        if lo_y > hi_y or lo_x > hi_x:
            continue
        cy, cx = rng.integers(lo_y, hi_y + 1), rng.integers(lo_x, hi_x + 1)
        dy, dx = np.ogrid[-r : r + 1, -r : r + 1]
        out[cy - r : cy + r + 1, cx - r : cx + r + 1][dy * dy + dx * dx <= r * r] = UNKNOWN
    return out


def cut_survey_reach(classes: np.ndarray, row_end: int) -> np.ndarray:
    """Every row from ``row_end`` on unknown: the survey did not see that deep into the beds."""
    out = classes.copy()
    out[row_end:] = UNKNOWN
    return out


def degrade(truth: SemanticGridMap, path_y: tuple[float, float], deg: Degradation, seed: int,
            ) -> SemanticGridMap:
    """``truth`` as a survey maps it: edge jitter, furrow breaks, furrow specks, ragged mouths,
    path-edge specks, unknown holes (all skipped at severity 0), then the survey reach.

    ``path_y`` is the paved path's ``(y_min, y_max)``; the bed area is the rows above ``y_max``.
    Every effect draws from its own generator keyed by (seed, effect, severity, resolution).
    """
    res = truth.resolution

    def rng(stream: int) -> np.random.Generator:
        return map_rng(seed, stream, deg.severity, res)

    row0 = first_row_above(truth, path_y[1])
    ny = truth.shape[0]
    reach = None if deg.survey_reach_m is None else first_row_above(truth, path_y[1] + deg.survey_reach_m)
    row_end = ny if reach is None else min(ny, reach)
    path_rows = (first_row_above(truth, path_y[0]), row0 - 1)
    c = truth.classes
    if deg.severity > 0:
        c = jitter_edges(c, row0, res, deg, rng(_JITTER))
        c = furrow_breaks(c, row0, res, deg, rng(_BREAKS))
        c = furrow_specks(c, row0, deg, rng(_SPECKS))
        c = ragged_mouths(c, row0, res, deg, rng(_MOUTH))
        c = path_edge_specks(c, path_rows, deg, rng(_PATH_SPECKS))
        c = unknown_holes(c, row0, row_end, res, deg, rng(_HOLES))
    if row_end < ny:
        c = cut_survey_reach(c, row_end)
    meta = {**truth.metadata, "source": "benchmarks.imperfect_maps observed", "severity": float(deg.severity)}
    return SemanticGridMap(c, res, truth.origin, truth.class_table, meta)


# ---------------------------------------------------------------------- the benchmark set
@lru_cache(maxsize=32)
def _twin_raster(seed: int, resolution: float, hall_width: float) -> tuple[np.ndarray, dict]:
    """The twin's true raster and scene.json, cached per (seed, resolution, hall width).

    ``build_layout`` is what ``build_greenhouse`` uses for ``true_raster`` and ``scene_dict``;
    calling it alone skips the meshes, plants and renderer (3 s per greenhouse) that maps do not need.
    """
    layout = build_layout(GreenhouseConfig(seed=seed, hall_width=hall_width))
    classes = layout.raster(resolution)
    classes.setflags(write=False)  # shared by every map of this twin: copied before any change
    return classes, layout.scene_dict()


def twin_map(seed: int, resolution: float, hall_width: float) -> tuple[SemanticGridMap, dict]:
    """The twin's true raster (as ``build_greenhouse(cfg).true_raster(resolution)``) and its scene."""
    classes, scene = _twin_raster(seed, float(resolution), float(hall_width))
    meta = {"source": "synthetic digital twin", "seed": seed}
    return SemanticGridMap(classes.copy(), resolution, (0.0, 0.0), metadata=meta), copy.deepcopy(scene)


def imperfect_map(seed: int, deg: Degradation, resolution: float = 0.05, depth_m: float = 7.0,
                  x_range_m: tuple[float, float] = (0.0, 24.0), hall_width: float | None = None,
                  ) -> ImperfectMap:
    """One ``(truth, observed)`` pair of twin ``seed`` (hall ``hall_width``, default ``x_range_m[1]``,
    so the crop ends at the far wall), cropped to ``x_range_m`` and to ``depth_m`` of beds."""
    hall_width = float(x_range_m[1] if hall_width is None else hall_width)
    twin, scene = twin_map(seed, resolution, hall_width)
    path_y = (scene["path"]["y_min"], scene["path"]["y_max"])
    rows = crop(twin, (twin.origin[0], twin.extent[1]), (twin.origin[1], path_y[1] + depth_m))
    spans = np.array([(f["x_min"], f["x_max"]) for f in scene["furrows"]])
    furrow_x = spans.mean(axis=1)
    wide, furrow_deg = draw_slant(seed, len(spans), deg)
    # slanted before the x crop, so that what slants into the crop comes from beyond it
    truth = crop(slant(rows, path_y[1], spans, furrow_deg), x_range_m, (rows.origin[1], rows.extent[3]))
    truth.metadata.update({"source": "benchmarks.imperfect_maps truth", "slant_deg": wide,
                           "severity": float(deg.severity)})
    observed = degrade(truth, path_y, deg, seed)
    x0, x1 = truth.extent[:2]
    mid = (path_y[0] + path_y[1]) / 2
    info = {
        "entrance": [max(scene["entrance"][0], x0), mid],
        "exit": [min(scene["exit"][0], x1), mid],
        "path": {"y_min": path_y[0], "y_max": path_y[1]},
        "beds_y_min": path_y[1],
        "depth_m": depth_m,
        "x_range_m": [float(x_range_m[0]), float(x_range_m[1])],
        "hall_width": hall_width,
        "slant_deg": wide,
        "furrow_x": furrow_x.tolist(),  # furrow centres at the path's edge (unchanged by the slant)
        "furrow_slant_deg": furrow_deg.tolist(),
        "pole_furrows": [f["index"] for f in scene["furrows"] if f["pole_line"]],
        "survey_reach_m": deg.survey_reach_m,
        "twin": scene,
    }
    return ImperfectMap(seed, float(deg.severity), float(resolution), truth, observed, info, deg)


def imperfect_maps(seeds: Sequence[int] = DEFAULT_SEEDS, severities: Sequence[float] = DEFAULT_SEVERITIES,
                   resolutions: Sequence[float] = DEFAULT_RESOLUTIONS, depth_m: float = 7.0,
                   x_range_m: tuple[float, float] = (0.0, 24.0), hall_width: float | None = None,
                   degradation: Degradation | None = None) -> Iterator[ImperfectMap]:
    """The benchmark set: every (seed, severity, resolution), ``degradation``'s rates (default
    ``Degradation()``) at each severity. 5 x 5 x 2 = 50 maps by default."""
    base = degradation or Degradation()
    for seed in seeds:
        for resolution in resolutions:
            for severity in severities:
                yield imperfect_map(seed, replace(base, severity=float(severity)), resolution, depth_m,
                                    x_range_m, hall_width)


def main() -> None:
    """Build the default set and print its size, timing and how much each map differs from its truth."""
    start = time.perf_counter()
    maps = list(imperfect_maps())
    elapsed = time.perf_counter() - start
    for m in maps:
        changed = float(np.mean(m.observed.classes != m.truth.classes))
        unknown = float(np.mean(m.observed.classes == UNKNOWN))
        size = f"{m.truth.shape[1]:4d}x{m.truth.shape[0]:<4d}"
        print(f"{m.name:28s} {size} slant {m.scene['slant_deg']:+5.2f} deg"
              f"  changed {changed:6.2%}  unknown {unknown:6.2%}")
    print(f"{len(maps)} maps in {elapsed:.1f} s")


if __name__ == "__main__":
    main()
