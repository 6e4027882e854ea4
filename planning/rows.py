"""Row following: a bed worked along its own rows, at their angle (``search.bed_motion: row``).

SC-A*'s lattice drives on 8 headings. The rows of a real greenhouse lean a few degrees off any
grid laid over its map, each furrow at its own slight angle, so a robot that drives up a bed
along the grid sees its tracks drift out of the furrows within a few metres (at 5 degrees,
0.09 m per metre). Lateral shifts (``planning/primitives.py``) follow the drift in one-cell
steps, but every step turns the body by ``atan(1 / K)`` and sweeps the tracks over the furrows'
edges.

Row following works a bed as a tracked machine does. The bed's *axis* is the line midway between
the centre lines of its two furrows, each fitted to its furrow's edges on the map planned on
(``planning.greenhouse.furrow_edge_fit``). The robot stops on the paved path where the axis
meets it, turns in place to the axis' angle, drives straight up the bed to its far end, backs
down the same line and turns back. SC-A* plans the way to that entry pose; every state of the
drive, one cell apart at its exact angle, and both small turns are checked with Theta on the map
planned on: the fit decides where the line goes, the map decides whether the robot may drive it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from core.gridmap import SemanticGridMap
from planning.constraint import (
    ConstraintTables,
    describe_cells,
    pose_violation_cells,
    pose_violations,
    states_ok,
    turn_violations,
    what_would_pass,
)
from planning.greenhouse import DetectedLayout, FurrowEdgeFit, Strip, bed_area_frame, furrow_edge_fit
from planning.robot import Robot, heading_angle, wrap_angle
from planning.types import RowDrive, Waypoint

FIT_WINDOW_M = 0.15  # furrow cells this far outside the layout's strip still count as its edges
MAX_OFFSET_M = 0.10  # lines near a bed's axis, moved up to this at either end (a track's room, 0.3 m furrow)
OFFSET_STEP_M = 0.025  # in steps of this


class RowError(ValueError):
    """A bed cannot be worked along its rows on this map; the message says where and why."""


@dataclass(frozen=True)
class BedAxis:
    """The line the robot's centre follows over a bed, and the spacing of its two furrows.

    The point at depth ``d`` (cells from the path's edge into the beds, fractional allowed) is
    ``(x0 + dx d, y0 + dy d)`` metres; ``spacing`` is the furrows' centre distance at depth 0 and
    at the deepest fitted row.
    """

    x0: float
    y0: float
    dx: float
    dy: float
    spacing: tuple[float, float]

    def point(self, depth: float) -> tuple[float, float]:
        return self.x0 + self.dx * depth, self.y0 + self.dy * depth

    def depth_at(self, y: float) -> float:
        return (y - self.y0) / self.dy

    @property
    def slant_deg(self) -> float:
        """Angle of the rows from the grid's column, degrees (positive towards +x)."""
        return math.degrees(math.atan2(self.dx, abs(self.dy)))


def _edges_m(fit: FurrowEdgeFit, slope: float, grid: SemanticGridMap, depth: float) -> tuple[float, float]:
    """A furrow's fitted low-x and high-x edges (cell boundaries, metres) at ``depth`` in the map."""
    ox, res = grid.origin[0], grid.resolution
    low = fit.left[0] + (fit.left[1] + slope) * depth
    high = fit.right[0] + (fit.right[1] + slope) * depth + 1
    return ox + res * low, ox + res * high


def _centre(left: tuple[float, float], right: tuple[float, float], robot: Robot) -> float:
    """Where the robot's centre leaves its two tracks most room inside two furrows of these edges:
    the middle of the centres that keep both tracks inside (the middle of the furrows' centres
    when none does)."""
    half, gauge = robot.track_width_m / 2, (robot.width_m - robot.track_width_m) / 2
    lo = max(left[0] + half + gauge, right[0] + half - gauge)
    hi = min(left[1] - half + gauge, right[1] - half - gauge)
    return (lo + hi) / 2 if lo <= hi else (sum(left) + sum(right)) / 4


def bed_axis(grid: SemanticGridMap, layout: DetectedLayout, bed: Strip, robot: Robot) -> BedAxis:
    """The axis of ``bed`` for ``robot``, fitted to the edges of its two furrows on ``grid``: the
    line through the centres that give its tracks most room at the path's edge and at the
    deepest row both furrows are fitted to."""
    if why := layout.missing_furrow(bed):
        raise RowError(why)
    left, right = layout.furrows_beside(bed)
    _, frame = bed_area_frame(grid, layout)
    furrow = grid.class_table.id("furrow")
    window = int(round(FIT_WINDOW_M / grid.resolution))
    fits = []
    for strip in (left, right):
        fit = furrow_edge_fit(frame, strip, furrow, window)
        if fit is None:
            raise RowError(f"bed {bed.index}: its furrow at x {strip.x_min:.2f}..{strip.x_max:.2f} m "
                           "holds furrow cells on fewer than 3 rows, too few to fit its line")
        fits.append(fit)
    deepest = max(1, min(f.reach for f in fits) - 1)
    ends = [[_edges_m(f, layout.slope, grid, d) for f in fits] for d in (0, deepest)]
    x0, x1 = (_centre(*edges, robot) for edges in ends)
    spacing = tuple(sum(r) / 2 - sum(lft) / 2 for lft, r in ends)
    res = grid.resolution
    y_edge = grid.origin[1] + (layout.edge_row + 0.5) * res
    return BedAxis(x0, y_edge, (x1 - x0) / deepest, res * layout.beds_towards_y, spacing)


def _entry(
    tables: ConstraintTables, grid: SemanticGridMap, layout: DetectedLayout, axis: BedAxis,
    candidates: np.ndarray, hb: int, target: tuple[float, float],
) -> tuple[float, float, float] | None:
    """``(x, y, angle)`` of the entry: the candidate cell on the path nearest the axis (then nearest
    the beds) from which the robot can turn to face ``target`` and stand there."""
    iy, ix = np.nonzero(candidates)
    x, y = grid.cell_to_world(iy, ix)
    depth = layout.depth(iy)
    ax, _ = axis.point(depth)
    off = np.rint(np.abs(x - ax) / grid.resolution)
    order = np.lexsort((ix, -depth, off))
    for k in order[:64]:  # the first few ordered candidates; a turn blocked at all of them is reported
        angle = math.atan2(target[1] - y[k], target[0] - x[k])
        if not turn_violations(grid, tables.robot, x[k], y[k], heading_angle(hb), angle) and not (
            pose_violations(grid, tables.robot, x[k], y[k], angle)
        ):
            return float(x[k]), float(y[k]), angle
    return None


@dataclass(frozen=True)
class _Attempt:
    """One drive tried along a line: its states, how many hold Theta from the entry, why the next
    does not, the body angle."""

    xs: np.ndarray
    ys: np.ndarray
    last: int
    why: str
    angle: float


def _try_line(
    tables: ConstraintTables, grid: SemanticGridMap, layout: DetectedLayout, axis: BedAxis,
    entries: np.ndarray, hb: int, target_y: float,
) -> _Attempt | None:
    """The drive from the entry on ``axis`` towards its point at ``target_y`` (None: no entry)."""
    target = axis.point(axis.depth_at(target_y))
    entry = _entry(tables, grid, layout, axis, entries, hb, target)
    if entry is None:
        return None
    x0, y0, angle = entry
    n = max(1, int(math.ceil(math.hypot(target[0] - x0, target[1] - y0) / grid.resolution)))
    t = np.arange(n + 1) / n
    xs, ys = x0 + t * (target[0] - x0), y0 + t * (target[1] - y0)
    ok = states_ok(grid, tables.robot, xs, ys, angle)
    if ok.all():
        return _Attempt(xs, ys, n, "", angle)
    k = int(np.argmin(ok))  # the entry holds Theta (``_entry``), so k >= 1
    bad = pose_violation_cells(grid, tables.robot, xs[k], ys[k], angle)
    why = f"{describe_cells(grid, bad)}; {what_would_pass(bad)}"
    return _Attempt(xs, ys, k - 1, f"next, centred at ({xs[k]:.2f}, {ys[k]:.2f}): {why}", angle)


def _lines(axis: BedAxis, depth: float) -> list[BedAxis]:
    """The axis and the lines near it: every start and end offset (at the path's edge and at
    ``depth``) from ``-MAX_OFFSET_M`` to ``MAX_OFFSET_M`` in ``OFFSET_STEP_M`` steps, least
    offset first."""
    k = int(round(MAX_OFFSET_M / OFFSET_STEP_M))
    steps = np.arange(-k, k + 1) * OFFSET_STEP_M
    pairs = sorted(((a, b) for a in steps for b in steps), key=lambda p: (abs(p[0]) + abs(p[1]), abs(p[0])))
    return [replace(axis, x0=axis.x0 + a, dx=axis.dx + (b - a) / depth) for a, b in pairs]


def row_drives(
    tables: ConstraintTables,
    grid: SemanticGridMap,
    layout: DetectedLayout,
    *,
    bed: Strip,
    entries: np.ndarray,
    hb: int,
    end_tolerance_m: float,
) -> tuple[RowDrive, RowDrive]:
    """``(up to the far end, back to the path)`` for working ``bed`` along its axis.

    ``entries`` marks the path cells in front of the bed where a state facing the beds (heading
    ``hb``) holds Theta and may turn. The drive aims the robot's front at the bed's far end and
    stops before the first state that breaks Theta. Where the axis itself is blocked (a support
    pole beside a track, a furrow a cell narrower on the map), the lines near it are tried
    (``_lines``: the axis moved by up to ``MAX_OFFSET_M`` at either end); the first that reaches
    the end is taken, else the deepest, which must leave the front within ``end_tolerance_m`` of
    the end. A bed that cannot be worked raises ``RowError`` naming the place, the cells and the
    furrows' spacing against the robot's gauge.
    """
    robot, res = tables.robot, grid.resolution
    axis = bed_axis(grid, layout, bed, robot)
    step = layout.beds_towards_y
    half = robot.length_m / 2
    bed_end = bed.y_max if step > 0 else bed.y_min
    target_y = bed_end - step * half
    best = None
    for line in _lines(axis, max(axis.depth_at(target_y), 1.0)):
        attempt = _try_line(tables, grid, layout, line, entries, hb, target_y)
        if attempt is not None and (best is None or attempt.last > best.last):
            best = attempt
        if best is not None and not best.why:
            break
    gauge = robot.width_m - robot.track_width_m
    where = (f"bed {bed.index} (rows at {axis.slant_deg:+.1f} deg, furrows {axis.spacing[0]:.2f}-"
             f"{axis.spacing[1]:.2f} m apart, track gauge {gauge:.2f} m)")
    if best is None:
        raise RowError(f"{where}: on the paved path in front of it the robot cannot turn to the rows' angle")
    front = best.ys[best.last] + step * half
    if step * (bed_end - front) > end_tolerance_m + 1e-9:
        path_edge = layout.path_y_max if step > 0 else layout.path_y_min
        reach = (f"driving along its rows the robot reaches only y = {front:.2f} m"
                 if step * (front - path_edge) > res else "no state along its rows over the bed holds Theta")
        raise RowError(f"{where}: {reach} (the bed ends at {bed_end:.2f} m; asked: within "
                       f"{end_tolerance_m} m); {best.why}")
    states = tuple(zip(best.xs[: best.last + 1].tolist(), best.ys[: best.last + 1].tolist()))
    entry_theta = heading_angle(hb)
    up = RowDrive(states, best.angle, entry_theta, True, f"the far end of bed {bed.index} along its rows")
    back = RowDrive(states, best.angle, entry_theta, False, f"the path in front of bed {bed.index}")
    return up, back


def drive_waypoints(drive: RowDrive) -> list[Waypoint]:
    """The drive's states after its start: forward, the small turn at the entry and the states up
    the bed; back, the states down the bed in reverse and the turn back to the entry heading."""
    turn = "turn_left" if wrap_angle(drive.theta - drive.entry_theta) > 0 else "turn_right"
    (x0, y0), states = drive.states[0], drive.states[1:]
    if drive.forward:
        up = [Waypoint(x, y, drive.theta, "forward") for x, y in states]
        return [Waypoint(x0, y0, drive.theta, turn), *up]
    back = "turn_right" if turn == "turn_left" else "turn_left"
    down = [Waypoint(x, y, drive.theta, "backward") for x, y in reversed(drive.states[:-1])]
    return down + [Waypoint(x0, y0, drive.entry_theta, back)]


def drive_cost(drive: RowDrive, *, step: float, reverse: float, turn: float) -> float:
    """Metres driven times ``step`` (times ``reverse`` backing down) plus the small turn, charged
    pro rata of ``turn`` per 45 degrees as the lattice charges its turns."""
    pts = np.asarray(drive.states)
    length = float(np.hypot(*np.diff(pts, axis=0).T).sum()) if len(pts) > 1 else 0.0
    rotation = abs(wrap_angle(drive.theta - drive.entry_theta)) / (math.pi / 4)
    return length * step * (1.0 if drive.forward else reverse) + turn * rotation
