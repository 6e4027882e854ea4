"""Greenhouse layout read off a semantic map: the paved path, the beds and the furrows.

The layout is the digital twin's: the paved path runs along x, the beds and furrows run away
from it along y. The path band and the beds' side come from ``core.layout.path_band`` (the
longest run of rows that are mostly paved path; the beds on the side with more bed cells), the
rule the alignment and the measurements use too. The rows of a real greenhouse
are not parallel to the map's grid, so the bed area is first sheared by the slope that makes
its columns purest (``row_slope``, a few degrees at most); in that frame its columns are
labelled bed or furrow by majority, runs of bed columns are the beds, numbered 1, 2, ... from
the x = 0 end of the path (the entrance side), as the twin numbers them. A strip's columns are
those of the sheared frame: on map row ``iy`` they are shifted by ``DetectedLayout.row_shift(iy)``.

On a reconstructed map two things would shift that numbering: slivers of bed cells (a strip
under half the median bed width, e.g. against a wall) are not beds, and two beds merged where
their furrow was not mapped count as two (the strip keeps the first one's number, so asking
for it fails on its furrows with a reason, and the beds after it keep theirs).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace

import numpy as np

from core.classes import UNKNOWN
from core.gridmap import SemanticGridMap
from core.layout import MIN_ROW_CELLS, PATH_ROW_SHARE, PathBand, path_band


class BedNotFoundError(KeyError):
    """A bed index the layout detected on the map does not hold; the message says what was detected."""

    def __str__(self) -> str:
        return str(self.args[0])


@dataclass(frozen=True)
class Strip:
    """A bed or furrow: metres along x, the cell columns ``[ix0, ix1]``, and its y extent."""

    index: int
    x_min: float
    x_max: float
    ix0: int
    ix1: int
    y_min: float
    y_max: float

    @property
    def x_centre(self) -> float:
        return (self.x_min + self.x_max) / 2


@dataclass(frozen=True)
class DetectedLayout:
    """The greenhouse layout ``detect_layout`` read off a map: the paved path band (rows
    ``[iy0, iy1]``), the beds and furrows in order of x, and the rows' slope (cells of x per cell
    of depth into the beds; 0 = along the grid's columns)."""

    path_iy0: int
    path_iy1: int
    path_y_min: float
    path_y_max: float
    beds_towards_y: int
    beds: tuple[Strip, ...]
    furrows: tuple[Strip, ...]
    slope: float = 0.0

    @property
    def band(self) -> PathBand:
        """The path band and the beds' side as ``core.layout`` found them."""
        return PathBand(self.path_iy0, self.path_iy1, self.beds_towards_y)

    @property
    def edge_row(self) -> int:
        """The first row of the bed area, next to the paved path."""
        return self.band.edge_row

    def depth(self, iy: np.ndarray | int) -> np.ndarray | int:
        """Rows from the path's edge into the beds (0 on the first bed row, negative on the path)."""
        return (iy - self.edge_row) * self.beds_towards_y

    def row_shift(self, iy: np.ndarray | int) -> np.ndarray | int:
        """Columns by which the strips' columns are shifted on map row ``iy`` (0 on the path)."""
        return np.rint(self.slope * np.maximum(self.depth(iy), 0)).astype(np.int64)

    @property
    def slope_deg(self) -> float:
        return float(np.degrees(np.arctan(self.slope)))

    def bed(self, index: int) -> Strip:
        for b in self.beds:
            if b.index == index:
                return b
        raise BedNotFoundError(f"bed {index} not found; {self.summary()}")

    def summary(self) -> str:
        """What was detected, in one line (beds are told apart by the furrow columns between them)."""
        beds = ", ".join(f"{b.x_min:.2f}-{b.x_max:.2f}" for b in self.beds[:6])
        more = f", ... ({len(self.beds) - 6} more)" if len(self.beds) > 6 else ""
        return (
            f"detected: paved path y {self.path_y_min:.2f}..{self.path_y_max:.2f} m, {len(self.beds)} beds "
            f"(x {beds}{more} m at the path's edge, rows at {self.slope_deg:+.1f} deg) and "
            f"{len(self.furrows)} furrows; beds are separated by columns that are mostly furrow, so "
            "where furrows are mapped as bed or unknown, neighbouring beds merge"
        )

    def missing_furrow(self, bed: Strip) -> str:
        """Why the tracks cannot straddle ``bed`` (a furrow missing beside it), or ``""``."""
        left, right = self.furrows_beside(bed)
        if left is not None and right is not None:
            return ""
        side = "low" if left is None else "high"
        return f"bed {bed.index}: a furrow is missing on its {side}-x side, so the tracks cannot straddle it"

    def furrows_beside(self, bed: Strip) -> tuple[Strip | None, Strip | None]:
        """The furrows touching the bed on its low-x and high-x sides (None where missing)."""
        left = [f for f in self.furrows if f.ix1 < bed.ix0 and bed.ix0 - f.ix1 <= 2]
        right = [f for f in self.furrows if f.ix0 > bed.ix1 and f.ix0 - bed.ix1 <= 2]
        return (left[-1] if left else None), (right[0] if right else None)

    def to_dict(self) -> dict:
        return {
            "path": {"y_min": self.path_y_min, "y_max": self.path_y_max},
            "beds_towards_y": self.beds_towards_y,
            "row_slope_deg": self.slope_deg,
            "beds": [asdict(b) for b in self.beds],
            "furrows": [asdict(f) for f in self.furrows],
        }


def _runs(flags: np.ndarray) -> list[tuple[int, int]]:
    """Inclusive ``(first, last)`` index pairs of the True runs of a 1-D boolean array."""
    padded = np.concatenate([[False], flags, [False]]).astype(np.int8)
    d = np.diff(padded)
    return list(zip(np.nonzero(d == 1)[0], np.nonzero(d == -1)[0] - 1))


def _fraction(grid: SemanticGridMap, name: str, axis: int) -> np.ndarray:
    known = np.maximum((grid.classes != UNKNOWN).sum(axis), 1)
    return grid.mask(name).sum(axis) / known


def _majority_filter(labels: np.ndarray, radius: int) -> np.ndarray:
    """Each column takes the most common label in a window of ``2 radius + 1`` columns."""
    if radius <= 0:
        return labels
    padded = np.pad(labels, radius, mode="edge")
    windows = np.lib.stride_tricks.sliding_window_view(padded, 2 * radius + 1)
    counts = np.stack([(windows == k).sum(1) for k in range(3)], 1)
    return counts.argmax(1)


MAX_ROW_SLOPE = 0.1  # rows at most 5.7 degrees off the grid's columns


def shear(classes: np.ndarray, slope: float, depths: np.ndarray | None = None) -> np.ndarray:
    """Row ``r`` of ``classes`` (at ``depths[r]`` rows from the path's edge, default ``r``) moved
    left by ``round(slope * depth)`` columns, so that rows at that slope become columns; cells
    moved in from outside the map are unknown."""
    ny, nx = classes.shape
    depths = np.arange(ny) if depths is None else depths
    cols = np.arange(nx)[None, :] + np.rint(slope * depths).astype(np.int64)[:, None]
    inside = (cols >= 0) & (cols < nx)
    picked = np.take_along_axis(classes, np.clip(cols, 0, nx - 1), axis=1)
    return np.where(inside, picked, UNKNOWN).astype(classes.dtype)


def _purity(rows: np.ndarray, depths: np.ndarray, slope: float, furrow: int, bed: int) -> float:
    """Spread across the sheared columns of the furrow share among bed and furrow cells."""
    sheared = shear(rows, slope, depths)
    f = (sheared == furrow).sum(0)
    n = f + (sheared == bed).sum(0)
    if not (n > 0).any():
        return 0.0
    return float((f[n > 0] / n[n > 0]).var() * (n > 0).mean())


def row_slope(area: np.ndarray, furrow: int, bed: int, max_rows: int = 160) -> float:
    """The slope (columns per row of depth) at which the sheared bed area's columns are purest,
    to half a cell over the area's depth: a coarse search on at most ``max_rows`` rows, then a
    fine one around its best (ties: the smallest slope)."""
    depth = area.shape[0]
    if depth < 4:
        return 0.0
    depths = np.arange(0, depth, max(1, depth // max_rows))
    rows = area[depths]

    def best(candidates: np.ndarray) -> float:
        ordered = sorted(candidates.tolist(), key=abs)
        scores = [_purity(rows, depths, c, furrow, bed) for c in ordered]
        return ordered[int(np.argmax(scores))]

    # both grids hold 0 and are symmetric about it, so a straight map comes out at exactly 0
    fine = 0.5 / depth
    k = int(np.ceil(0.004 / fine))
    n = int(MAX_ROW_SLOPE / (k * fine))
    around = best(np.arange(-n, n + 1) * k * fine)
    return best(around + np.arange(-k, k + 1) * fine)


def detect_layout(grid: SemanticGridMap, min_strip_m: float = 0.05) -> DetectedLayout:
    """Find the paved path, beds and furrows of a greenhouse map (see the module docstring)."""
    band = path_band(grid)
    if band is None:
        raise ValueError(
            f"no paved path found: no row of the map is mostly paved_path (at least {MIN_ROW_CELLS} "
            f"known cells, {PATH_ROW_SHARE:.0%} of them paved_path)"
        )
    iy0, iy1, towards = band.iy0, band.iy1, band.beds_towards_y
    bed_id = grid.class_table.id("planting_bed")
    # the bed area's rows, counted from the path's edge
    rows = grid.classes[iy1 + 1 :] if towards > 0 else grid.classes[:iy0][::-1]
    slope = row_slope(rows, grid.class_table.id("furrow"), bed_id)
    framed = _sheared(grid, iy0, iy1, towards, slope)
    area = SemanticGridMap(
        framed.classes[iy1 + 1 :] if towards > 0 else framed.classes[:iy0],
        grid.resolution,
        grid.origin,
        grid.class_table,
    )
    bed_frac = _fraction(area, "planting_bed", axis=0)
    furrow_frac = _fraction(area, "furrow", axis=0)
    # 0 = neither, 1 = bed, 2 = furrow
    labels = np.where(furrow_frac > bed_frac, 2, 1) * ((bed_frac + furrow_frac) >= 0.5)
    labels = _majority_filter(labels, 1)
    min_cells = max(1, int(round(min_strip_m / grid.resolution)))
    y0 = iy1 + 1 if towards > 0 else 0
    beds = _numbered_beds(_strips(framed, labels == 1, "planting_bed", min_cells, y0, area.shape[0]))
    furrows = _strips(framed, labels == 2, "furrow", min_cells, y0, area.shape[0])
    y_min, y_max = band.y_range(grid)
    return DetectedLayout(iy0, iy1, y_min, y_max, towards, tuple(beds), tuple(furrows), slope)


def _sheared(grid: SemanticGridMap, iy0: int, iy1: int, towards: int, slope: float) -> SemanticGridMap:
    """The map with the bed area beyond the path band ``[iy0, iy1]`` sheared by ``slope``."""
    if slope == 0.0:
        return grid
    c = grid.classes
    if towards > 0:
        classes = np.concatenate([c[: iy1 + 1], shear(c[iy1 + 1 :], slope)])
    else:
        classes = np.concatenate([shear(c[:iy0][::-1], slope)[::-1], c[iy0:]])
    return SemanticGridMap(classes, grid.resolution, grid.origin, grid.class_table)


def sheared_grid(grid: SemanticGridMap, layout: DetectedLayout) -> SemanticGridMap:
    """The map in the layout's frame: bed area sheared so that every strip has fixed columns."""
    return _sheared(grid, layout.path_iy0, layout.path_iy1, layout.beds_towards_y, layout.slope)


def bed_area_frame(grid: SemanticGridMap, layout: DetectedLayout) -> tuple[np.ndarray, np.ndarray]:
    """``(rows, frame)``: the map rows of the bed area ordered by depth from the path's edge, and
    their classes in the layout's frame (``frame[d]`` is row ``rows[d]``, strips on fixed columns)."""
    ny = grid.shape[0]
    rows = np.arange(layout.edge_row, ny) if layout.beds_towards_y > 0 else np.arange(layout.edge_row, -1, -1)
    return rows, sheared_grid(grid, layout).classes[rows]


def robust_line(
    t: np.ndarray, v: np.ndarray, rounds: int = 3, keep_cells: float = 1.5
) -> tuple[float, float]:
    """``(a, b)`` of ``v ~ a + b t`` by least squares, refitted ``rounds`` times on the points within
    ``keep_cells`` (or twice the median residual, if larger) of the last fit."""
    keep = np.ones(len(t), bool)
    a, b = float(np.median(v)), 0.0
    for _ in range(rounds + 1):
        if keep.sum() < 2 or np.ptp(t[keep]) == 0:
            break
        b, a = (float(c) for c in np.polyfit(t[keep], v[keep], 1))
        residual = np.abs(v - (a + b * t))
        keep = residual <= max(keep_cells, 2 * float(np.median(residual)))
    return a, b


@dataclass(frozen=True)
class FurrowEdgeFit:
    """A furrow's two edges as lines in the layout's frame: its first and last furrow column at
    depth ``d`` are ``left[0] + left[1] d`` and ``right[0] + right[1] d``, over depths ``0 .. reach - 1``."""

    left: tuple[float, float]
    right: tuple[float, float]
    reach: int

    def first_column(self, depth: np.ndarray) -> np.ndarray:
        return self.left[0] + self.left[1] * depth

    def last_column(self, depth: np.ndarray) -> np.ndarray:
        return self.right[0] + self.right[1] * depth


def furrow_edge_fit(frame: np.ndarray, furrow: Strip, furrow_id: int, window: int) -> FurrowEdgeFit | None:
    """The straight edges of ``furrow`` fitted to the bed-area ``frame`` (``bed_area_frame``).

    A built map's furrow edges wander by a cell or two from row to row and come with breaks and a
    ragged mouth, while the furrow is a straight channel of one width at its own slight angle. Per
    depth, the first and last furrow cell within ``window`` columns of the strip give a centre
    and a width; the centres are fitted by ``robust_line`` and the width is their median, so the
    two edges are parallel and each uses the other's rows too. None when fewer than 3 rows hold
    furrow cells there.
    """
    lo, hi = max(0, furrow.ix0 - window), min(frame.shape[1] - 1, furrow.ix1 + window)
    band = frame[:, lo : hi + 1] == furrow_id
    depth = np.nonzero(band.any(1))[0]
    if len(depth) < 3:
        return None
    first = lo + band[depth].argmax(1)
    last = lo + band.shape[1] - 1 - band[depth][:, ::-1].argmax(1)
    a, b = robust_line(depth, (first + last) / 2)
    half = float(np.median(last - first)) / 2
    return FurrowEdgeFit((a - half, b), (a + half, b), int(depth.max()) + 1)


SLIVER_SHARE = 0.5  # a bed strip narrower than this share of the median bed width is not a bed


def _numbered_beds(strips: list[Strip]) -> list[Strip]:
    """Drop slivers and number the beds by how many bed pitches (median bed plus median furrow
    between strips) each strip spans."""
    if len(strips) < 3:  # too few for a median to mean anything
        return strips
    widths = np.array([s.x_max - s.x_min for s in strips])
    bed = float(np.median(widths))
    kept = [s for s, w in zip(strips, widths) if w >= SLIVER_SHARE * bed]
    gap = float(np.median([b.x_min - a.x_max for a, b in zip(kept, kept[1:])])) if len(kept) > 1 else 0.0
    out, index = [], 1
    for strip in kept:
        out.append(replace(strip, index=index))
        index += max(1, int(round((strip.x_max - strip.x_min + gap) / (bed + gap))))
    return out


def _strips(
    grid: SemanticGridMap, columns: np.ndarray, name: str, min_cells: int, row0: int, n_rows: int
) -> list[Strip]:
    """Runs of labelled columns as strips, numbered from low x; y extent where the class dominates."""
    x0, _, y0, _ = grid.extent
    res = grid.resolution
    out: list[Strip] = []
    for a, b in _runs(columns):
        if b - a + 1 < min_cells:
            continue
        block = grid.classes[row0 : row0 + n_rows, a : b + 1] == grid.class_table.id(name)
        rows = np.nonzero(block.mean(1) >= 0.5)[0] + row0
        if rows.size == 0:
            continue
        out.append(
            Strip(
                len(out) + 1,
                x0 + a * res,
                x0 + (b + 1) * res,
                int(a),
                int(b),
                y0 + rows.min() * res,
                y0 + (rows.max() + 1) * res,
            )
        )
    return out


def clear_reach(grid: SemanticGridMap, layout: DetectedLayout) -> np.ndarray:
    """``(nx,)``: per column, how many rows from the paved path's edge into the beds are furrow
    or path without a break: how far a track on that column can drive in."""
    step = layout.beds_towards_y
    rows = grid.classes[layout.path_iy1 + 1 :] if step > 0 else grid.classes[: layout.path_iy0][::-1]
    ok = (rows == grid.class_table.id("furrow")) | (rows == grid.class_table.id("paved_path"))
    if ok.shape[0] == 0:
        return np.zeros(grid.shape[1], np.int64)
    return np.where(ok.all(0), ok.shape[0], (~ok).argmax(0))


def _rows_to_work(grid: SemanticGridMap, layout: DetectedLayout, bed: Strip, end_tolerance_m: float) -> int:
    """Rows from the path's edge a track must drive to come within the tolerance of the bed's end."""
    if layout.beds_towards_y > 0:
        depth = bed.y_max - layout.path_y_max
    else:
        depth = layout.path_y_min - bed.y_min
    return max(1, int(np.ceil((depth - end_tolerance_m) / grid.resolution - 1e-9)))


def _known_beds(layout: DetectedLayout, beds: list[int]) -> list[Strip]:
    """The named beds the layout holds (the planner reports the others); an error if it holds none."""
    found = {b.index: b for b in layout.beds}
    if not any(b in found for b in beds):
        layout.bed(beds[0])  # raises with what was detected
    return [found[b] for b in beds if b in found]


def _reach_by_width(
    column_reach: np.ndarray, layout: DetectedLayout, bed: Strip, t: int, halves: np.ndarray
) -> np.ndarray:
    """For each half width, the farthest any robot centre column lets both tracks (``t`` cells)
    drive into the furrows beside ``bed`` (rows from the path's edge; 0 without both furrows),
    from the ``clear_reach`` of every column. The low-x track must run in the low-x furrow and
    the other in the high-x one: a robot with both tracks in one furrow does not work the bed."""
    left, right = layout.furrows_beside(bed)
    if left is None or right is None:
        return np.zeros(len(halves), np.int64)
    pad = int(halves.max()) + t
    low, high = (np.zeros(len(column_reach) + 2 * pad, np.int64) for _ in range(2))  # 0 off the map
    for reach, f in ((low, left), (high, right)):
        reach[pad + f.ix0 : pad + f.ix1 + 1] = column_reach[f.ix0 : f.ix1 + 1]
    centres = np.arange(left.ix0, right.ix1 + 1) + pad
    out = np.zeros(len(halves), np.int64)
    for k, h in enumerate(halves):
        tracks = [low[centres - h + j] for j in range(t)] + [high[centres + h - j] for j in range(t)]
        out[k] = np.min(tracks, axis=0).max()
    return out


def fit_robot_width(
    grid: SemanticGridMap,
    layout: DetectedLayout,
    *,
    beds: list[int] | None,
    track_width_m: float,
    end_tolerance_m: float = 0.5,
    max_width_m: float = 5.0,
) -> float:
    """Robot width (an odd number of cells) whose tracks can work the beds named.

    With a width of ``2 half + 1`` cells and tracks of ``t`` cells, a robot centred on column
    ``c`` has its tracks on columns ``[c - half, c - half + t - 1]`` and ``[c + half - t + 1,
    c + half]``. A bed admits the width when some ``c`` keeps both tracks in its two furrows
    (furrow or path cells, see ``clear_reach``) from the paved path's edge to within
    ``end_tolerance_m`` of the bed's far end, which is what working the bed asks of the search.
    The width admitted by the most beds (all beds when ``beds`` is None) wins; among those, the
    middle one, which leaves the most room. Where no width admits any bed (stray cells of a
    reconstructed map), the width that drives farthest into the beds in total wins, and the
    planner then reports how far each bed could be worked.
    """
    res = grid.resolution
    t = max(1, int(np.floor(track_width_m / res + 0.5 + 1e-9)))
    chosen = layout.beds if beds is None else _known_beds(layout, beds)
    halves = np.arange(t, int(max_width_m / res / 2) + 1)
    column_reach = clear_reach(sheared_grid(grid, layout), layout)
    reach = np.array([_reach_by_width(column_reach, layout, bed, t, halves) for bed in chosen])  # bed x width
    need = np.array([_rows_to_work(grid, layout, bed, end_tolerance_m) for bed in chosen])[:, None]
    score = (reach >= need).sum(0)
    if score.max() == 0:
        score = np.minimum(reach, need).sum(0)
    if score.max() == 0:
        names = "any bed" if beds is None else f"any of beds {beds}"
        raise ValueError(
            f"no robot width lets {track_width_m} m tracks run in the furrows of {names} from the "
            "paved path; give robot.width_m explicitly"
        )
    best = halves[score == score.max()]
    return float((2 * int(best[len(best) // 2]) + 1) * res)
