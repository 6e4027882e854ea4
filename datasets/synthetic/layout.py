"""The procedural layout of a soil-based greenhouse (paper section 2.1.1), seeded and exact.

The layout is the single source of truth for geometry, labels and the true raster: the
ground mesh is built from its rows of bed-edge positions, and ``class_at`` answers with the
same piecewise-linear edges, so a point on the mesh and the raster cell under it always agree.

World frame (docs/design.md, "Formats: world frame"): metres, z up, x along the paved path
(0 .. hall_width), y along the beds away from the path (0 .. hall_length), z = 0 on the paved
path.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from numba import njit, prange

from core.classes import GREENHOUSE
from datasets.synthetic.config import GreenhouseConfig

BACKGROUND = GREENHOUSE.id("background")
BED = GREENHOUSE.id("planting_bed")
FURROW = GREENHOUSE.id("furrow")
PATH = GREENHOUSE.id("paved_path")

#: Distances from the path edge at which scene.json reports measured widths.
WIDTH_STATIONS = (1.0, 3.0, 5.0)
_PATH_EDGE_RAMP = 0.03  # y run of the step from the path level down or up to the beds


@dataclass
class Layout:
    """Beds, furrows, poles and walls of one greenhouse.

    ``edges[j, 2 i]`` and ``edges[j, 2 i + 1]`` are the left and right edges (x) of bed ``i`` on
    mesh row ``j`` (at ``rows_y[j]``), measured at mid-height of the side slopes; ``bed_z[j, i]``
    is the bed surface height and ``furrow_z[j, f]`` the bottom of furrow ``f`` (furrow 0 lies
    between the entrance-side wall and bed 0).
    """

    cfg: GreenhouseConfig
    rows_y: np.ndarray
    edges: np.ndarray
    bed_z: np.ndarray
    furrow_z: np.ndarray
    poles: np.ndarray  # (P, 2) x, y
    zone_boundaries: np.ndarray  # x of the pole lines

    # ------------------------------------------------------------------ frame
    @property
    def path_y0(self) -> float:
        return self.cfg.wall_thickness + self.cfg.kerb_width

    @property
    def path_y1(self) -> float:
        return self.path_y0 + self.cfg.path_width

    @property
    def path_centre_y(self) -> float:
        """y of the path's centre line, where the robot drives and the floor is at z = 0."""
        return (self.path_y0 + self.path_y1) / 2

    def floor_z(self, y: np.ndarray | float) -> np.ndarray | float:
        """Height of the (tilted) floor plane at ``y``: ``tan(floor_slope_deg) * (y - path_centre_y)``.

        Bed, furrow and path heights of the layout are relative to this plane; it is 0 everywhere
        on a level floor (the default).
        """
        return np.tan(np.radians(self.cfg.floor_slope_deg)) * (np.asarray(y, np.float64) - self.path_centre_y)

    @property
    def inner_x(self) -> tuple[float, float]:
        return self.cfg.wall_thickness, self.cfg.hall_width - self.cfg.wall_thickness

    @property
    def beds_y(self) -> tuple[float, float]:
        return self.path_y1, self.cfg.hall_length - self.cfg.wall_thickness

    @property
    def bed_count(self) -> int:
        return self.edges.shape[1] // 2

    # ------------------------------------------------------------------ queries
    def depth_below_lower_bed(self) -> np.ndarray:
        """(rows, furrows) depth of each furrow bottom below its lower neighbouring bed (m)."""
        return lower_neighbour_z(self.bed_z) - self.furrow_z

    def edges_at(self, y: np.ndarray) -> np.ndarray:
        """Bed edges (N, 2 * beds) at the given y, linear between mesh rows like the mesh."""
        j, f = self.row_at(y)
        return self.edges[j] * (1 - f[..., None]) + self.edges[j + 1] * f[..., None]

    def __post_init__(self) -> None:
        # Window search: an edge deviates at most _dev from its mean, so only edges whose mean
        # lies within _dev of x can be on either side of x; at most _window of them.
        self._mean = self.edges.mean(axis=0)
        self._dev = float(np.abs(self.edges - self._mean).max()) + 1e-9
        reach = np.searchsorted(self._mean, self._mean + 2 * self._dev, side="right")
        reach = reach - np.arange(len(self._mean))
        self._window = int(reach.max()) if len(reach) else 0

    def row_at(self, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Mesh row index below y and the fraction towards the next row."""
        y = np.clip(np.asarray(y, np.float64), self.rows_y[0], self.rows_y[-1])
        j = np.clip(np.searchsorted(self.rows_y, y, side="right") - 1, 0, len(self.rows_y) - 2)
        return j, (y - self.rows_y[j]) / (self.rows_y[j + 1] - self.rows_y[j])

    @property
    def pole_furrows(self) -> list[int]:
        """Indices of the furrows that carry a pole line (furrow f lies between beds f and f + 1)."""
        # the furrow after the k beds whose mean right edge lies below the line
        right = self.edges.mean(axis=0)[1::2]
        return [int(np.searchsorted(right, b)) for b in self.zone_boundaries]

    @property
    def classifier(self) -> tuple:
        """Arguments of ``ground_class`` after the point: the layout as plain arrays for Numba."""
        y0, y1 = self.beds_y
        x0, x1 = self.inner_x
        frame = np.array([self.path_y0, self.path_y1, self.cfg.hall_width, y0, y1, x0, x1])
        return frame, self.rows_y, self.edges, self._mean, self._dev, self._window

    def bed_index_at(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Index of the bed that contains (x, y), or -1 in furrows (beds region only)."""
        x, y = _flat_points(x, y)
        out = np.empty(x.size, np.int64)
        _bed_index_kernel(x.ravel(), y.ravel(), *self.classifier[1:], out)
        return out.reshape(x.shape)

    def class_at(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Ground class (uint8) of points, walls and poles included as background."""
        x, y = _flat_points(x, y)
        out = np.empty(x.size, np.uint8)
        _class_kernel(x.ravel(), y.ravel(), *self.classifier, out)
        return out.reshape(x.shape)

    def ground_z_at(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Approximate bed-top height under plant positions (bed surface of the bed there)."""
        j, _ = self.row_at(y)
        bed = np.clip(self.bed_index_at(x, y), 0, self.bed_count - 1)
        return self.bed_z[j, bed]

    # ------------------------------------------------------------------ raster
    def raster(self, resolution: float) -> np.ndarray:
        """Top-down class ids (int8, row 0 = smallest y) of the hall at ``resolution``.

        A cell is the class at its centre, except that every cell a wall or pole overlaps or
        touches is background: the robot must not touch them, and their surface points (which
        lie on the cell borders for walls) fall in those cells.
        """
        c = self.cfg
        nx = int(round(c.hall_width / resolution))
        ny = int(round(c.hall_length / resolution))
        xs = (np.arange(nx) + 0.5) * resolution
        ys = (np.arange(ny) + 0.5) * resolution
        grid = self.class_at(xs[None, :], ys[:, None]).astype(np.int8)
        # walls: cells overlapping the wall bands (door gaps on the path stay path)
        wt = c.wall_thickness
        lo_x, hi_x = xs - resolution / 2, xs + resolution / 2
        lo_y, hi_y = ys - resolution / 2, ys + resolution / 2
        eps = 1e-6 * max(c.hall_width, c.hall_length)
        wall_x = (lo_x <= wt + eps) | (hi_x >= c.hall_width - wt - eps)
        wall_y = (lo_y <= wt + eps) | (hi_y >= c.hall_length - wt - eps)
        door = (lo_y >= self.path_y0) & (hi_y <= self.path_y1)
        grid[np.ix_(~door, wall_x)] = BACKGROUND
        grid[wall_y, :] = BACKGROUND
        # poles: background wherever they overlap a cell
        r = c.pole_radius
        for px, py in self.poles:
            ix0, ix1 = np.searchsorted(hi_x, px - r - eps), np.searchsorted(lo_x, px + r + eps, "right")
            iy0, iy1 = np.searchsorted(hi_y, py - r - eps), np.searchsorted(lo_y, py + r + eps, "right")
            cx = np.clip(px, lo_x[ix0:ix1], hi_x[ix0:ix1])
            cy = np.clip(py, lo_y[iy0:iy1], hi_y[iy0:iy1])
            near = (cx[None, :] - px) ** 2 + (cy[:, None] - py) ** 2 <= (r + eps) ** 2
            grid[iy0:iy1, ix0:ix1][near] = BACKGROUND
        return grid

    # ------------------------------------------------------------------ scene.json
    def scene_dict(self) -> dict:
        """The true dimensions (scene.json content, docs/design.md, "Formats: scene.json")."""
        c = self.cfg
        y0, y1 = self.beds_y
        stations = {f"{d:g}": self.edges_at(np.array([y0 + d]))[0] for d in WIDTH_STATIONS if y0 + d < y1}
        mean_e = self.edges.mean(axis=0)
        beds = []
        for i in range(self.bed_count):
            left, right = mean_e[2 * i], mean_e[2 * i + 1]
            beds.append({
                "index": i + 1, "x_min": _r(left), "x_max": _r(right),
                "width": _r(np.mean(self.edges[:, 2 * i + 1] - self.edges[:, 2 * i])),
                "width_at": {k: _r(e[2 * i + 1] - e[2 * i]) for k, e in stations.items()},
                "y_min": _r(y0), "y_max": _r(y1), "surface_height": _r(self.bed_z[:, i].mean()),
            })
        x0, x1 = self.inner_x
        left_edges = np.concatenate([np.full((len(self.rows_y), 1), x0), self.edges[:, 1::2]], axis=1)
        right_edges = np.concatenate([self.edges[:, 0::2], np.full((len(self.rows_y), 1), x1)], axis=1)
        pole_lines = set(self.pole_furrows)
        furrows = []
        for f in range(self.bed_count + 1):
            neighbours = [b for b in (f - 1, f) if 0 <= b < self.bed_count]
            bed_top = self.bed_z[:, neighbours].mean(axis=1)
            furrows.append({
                "index": f, "x_min": _r(left_edges[:, f].mean()), "x_max": _r(right_edges[:, f].mean()),
                "width": _r(np.mean(right_edges[:, f] - left_edges[:, f])),
                "width_at": {k: _r(np.append(e[0::2], x1)[f] - np.insert(e[1::2], 0, x0)[f])
                             for k, e in stations.items()},
                "depth": _r(np.mean(bed_top - self.furrow_z[:, f])),
                "y_min": _r(y0), "y_max": _r(y1), "pole_line": f in pole_lines,
            })
        path_mid = self.path_centre_y
        return _with_geometry_case(c, path_mid, {
            "seed": c.seed,
            "hall": {"width": c.hall_width, "length": c.hall_length, "wall_thickness": c.wall_thickness,
                     "wall_height": c.wall_height},
            "path": {"y_min": _r(self.path_y0), "y_max": _r(self.path_y1), "width": c.path_width,
                     "x_min": 0.0, "x_max": c.hall_width, "surface_height": 0.0},
            "beds": beds,
            "furrows": furrows,
            "poles": [{"x": _r(px), "y": _r(py), "radius": c.pole_radius} for px, py in self.poles],
            "pole_spacing": c.pole_spacing,
            "pole_spacing_y": c.pole_spacing_y,
            "zone_boundaries": [_r(v) for v in self.zone_boundaries],
            "bed_count": self.bed_count,
            "bed_order": "index 1 is nearest the entrance (smallest x)",
            "growth_stage": c.growth_stage,
            "condition": c.condition,
            "entrance": [0.0, _r(path_mid)],
            "exit": [c.hall_width, _r(path_mid)],
            "frame": "metres, z up; x along the paved path from the entrance, y along the beds",
        })


#: GreenhouseConfig fields of the geometry cases and their defaults (the twin's usual greenhouse)
GEOMETRY_CASE_DEFAULTS = {f.name: f.default for f in dataclasses.fields(GreenhouseConfig)
                          if f.name in ("furrow_depth", "furrow_fill", "floor_slope_deg", "plant_spread")}


def _with_geometry_case(cfg: GreenhouseConfig, path_mid: float, scene: dict) -> dict:
    """``scene`` plus a ``geometry`` entry when a geometry-case field is off its default.

    The entry names the furrow depth, fill, plant spread and the floor plane (slope and the y
    where it is at z = 0); heights elsewhere in scene.json are relative to that plane. Default
    greenhouses get no entry, so their scene.json stays as it was.
    """
    values = {k: getattr(cfg, k) for k in GEOMETRY_CASE_DEFAULTS}
    if values != GEOMETRY_CASE_DEFAULTS:
        plane = "the floor plane z = tan(floor_slope_deg) * (y - floor_reference_y)"
        scene["geometry"] = {**values, "floor_reference_y": _r(path_mid), "heights": f"above {plane}"}
    return scene


def _flat_points(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    x, y = np.broadcast_arrays(np.asarray(x, np.float64), np.asarray(y, np.float64))
    return np.ascontiguousarray(x), np.ascontiguousarray(y)


@njit(cache=True)
def bed_index(x, y, rows_y, edges, mean, dev, window):  # noqa: ANN001, ANN201
    """Bed containing (x, y) or -1: the bed edges left of x on the row-interpolated edges at y (odd = bed)."""
    last_row, last_edge = rows_y.shape[0] - 2, mean.shape[0] - 1
    yi = min(max(y, rows_y[0]), rows_y[-1])
    j = min(max(np.searchsorted(rows_y, yi, side="right") - 1, 0), last_row)
    f = (yi - rows_y[j]) / (rows_y[j + 1] - rows_y[j])
    # edges with mean below x - dev are surely left of x, those above x + dev surely right
    base = np.searchsorted(mean, x - dev)
    end = np.searchsorted(mean, x + dev)
    count = base
    for q in range(window):
        e = base + q
        if e < end and e <= last_edge and edges[j, e] * (1 - f) + edges[j + 1, e] * f < x:
            count += 1
    return count // 2 if count % 2 == 1 else -1


@njit(cache=True)
def ground_class(x, y, frame, rows_y, edges, mean, dev, window):  # noqa: ANN001, ANN201
    """Class of the ground at (x, y); ``frame`` and the rest are ``Layout.classifier``."""
    if frame[0] <= y < frame[1] and 0.0 <= x < frame[2]:
        return PATH
    if frame[3] <= y < frame[4] and frame[5] <= x < frame[6]:
        return BED if bed_index(x, y, rows_y, edges, mean, dev, window) >= 0 else FURROW
    return BACKGROUND


@njit(parallel=True, cache=True)
def _bed_index_kernel(x, y, rows_y, edges, mean, dev, window, out):  # noqa: ANN001, ANN202
    for i in prange(x.shape[0]):
        out[i] = bed_index(x[i], y[i], rows_y, edges, mean, dev, window)


@njit(parallel=True, cache=True)
def _class_kernel(x, y, frame, rows_y, edges, mean, dev, window, out):  # noqa: ANN001, ANN202
    for i in prange(x.shape[0]):
        out[i] = ground_class(x[i], y[i], frame, rows_y, edges, mean, dev, window)


def _r(v: float) -> float:
    return round(float(v), 4)


# ---------------------------------------------------------------------- building
def build_layout(cfg: GreenhouseConfig) -> Layout:
    """Draw a layout from ``cfg.seed``; growth stage and condition do not change it."""
    rng = np.random.default_rng([cfg.seed, 1])
    x0, x1 = cfg.wall_thickness, cfg.hall_width - cfg.wall_thickness
    boundaries = np.arange(cfg.pole_spacing, x1 - 1.0, cfg.pole_spacing)
    nominal = _nominal_edges(cfg, rng, x0, x1, boundaries)
    beds = len(nominal) // 2
    path_y1 = cfg.wall_thickness + cfg.kerb_width + cfg.path_width
    y_end = cfg.hall_length - cfg.wall_thickness
    inner = np.arange(path_y1 + _PATH_EDGE_RAMP, y_end, cfg.row_spacing_y)
    rows_y = np.concatenate([[path_y1], inner, [y_end]])
    rows_y = rows_y[np.concatenate([[True], np.diff(rows_y) > 1e-6])]
    t = rows_y - path_y1
    edges = nominal[None, :] + np.stack([_wavy(rng, t, cfg.edge_irregularity) for _ in nominal], axis=1)
    dents = np.stack([_dents(rng, t, cfg.subsidence_per_bed, t[-1]) for _ in nominal], axis=1)
    # a dent pulls the bed edge towards the bed's centre (soil slumps into the furrow's side)
    inward = np.tile([1.0, -1.0], beds)
    edges = edges + inward * 0.05 * dents
    edges[0] = edges[1]  # the path-edge row shares the first profile's edges
    base = rng.uniform(-cfg.bed_height_range / 2, cfg.bed_height_range / 2)
    bed_h = np.clip(base + rng.uniform(-cfg.bed_height_range / 2, cfg.bed_height_range / 2, beds),
                    -cfg.bed_height_range, cfg.bed_height_range)
    along = np.stack([_wavy(rng, t, 0.01) for _ in range(beds)], axis=1)
    dent_z = 0.5 * (dents[:, 0::2] + dents[:, 1::2])
    bed_z = np.clip(bed_h[None, :] + along - 0.03 * dent_z, -cfg.bed_height_range, cfg.bed_height_range)
    depth = furrow_depths(cfg, rng, beds + 1)
    furrow_z = lower_neighbour_z(bed_z) - depth[None, :]
    if cfg.furrow_fill > 0:  # a stream of its own: the draws above stay as they were
        fill_rng = np.random.default_rng([cfg.seed, 5])
        levels = np.stack([_fill_levels(fill_rng, t) for _ in range(beds + 1)], axis=1)
        furrow_z = furrow_z + cfg.furrow_fill * depth[None, :] * levels
    poles = _poles(cfg, boundaries, path_y1, y_end)
    return Layout(cfg, rows_y, edges, bed_z, furrow_z, poles, boundaries)


def lower_neighbour_z(bed_z: np.ndarray) -> np.ndarray:
    """(rows, beds + 1) surface of each furrow's lower neighbouring bed (the wall furrows: their one bed)."""
    padded = np.concatenate([bed_z[:, :1], bed_z, bed_z[:, -1:]], axis=1)
    return np.minimum(padded[:, :-1], padded[:, 1:])


def furrow_depths(cfg: GreenhouseConfig, rng: np.random.Generator, count: int) -> np.ndarray:
    """Depth of each furrow below its lower neighbouring bed: ``furrow_depth`` +/- 2 cm, never negative.

    The jitter shrinks with shallow furrows (at most the depth itself), so flat-planted beds
    (``furrow_depth`` 0) have furrows level with their lower bed, never bumps above it.
    """
    jitter = min(0.02, cfg.furrow_depth)
    return np.maximum(cfg.furrow_depth + rng.uniform(-jitter, jitter, count), 0.0)


def _fill_levels(rng: np.random.Generator, t: np.ndarray) -> np.ndarray:
    """Fill of one furrow along its length ``t`` (0..1): smooth, flat-topped patches of silt or water.

    About one patch per 5 m (at least one), each 1.5..4 m long with a level of 0.5..1 and
    0.3 m soft ends; where patches overlap the higher one counts.
    """
    out = np.zeros_like(t)
    for _ in range(1 + rng.poisson(t[-1] / 5.0)):
        centre, half, level = rng.uniform(0, t[-1]), rng.uniform(0.75, 2.0), rng.uniform(0.5, 1.0)
        window = 0.5 * (np.tanh((t - centre + half) / 0.3) - np.tanh((t - centre - half) / 0.3))
        out = np.maximum(out, level * window)
    return out


def _nominal_edges(cfg: GreenhouseConfig, rng: np.random.Generator, x0: float, x1: float,
                   boundaries: np.ndarray) -> np.ndarray:
    """Mean bed edges: each zone between pole lines (or walls) is filled with whole beds.

    A pole line runs down the middle of a ``pole_furrow_width`` furrow; the furrows inside a
    zone and those at the walls are ``furrow_width +/- furrow_width_tolerance``. A greenhouse is
    laid out for one machine gauge: the bed width is the one that fills a whole zone between two
    pole lines with beds near ``bed_width``, and every zone (the shorter ones at the walls too)
    holds as many beds of about that width as fit, so bed widths agree from zone to zone.
    """
    tol = cfg.furrow_width_tolerance

    def furrow() -> float:
        return rng.uniform(cfg.furrow_width - tol, cfg.furrow_width + tol)

    # the pole-line furrows are wider than the others: a track passes beside the poles
    half = cfg.pole_furrow_width / 2
    zone_lo = [x0 + furrow()] + [b + half for b in boundaries]
    zone_hi = [b - half for b in boundaries] + [x1 - furrow()]
    pitch = _zone_bed_width(cfg.pole_spacing - cfg.pole_furrow_width, cfg) + cfg.furrow_width
    edges = []
    for lo, hi in zip(zone_lo, zone_hi):
        span = hi - lo
        n = max(1, int(round((span + cfg.furrow_width) / pitch)))
        inner = np.array([furrow() for _ in range(n - 1)])
        widths = np.full(n, (span - inner.sum()) / n) + rng.normal(0, cfg.bed_width_jitter, n)
        widths *= (span - inner.sum()) / widths.sum()
        x = lo
        for k in range(n):
            edges += [x, x + widths[k]]
            x += widths[k] + (inner[k] if k < n - 1 else 0.0)
    return np.asarray(edges)


def _zone_bed_width(span: float, cfg: GreenhouseConfig) -> float:
    """Width of the beds nearest ``bed_width`` that fill ``span`` with nominal furrows between them."""
    n = max(1, int(round((span + cfg.furrow_width) / (cfg.bed_width + cfg.furrow_width))))
    return (span - (n - 1) * cfg.furrow_width) / n


def _wavy(rng: np.random.Generator, t: np.ndarray, amplitude: float) -> np.ndarray:
    """Smooth random offsets along a bed: three sines of 1.5..6 m wavelength, peak ~amplitude."""
    out = np.zeros_like(t)
    for _ in range(3):
        wavelength = rng.uniform(1.5, 6.0)
        out += rng.uniform(0.3, 1.0) * np.sin(2 * np.pi * t / wavelength + rng.uniform(0, 2 * np.pi))
    return amplitude * out / 2.3


def _dents(rng: np.random.Generator, t: np.ndarray, rate: float, length: float) -> np.ndarray:
    """Watering-subsidence dents along a bed edge: Gaussian bumps of height 0.5..1 (unitless)."""
    out = np.zeros_like(t)
    for _ in range(rng.poisson(rate)):
        centre, width = rng.uniform(0, length), rng.uniform(0.3, 0.8)
        out += rng.uniform(0.5, 1.0) * np.exp(-0.5 * ((t - centre) / width) ** 2)
    return np.minimum(out, 1.0)


def _poles(cfg: GreenhouseConfig, boundaries: np.ndarray, y0: float, y1: float) -> np.ndarray:
    """Poles on every pole line, the first pole_spacing_y / 2 beyond the path edge."""
    ys = np.arange(y0 + cfg.pole_spacing_y / 2, y1 - 0.3, cfg.pole_spacing_y)
    if len(boundaries) == 0 or len(ys) == 0:
        return np.zeros((0, 2))
    gx, gy = np.meshgrid(boundaries, ys, indexing="ij")
    return np.stack([gx.ravel(), gy.ravel()], axis=1)
