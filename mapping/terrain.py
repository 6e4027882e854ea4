"""The ground's shape as evidence for the map's classes (``raster.geometry``).

The network decides a cell's class from colour alone and errs where colour is weakest: at the
thin furrows, where soil on a bed's side slope looks like the bed. The fused cloud knows better
there: every furrow is a channel about 0.15 m deep between two beds, and every support pole is a
steel tube standing out of the ground. This module turns both into per-cell evidence and
combines it with the network's per-cell posterior:

- ``TerrainGrid``: running per-cell sums over the same chunks as the score grid (points in the
  height band, their summed height, points standing above ``stand_height``, points on the floor
  plane), and with each chunk's camera centre the lowest height a ray passed at over each cell
  (the free space the camera looked through). Exact and streaming: seven numbers per cell, no
  points kept.
- ``depression``: how far a cell lies below the banks on both sides of it across the beds (a
  morphological closing of the height raster along x, minus the height). A bed cell has about
  0, a furrow cell the furrow's depth, whatever the beds' own heights or the floor's slope.
- ``furrow_log_likelihood_ratio``: ``log p(depression | furrow) - log p(depression | bed)``, from
  histograms of the depression weighted by the network's own posteriors on this map (no ground
  truth, no constants tuned on a greenhouse). A map whose furrows are not deeper than its beds
  (flat-planted beds) yields flat histograms and no evidence.
- ``fuse_terrain``: adds the ratio to the network's log-posterior of furrow (Bayes; path and
  background are flat ground to the depression, as a bed is), weighted by the depression's
  share in the mix below (about 1 for a network that errs at every furrow edge, near 0 for
  true labels, whose split cells the depression only re-counts); re-splits each cell's soil
  share between bed and furrow (the shares give the measured widths their sub-cell edges): 0 or
  1 inside beds and furrows, and at their edges an inverse-variance mix of the depression's
  linear reading of the furrow fraction and the network's, the latter less its bias at the edges
  against the former (``mix_furrow_shares``); gives background
  cells whose centre lies on the floor plane (``bare_floor``: an obstacle's foot, painted
  background by the network's coarse output and the face's depth noise) their best other class;
  marks cells with
  standing points (poles) as background and gives background blobs no thicker than a pole
  with nothing standing their best other class;
- ``glimpsed``: a cell that got only a sliver of the points its neighbours across the beds got
  was grazed, not seen (a furrow's rim at the path's edge, a leaf's tip over a shadowed furrow,
  a flying pixel); its few points say nothing of its surface, so it counts as unobserved.
- ``hidden_furrow``: an unobserved cell that a ray passed over at least half the furrow depth
  below the beds beside it has its ground that low, which in a row of beds only a furrow has:
  the floor of a furrow hidden behind its banks (the shadow of the path's edge at its mouth,
  the side away from the camera). Its first rows at the path's edge see no ray that low and
  stay unknown.

Figures: ``benchmarks/RESULTS.md`` (section "Furrows and poles from geometry").
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import cv2
import numpy as np
from numba import njit
from scipy import ndimage, optimize

from core.classes import UNKNOWN, ClassTable
from mapping.raster import grid_cell

log = logging.getLogger(__name__)

#: Depression histogram bins (m): the evidence is a step function of the depression.
DEPRESSION_BINS = np.arange(-0.05, 0.40 + 1e-9, 0.02)
#: Height given to unseen cells in the closing: below any ground, so they never raise a bank.
_UNSEEN = -1e3
#: Share of each class's histogram mass spread evenly over the bins (a Dirichlet prior in
#: proportion to the class's total, so equal shapes give a ratio of exactly 0).
_PRIOR_MASS = 0.01
#: Floor of a one-hot vote share before its log is taken (ground-truth labels as the source).
VOTE_FLOOR = 1e-3
#: Points this close to the ground plane (m) are the floor itself: the plane fit's own spread on
#: a paved path (its points lie within 0.05 m at 5 m range) and less than a bed's or a kerb's
#: height. A cell most of whose points are floor has nothing standing on most of it.
FLOOR_BAND_M = 0.05


@njit(cache=True, nogil=True)
def _accumulate_terrain(points, x0, y0, res, nx, ny, h0, stand_lo, stand_hi, floor_band, acc):
    """Per point in the grid: band points add 1 and their height to ``acc[cell, 0:2]``, points
    between ``stand_lo`` and ``stand_hi`` add 1 to ``acc[cell, 2]``, points within
    ``floor_band`` of the ground plane add 1 to ``acc[cell, 3]`` and their offset from the
    cell's centre (in cells) to ``acc[cell, 4:6]``."""
    for i in range(points.shape[0]):
        z = points[i, 2]
        in_band = -h0 < z < h0
        standing = stand_lo < z < stand_hi
        if not (in_band or standing):
            continue
        cell = grid_cell(points[i, 0], points[i, 1], x0, y0, res, nx, ny)
        if cell < 0:
            continue
        if in_band:
            acc[cell, 0] += 1.0
            acc[cell, 1] += z
            if abs(z) < floor_band:
                acc[cell, 3] += 1.0
                u = np.float64(points[i, 0]) / res
                v = np.float64(points[i, 1]) / res
                acc[cell, 4] += u - np.floor(u) - 0.5
                acc[cell, 5] += v - np.floor(v) - 0.5
        if standing:
            acc[cell, 2] += 1.0


@njit(cache=True, nogil=True)
def _accumulate_ray_floor(points, camera, x0, y0, res, nx, ny, z_top, stop, floor):
    """Per ray from ``camera`` to each point: the lowest height it passes at over every cell it
    crosses below ``z_top``, up to ``stop`` metres before the point (the point's own depth
    noise), sampled every half cell; ``floor[cell]`` keeps the minimum over all rays."""
    cx, cy, cz = camera[0], camera[1], camera[2]
    for i in range(points.shape[0]):
        px, py, pz = np.float64(points[i, 0]), np.float64(points[i, 1]), np.float64(points[i, 2])
        if pz >= z_top or cz <= pz:
            continue
        dx, dy, dz = px - cx, py - cy, pz - cz
        length = np.sqrt(dx * dx + dy * dy + dz * dz)
        horizontal = np.sqrt(dx * dx + dy * dy)
        if length <= stop or horizontal <= 0.0:
            continue
        t0 = max(0.0, (z_top - cz) / dz)  # where the ray comes down through z_top
        t1 = 1.0 - stop / length
        if t1 <= t0:  # the ray comes down through z_top only within ``stop`` of the point
            continue
        steps = int((t1 - t0) * horizontal / (0.5 * res)) + 1
        for k in range(steps + 1):
            t = t0 + (t1 - t0) * k / steps
            cell = grid_cell(cx + t * dx, cy + t * dy, x0, y0, res, nx, ny)
            if cell < 0:
                continue
            z = cz + t * dz
            if z < floor[cell]:
                floor[cell] = z


class TerrainGrid:
    """Running per-cell ground statistics of a map-frame cloud (ground at z = 0).

    With the camera centre of each chunk, also the lowest height any ray passed at over each
    cell (``ray_floor``): free space the camera looked through, which bounds the ground from
    above even where no point fell (a furrow's floor hidden behind its banks at the mouth).
    """

    def __init__(
        self,
        spec,
        h0: float = 0.5,
        stand_height: float = 0.35,
        stand_top: float = 2.5,
        ray_top: float = 0.25,
        ray_stop: float = 0.05,
    ) -> None:
        self.spec, self.h0 = spec, h0
        self.stand_height, self.stand_top = stand_height, stand_top
        self.ray_top, self.ray_stop = ray_top, ray_stop
        # band points, their height sum, standing points, floor points, the floor points' x and
        # y offsets from the cell's centre (cells)
        self.acc = np.zeros((spec.size, 6), np.float64)
        self.floor = np.full(spec.size, np.inf)  # lowest ray height over each cell

    def add(self, points: np.ndarray, camera: np.ndarray | None = None) -> None:
        """Accumulate one chunk of map-frame points, and the rays to them from ``camera`` (its
        map-frame centre) when given."""
        s = self.spec
        if camera is not None:
            _accumulate_ray_floor(
                np.ascontiguousarray(points, np.float32),
                np.asarray(camera, np.float64),
                *s.first_cell,
                s.resolution,
                s.shape[1],
                s.shape[0],
                self.ray_top,
                self.ray_stop,
                self.floor,
            )
        _accumulate_terrain(
            np.ascontiguousarray(points, np.float32),
            *s.first_cell,
            s.resolution,
            s.shape[1],
            s.shape[0],
            self.h0,
            self.stand_height,
            self.stand_top,
            FLOOR_BAND_M,
            self.acc,
        )

    def height(self) -> np.ndarray:
        """``(ny, nx)`` mean height of the band points per cell, NaN where none fell."""
        n, total = self.acc[:, 0], self.acc[:, 1]
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(n > 0, total / n, np.nan).reshape(self.spec.shape)

    def standing(self) -> np.ndarray:
        """``(ny, nx)`` number of points standing above ``stand_height`` per cell."""
        return self.acc[:, 2].reshape(self.spec.shape)

    def floor_share(self) -> np.ndarray:
        """``(ny, nx)`` share of each cell's band points within ``FLOOR_BAND_M`` of the ground
        plane, NaN where none fell."""
        n, floor = self.acc[:, 0], self.acc[:, 3]
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(n > 0, floor / n, np.nan).reshape(self.spec.shape)

    def floor_centroid(self) -> np.ndarray:
        """``(ny, nx)`` distance (in cells) of each cell's floor points' centroid from its centre,
        NaN where no floor point fell."""
        n, du, dv = self.acc[:, 3], self.acc[:, 4], self.acc[:, 5]
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(n > 0, np.hypot(du, dv) / n, np.nan).reshape(self.spec.shape)

    def ray_floor(self) -> np.ndarray:
        """``(ny, nx)`` lowest height a ray passed at over each cell below ``ray_top``; inf where none."""
        return self.floor.reshape(self.spec.shape)


def banks(height: np.ndarray, window_cells: int) -> np.ndarray:
    """``(ny, nx)`` height of each cell's lower bank across the beds (x): the closing (dilation
    then erosion) of the height raster along x with a ``window_cells`` line, which fills every
    dip narrower than the window up to its lower bank; NaN where no bank lies within the window.
    Unobserved cells take part as the lowest ground, so they never raise a bank."""
    observed = np.isfinite(height)
    half = window_cells // 2 + 1  # the grid's outside is unseen too: padded as the lowest ground
    filled = np.pad(np.where(observed, height, _UNSEEN), ((0, 0), (half, half)), constant_values=_UNSEEN)
    kernel = np.ones((1, window_cells | 1), np.uint8)
    closed = cv2.morphologyEx(filled.astype(np.float32), cv2.MORPH_CLOSE, kernel)[:, half:-half]
    return np.where(closed > _UNSEEN / 2, closed, np.nan)


def depression(height: np.ndarray, window_cells: int) -> np.ndarray:
    """``(ny, nx)`` depth of each cell below its banks across the beds (x), 0 where unobserved.

    The closing (dilation then erosion) along x with a ``window_cells`` line fills every dip
    narrower than the window up to its lower bank; minus the height that is the dip's depth at
    the cell. The window must exceed the widest furrow (it then never spans a whole bed's width
    of dip). Unobserved cells take part as the lowest ground, so they never raise a bank: a cell
    seen on one side only gets no depth from the unseen side.
    """
    observed = np.isfinite(height)
    return np.where(observed, banks(height, window_cells) - height, 0.0).astype(np.float32)


def furrow_log_likelihood_ratio(
    dep: np.ndarray, observed: np.ndarray, p_bed: np.ndarray, p_furrow: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Per cell ``log p(dep | furrow) - log p(dep | bed)`` and the ratio per bin of
    ``DEPRESSION_BINS``.

    The two likelihoods are histograms of the observed cells' depression, each cell counted with
    the network's posterior of the class (soft labels), plus a small even prior (1 % of the class's mass), so
    the ratio is calibrated on the map itself: its shape follows this greenhouse's furrow depth
    and its noise, and a bin both classes fill alike carries no evidence.
    """
    nbins = len(DEPRESSION_BINS) - 1
    index = np.clip(np.digitize(dep, DEPRESSION_BINS) - 1, 0, nbins - 1)
    counts = {}
    for name, p in (("bed", p_bed), ("furrow", p_furrow)):
        hist = np.bincount(index[observed], weights=p[observed], minlength=nbins)
        counts[name] = hist + _PRIOR_MASS * max(hist.sum(), 1.0) / nbins
    per_bin = np.log(counts["furrow"] / counts["furrow"].sum()) - np.log(counts["bed"] / counts["bed"].sum())
    return np.where(observed, per_bin[index], 0.0), per_bin


@dataclass
class SoilRegions:
    """The soil cells of the reference classes, and those whose fraction is known: bed and
    furrow cells whose neighbours across x (the beds) have the same class read 0 and 1."""

    bed: np.ndarray
    furrow: np.ndarray
    bed_inside: np.ndarray
    furrow_inside: np.ndarray

    @property
    def edge(self) -> np.ndarray:
        """Soil cells at a bed-furrow boundary: the only ones whose fraction is in question."""
        return (self.bed | self.furrow) & ~self.bed_inside & ~self.furrow_inside


def soil_regions(reference: np.ndarray, observed: np.ndarray, bed: int, furrow: int) -> SoilRegions:
    """The ``SoilRegions`` of the observed cells of ``reference``."""
    across = np.ones((1, 3), bool)
    is_bed, is_furrow = observed & (reference == bed), observed & (reference == furrow)
    return SoilRegions(
        is_bed, is_furrow, ndimage.binary_erosion(is_bed, across), ndimage.binary_erosion(is_furrow, across)
    )


def furrow_depths(dep: np.ndarray, regions: SoilRegions, default: float) -> np.ndarray:
    """``(ny, nx)`` the depth of the furrow each cell belongs to or borders: the median depression
    of that furrow's interior cells (8-connected furrow cells), spread two cells across x to its
    edges; ``default`` away from furrows and for furrows of 3 interior cells or fewer."""
    labels, n = ndimage.label(regions.furrow, np.ones((3, 3)))
    if n == 0:
        return np.full(dep.shape, default)
    index = np.arange(1, n + 1)
    inside = np.where(regions.furrow_inside, labels, 0)
    count = ndimage.sum_labels(np.ones(dep.shape), inside, index)
    median = np.asarray(ndimage.median(dep, inside, index), float)  # undefined where count is 0
    per_label = np.concatenate([[default], np.where(count > 3, median, default)])
    return per_label[ndimage.grey_dilation(labels, footprint=np.ones((1, 5)))]


@dataclass
class DepressionReading:
    """Two readings of each cell's furrow fraction from its depression, both clipped to 0..1.

    ``linear``: between the beds' mean level (the bed interiors' mean depression, which the
    closing lifts a little above 0) and the cell's own furrow's depth (``furrow_depths``). A
    cell's mean depression is linear in its furrow fraction, because a bed's side slope is
    symmetric about the class boundary at its middle, so this reading is unbiased at the edges,
    where it sets the widths. Each furrow has its own depth (on the twin +/- 2 cm of 0.15 m).
    ``separating``: 0 up to the beds' roughness, 1 from the furrows' depth less that roughness:
    how well the depression tells beds from furrows, with the beds' own unevenness (plants,
    clods) read as bed."""

    linear: np.ndarray
    separating: np.ndarray


def depression_fraction(dep: np.ndarray, regions: SoilRegions) -> tuple[DepressionReading | None, dict]:
    """The ``DepressionReading`` of ``dep`` on ``regions``, and the furrow depth (median of the
    furrow cells' depression) and bed roughness (90th percentile of the bed cells'). None when
    the furrows are no deeper than twice that roughness: flat-planted beds give no evidence."""
    rough = float(np.percentile(dep[regions.bed], 90)) if regions.bed.any() else 0.0
    depth = float(np.median(dep[regions.furrow])) if regions.furrow.any() else 0.0
    info = {"roughness_m": rough, "furrow_depth_m": depth}
    if depth - 2 * rough <= 0 or not regions.bed_inside.any() or not regions.furrow_inside.any():
        return None, info
    level = float(dep[regions.bed_inside].mean())
    inner = float(np.median(dep[regions.furrow_inside]))
    span = np.maximum(furrow_depths(dep, regions, inner) - level, rough)
    reading = DepressionReading(
        linear=np.clip((dep - level) / span, 0.0, 1.0),
        separating=np.clip((dep - rough) / (depth - 2 * rough), 0.0, 1.0),
    )
    return reading, {**info, "bed_level_m": level}


def _interior_error(fraction: np.ndarray, regions: SoilRegions) -> float:
    """Mean squared error of a furrow fraction where the answer is known to be 0 or 1."""
    errors = np.concatenate([fraction[regions.bed_inside] ** 2, (1.0 - fraction[regions.furrow_inside]) ** 2])
    return float(errors.mean()) if len(errors) else float("nan")


def edge_bias(net_fraction: np.ndarray, geo_fraction: np.ndarray) -> float:
    """The shift ``b`` for which the network's fractions, less ``b`` and clipped to 0..1, have the
    depression's mean: the root in -1..1 of a clipped mean that falls as ``b`` grows (1 at -1, 0
    at 1). A plain difference of means would fall short, since the clipping at 0 and 1 undoes
    part of the shift."""
    if len(net_fraction) == 0:
        return 0.0
    target = float(geo_fraction.mean())
    return float(optimize.brentq(lambda b: np.clip(net_fraction - b, 0.0, 1.0).mean() - target, -1.0, 1.0,
                                 xtol=1e-9))


def mix_furrow_shares(
    net_fraction: np.ndarray, reading: DepressionReading, regions: SoilRegions
) -> tuple[np.ndarray, float, float]:
    """Each cell's furrow fraction from the network's and the depression's, the network's weight
    and its edge bias.

    Interior cells read 0 or 1. An edge cell takes the inverse-variance mix of the network's
    fraction, less its excess over the depression's linear reading at the edges (``edge_bias``:
    a network that paints the furrows too wide reads high at every edge), and that reading.
    Each estimate's variance is its error in the interiors (the depression's: its separating
    reading): ground-truth labels thus keep almost all the weight, a weak network gives much of
    it to the depression."""
    edge = regions.edge
    bias = edge_bias(net_fraction[edge], reading.linear[edge])
    var_net = _interior_error(net_fraction, regions)
    var_geo = _interior_error(reading.separating, regions)
    w = (1 / max(var_net, 1e-6)) / (1 / max(var_net, 1e-6) + 1 / max(var_geo, 1e-6))
    at_edge = w * np.clip(net_fraction - bias, 0.0, 1.0) + (1 - w) * reading.linear
    fraction = np.where(regions.furrow_inside, 1.0, np.where(regions.bed_inside, 0.0, at_edge))
    return fraction, float(w), bias


def pole_cells(standing: np.ndarray, min_points: int) -> np.ndarray:
    """Cells with at least ``min_points`` points standing above the ground's band."""
    return standing >= min_points


def unsupported_blobs(
    classes: np.ndarray, background: int, standing: np.ndarray, max_thickness_cells: float
) -> np.ndarray:
    """Background blobs (8-connected) no thicker than ``max_thickness_cells`` anywhere and
    without a single standing point: colour called them obstacles, but nothing stands there.

    Thickness, not area: a thin strip is no more an obstacle for being long (a seam of grazed
    cells between two drives' views, mislabelled), while a wall or a pole stands. A blob's
    thickness is read as ``2 d - 1``, ``d`` its largest distance (in cells) from a cell outside
    it: exact for strips an odd number of cells thick, one less for even ones. The map's border
    counts as inside, so a region along the border is judged by its depth into the map.
    """
    blob = classes == background
    labels, n = ndimage.label(blob, structure=np.ones((3, 3)))
    if n == 0:
        return np.zeros(classes.shape, bool)
    index = np.arange(1, n + 1)
    depth = np.asarray(ndimage.maximum(ndimage.distance_transform_edt(blob), labels, index))
    stand = ndimage.sum_labels(standing, labels, index)
    bad = np.zeros(n + 1, bool)
    bad[1:] = (2 * depth - 1 <= max_thickness_cells + 1e-9) & (stand == 0)
    return bad[labels]


def network_log_posterior(mean_scores: np.ndarray, logits: bool) -> np.ndarray:
    """``(K, ny, nx)`` per-cell log-posterior from the mean point scores: the log-softmax of the
    mean logits, or the log of the vote shares when the scores are one-hot labels."""
    if logits:
        finite = np.isfinite(mean_scores).all(axis=0)
        safe = np.where(finite, mean_scores, 0.0)
        shifted = safe - safe.max(axis=0, keepdims=True)
        return np.where(finite, shifted - np.log(np.exp(shifted).sum(axis=0, keepdims=True)), np.nan)
    return np.log(np.maximum(mean_scores, VOTE_FLOOR))


def resplit_soil(
    shares: np.ndarray, dep: np.ndarray, reference: np.ndarray, observed: np.ndarray, bed: int, furrow: int
) -> tuple[np.ndarray, float, dict]:
    """``shares`` with each observed cell's soil share (bed + furrow) re-split by the mix of the
    network's furrow fraction and the depression's (``mix_furrow_shares``); the network's weight
    in that mix (1 where the depression gives no evidence: shares unchanged); and the furrow
    depth, bed roughness and the network's edge bias. ``reference``: the classes the two
    fractions are judged against."""
    regions = soil_regions(reference, observed, bed, furrow)
    reading, info = depression_fraction(dep, regions)
    if reading is None:
        return shares, 1.0, info
    shares = shares.copy()
    soil = shares[bed] + shares[furrow]
    with np.errstate(invalid="ignore", divide="ignore"):
        net_fraction = np.where(soil > 0, shares[furrow] / soil, 0.0)
    fraction, net_weight, bias = mix_furrow_shares(net_fraction, reading, regions)
    shares[furrow] = np.where(observed, soil * fraction, shares[furrow])
    shares[bed] = np.where(observed, soil * (1 - fraction), shares[bed])
    return shares, net_weight, {**info, "network_edge_bias": bias}


def glimpsed(counts: np.ndarray, window_cells: int, share: float) -> np.ndarray:
    """``(ny, nx)`` cells holding points, but fewer than ``share`` of the points of the best-seen
    cell within half ``window_cells`` on either side across the beds (x). Neighbours across the
    beds lie at about the same range from a camera driving the path, so a cell with far fewer
    points than they have was only grazed by the rays: the rim of a furrow whose floor the
    path's edge hides, or the tip of a leaf over it. The network's label of those few points is
    not the cell's."""
    best = ndimage.maximum_filter(counts, size=(1, window_cells | 1), mode="constant", cval=0.0)
    return (counts > 0) & (counts < share * best)


def hidden_furrow(
    height: np.ndarray,
    ray_floor: np.ndarray,
    classes: np.ndarray,
    bed: int,
    window_cells: int,
    furrow_depth: float,
    roughness: float,
) -> np.ndarray:
    """Unobserved cells the camera looked through at least half ``furrow_depth`` (and at least
    the beds' ``roughness``) below the surface of the beds beside them (across x, within
    ``window_cells``): there the ground lies that deep or deeper, and in a row of beds only a
    furrow does. This is a furrow's floor hidden behind its banks. None when the furrows are no
    deeper than twice the beds' roughness (flat-planted beds: no evidence, as in
    ``depression_fraction``)."""
    if furrow_depth - 2 * roughness <= 0:
        return np.zeros(classes.shape, bool)
    bed_surface = banks(np.where(classes == bed, height, np.nan), window_cells)
    with np.errstate(invalid="ignore"):
        clear = bed_surface - ray_floor
    return (classes == UNKNOWN) & np.isfinite(clear) & (clear >= max(0.5 * furrow_depth, roughness))


def bare_floor(
    classes: np.ndarray, background: int, floor_share: np.ndarray, floor_centroid: np.ndarray
) -> np.ndarray:
    """Background cells whose centre lies on the floor: most of their points lie on the floor
    plane, and those points' centroid lies within a quarter cell of the cell's centre. These are
    the floor at an obstacle's foot (a kerb, a wall), which the network's coarse output and the
    face's depth noise paint background. A cell the face cuts is judged, as the true raster is,
    at its centre: floor covering a share ``f`` of it from one side puts the floor points'
    centroid ``(1 - f) / 2`` from the centre, within a quarter cell only when ``f > 1/2``. Counted
    points alone cannot tell, since the face and the obstacle's top add their own."""
    with np.errstate(invalid="ignore"):
        return (classes == background) & (floor_share > 0.5) & (floor_centroid < 0.25)


def _best_other(classes: np.ndarray, scores: np.ndarray, observed: np.ndarray, cells: np.ndarray,
                background: int) -> np.ndarray:
    """``classes`` with ``cells`` given their best class of ``scores`` ``(K, ny, nx)`` other than
    background."""
    if not cells.any():
        return classes
    other = np.where(observed, scores, -np.inf)
    other[background] = -np.inf
    classes = classes.copy()
    classes[cells] = other.argmax(axis=0)[cells]
    return classes


def mark_poles(
    classes: np.ndarray,
    scores: np.ndarray,
    standing: np.ndarray,
    observed: np.ndarray,
    background: int,
    pole_points: int,
    max_thickness_cells: float,
) -> tuple[np.ndarray, dict]:
    """Cells with standing points become background; bare background blobs no thicker than
    ``max_thickness_cells`` take their best other class of ``scores`` ``(K, ny, nx)``."""
    classes = classes.copy()
    poles = pole_cells(standing, pole_points) & observed
    classes[poles] = background
    stray = unsupported_blobs(classes, background, standing, max_thickness_cells) & observed
    classes = _best_other(classes, scores, observed, stray, background)
    return classes, {"pole_cells": int(poles.sum()), "stray_background_cells": int(stray.sum())}


@dataclass
class TerrainResult:
    classes: np.ndarray  # (ny, nx) int8
    shares: np.ndarray  # (K, ny, nx)
    info: dict


def fuse_terrain(
    log_posterior: np.ndarray,
    shares: np.ndarray,
    terrain: TerrainGrid,
    table: ClassTable,
    window_m: float,
    pole_points: int,
    pole_diameter_m: float = 0.25,
    glimpse_share: float = 0.0,
) -> TerrainResult:
    """The map's classes and class shares with the ground's shape taken into account.

    ``log_posterior`` ``(K, ny, nx)``: the network's per-cell log-posterior (NaN unobserved);
    ``shares`` ``(K, ny, nx)``: each cell's fraction of points per class; ``glimpse_share``:
    cells with fewer points than this share of the best-seen cell beside them count as
    unobserved (``glimpsed``; 0: none).
    """
    bed, furrow, background = (table.id(n) for n in ("planting_bed", "furrow", "background"))
    height = terrain.height()
    window = int(round(window_m / terrain.spec.resolution))
    grazed = glimpsed(terrain.acc[:, 0].reshape(terrain.spec.shape), window, glimpse_share)
    observed = np.isfinite(log_posterior).all(axis=0) & np.isfinite(height) & ~grazed
    dep = depression(height, window)  # observed cells
    post = np.exp(np.where(observed, log_posterior, -np.inf))
    llr, per_bin = furrow_log_likelihood_ratio(dep, observed, post[bed], post[furrow])
    fused = np.where(observed, log_posterior, 0.0)
    before = np.where(observed, fused.argmax(axis=0), UNKNOWN)
    # The classes with the evidence at full weight are the reference for judging the two
    # estimates of each cell's furrow fraction (the network's own classes would vouch for it).
    # Path and background are flat ground to the depression, as a bed is.
    reference = (fused + np.eye(len(fused))[furrow][:, None, None] * llr).argmax(axis=0)
    shares, net_weight, depth_info = resplit_soil(shares, dep, reference, observed, bed, furrow)
    # The evidence then counts as much as the depression does in that mix: a network already
    # right at the furrows' edges (true labels) keeps its classes, since in a cell split between
    # two classes the depression only re-counts the split the network saw.
    fused[furrow] += (1.0 - net_weight) * llr
    classes = np.where(observed, fused.argmax(axis=0), UNKNOWN).astype(np.int8)
    depth, rough = depth_info["furrow_depth_m"], depth_info["roughness_m"]
    hidden = hidden_furrow(height, terrain.ray_floor(), classes, bed, window, depth, rough)
    classes[hidden] = furrow
    shares[:, hidden] = 0.0
    shares[furrow][hidden] = 1.0
    floor = bare_floor(classes, background, terrain.floor_share(), terrain.floor_centroid()) & observed
    classes = _best_other(classes, fused, observed, floor, background)
    classes, pole_info = mark_poles(
        classes, fused, terrain.standing(), observed, background, pole_points,
        pole_diameter_m / terrain.spec.resolution,
    )
    info = {
        "furrow_llr_per_bin": np.round(per_bin, 3).tolist(),
        "depression_bins_m": np.round(DEPRESSION_BINS, 3).tolist(),
        **{k: round(v, 4) for k, v in depth_info.items()},
        "network_share_weight": round(net_weight, 4),
        "evidence_weight": round(1.0 - net_weight, 4),
        "cells_changed_to_furrow": int(((classes == furrow) & (before != furrow)).sum()),
        "cells_changed_from_furrow": int(((classes != furrow) & (before == furrow)).sum()),
        "glimpsed_cells": int(grazed.sum()),
        "hidden_furrow_cells": int(hidden.sum()),
        "bare_floor_cells": int(floor.sum()),
        **pole_info,
    }
    return TerrainResult(classes, shares, info)
