"""Greenhouse tasks: a YAML list of goals turned into legs and planned one after another.

Task file::

    start: entrance            # or {pose: [x, y, heading_rad]}
    goals:
      - {bed: 5, operate: true}
      - {bed: 15, operate: true}
      - {pose: [10.0, 1.0, 0.0]}
    end: exit                  # or {pose: [...]}, or null
    entrance: [0.5, 1.2]       # optional points for "entrance"/"exit" (the twin's scene.json)
    exit: [55.5, 1.2]

``entrance`` is the x = 0 end of the paved path and ``exit`` its far end, both facing +x.
Working a bed (``operate: true``) is two legs: drive forward up the bed to its far end with a
track in each of its two furrows, then back down to the paved path in reverse (a tracked robot
cannot turn on the bed). ``operate: false`` drives only to the bed's entry on the path, facing
the bed. With ``turn_zone: [paved_path]`` in the planner, turns happen only on the paved path.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from core.config import CONF_DIR
from core.gridmap import SemanticGridMap
from planning.constraint import ConstraintTables, describe_cells, violation_cells, what_would_pass
from planning.greenhouse import DetectedLayout, Strip
from planning.robot import N_HEADINGS, footprint, heading_angle
from planning.rows import RowError, row_drives
from planning.types import GoalRegion, Pose, RowDrive

BED_MOTIONS = ("lattice", "row")
BED_END_TOLERANCE_M = 0.5  # how near its far end working a bed must reach (PlanConfig.bed_end_tolerance_m)


class TaskError(ValueError):
    """A task cannot be turned into goals on this map; the message says why."""


@dataclass(frozen=True)
class Goal:
    """One task goal: a bed (worked or only approached) or a pose."""

    bed: int | None = None
    operate: bool = True
    pose: Pose | None = None


@dataclass
class Task:
    start: str | Pose = "entrance"
    goals: list[Goal] = field(default_factory=list)
    end: str | Pose | None = "exit"
    entrance: tuple[float, float] | None = None
    exit: tuple[float, float] | None = None
    source: str = "task"  # the file named in errors


@dataclass(frozen=True)
class Leg:
    """One search: ``start`` to ``goal`` (a pose or a region of goal states); ``error`` says why
    no goal state exists (then not planned). ``start`` is where the task expects the robot; the
    runner starts each leg where the last one really ended."""

    name: str
    start: Pose
    goal: Pose | GoalRegion | RowDrive | None
    error: str = ""


def _pose(value: object, where: str) -> Pose:
    if not (isinstance(value, list | tuple) and len(value) in (2, 3)):
        raise TaskError(f"{where}: a pose is [x, y] or [x, y, heading_rad], got {value!r}")
    theta = float(value[2]) if len(value) == 3 and value[2] is not None else None
    return Pose(float(value[0]), float(value[1]), theta)


def _place(value: object, where: str) -> str | Pose | None:
    if value is None or value in ("entrance", "exit"):
        return value  # type: ignore[return-value]
    if isinstance(value, dict) and "pose" in value:
        return _pose(value["pose"], where)
    raise TaskError(f"{where}: expected 'entrance', 'exit', {{pose: [x, y, heading]}} or null, got {value!r}")


def parse_task(data: dict, source: str = "task") -> Task:
    """Validate a task dictionary (the YAML content); errors name ``source`` and the entry."""
    if not isinstance(data, dict):
        raise TaskError(f"{source}: a task is a mapping with start, goals and end")
    keys = ("start", "goals", "end", "entrance", "exit")
    unknown = set(data) - set(keys)
    if unknown:
        raise TaskError(f"{source}: unknown keys {sorted(unknown)} (a task has {', '.join(keys)})")
    goals = []
    for k, g in enumerate(data.get("goals") or []):
        where = f"{source}: goals[{k}]"
        if isinstance(g, dict) and "bed" in g and set(g) <= {"bed", "operate"}:
            if not isinstance(g["bed"], int) or g["bed"] < 1:
                raise TaskError(f"{where}: bed must be a positive integer, got {g['bed']!r}")
            goals.append(Goal(bed=g["bed"], operate=bool(g.get("operate", True))))
        elif isinstance(g, dict) and set(g) == {"pose"}:
            goals.append(Goal(pose=_pose(g["pose"], where)))
        else:
            raise TaskError(
                f"{where}: expected {{bed: N, operate: bool}} or {{pose: [x, y, heading]}}, got {g!r}"
            )
    points = {}
    for key in ("entrance", "exit"):
        if data.get(key) is not None:
            p = _pose(data[key], f"{source}: {key}")
            points[key] = (p.x, p.y)
    start = _place(data.get("start", "entrance"), f"{source}: start")
    if start is None:
        raise TaskError(f"{source}: start may not be null")
    end = _place(data.get("end", "exit"), f"{source}: end")
    if not goals and end is None:
        raise TaskError(f"{source}: nothing to plan (no goals and end: null)")
    return Task(start, goals, end, points.get("entrance"), points.get("exit"), source)


def load_task(path: str | os.PathLike) -> Task:
    """Read a task YAML file; a relative ``conf/...`` path missing from the working folder is
    the project's own (so that the defaults work wherever an installed command runs)."""
    path = Path(path)
    shipped = Path(CONF_DIR).parent / path
    if not path.is_file() and not path.is_absolute() and path.parts[:1] == ("conf",) and shipped.is_file():
        path = shipped
    if not path.is_file():
        raise FileNotFoundError(f"{path}: task file not found")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as err:
        raise TaskError(f"{path}: not valid YAML ({err})") from None
    return parse_task(data, str(path))


# ------------------------------------------------------------------ goal states on the map
def nearest_valid(
    tables: ConstraintTables, grid: SemanticGridMap, x: float, y: float, h: int, radius_m: float
) -> Pose | None:
    """The valid state at heading ``h`` closest to ``(x, y)`` within ``radius_m`` (None if none)."""
    iy, ix = grid.world_to_cell(x, y)
    r = int(math.ceil(radius_m / grid.resolution))
    ny, nx = tables.shape
    y0, y1 = max(0, int(iy) - r), min(ny, int(iy) + r + 1)
    x0, x1 = max(0, int(ix) - r), min(nx, int(ix) + r + 1)
    if y0 >= y1 or x0 >= x1:
        return None
    ok = tables.state_ok[h, y0:y1, x0:x1]
    if not ok.any():
        return None
    yy, xx = np.nonzero(ok)
    d = (yy + y0 - iy) ** 2 + (xx + x0 - ix) ** 2
    k = int(np.lexsort((xx, yy, d))[0])
    px, py = grid.cell_to_world(yy[k] + y0, xx[k] + x0)
    return Pose(float(px), float(py), heading_angle(h))


def _end_of_path(
    tables: ConstraintTables,
    grid: SemanticGridMap,
    layout: DetectedLayout,
    point: tuple[float, float] | None,
    at_exit: bool,
) -> Pose:
    """The state facing +x nearest to the given point or to the path's end."""
    x0, x1, _, _ = grid.extent
    if point is None:
        point = (x1 if at_exit else x0, (layout.path_y_min + layout.path_y_max) / 2)
    pose = nearest_valid(tables, grid, point[0], point[1], 0, radius_m=(x1 - x0))
    if pose is None:
        raise TaskError(
            f"{'exit' if at_exit else 'entrance'}: no state facing +x satisfies Theta anywhere on "
            "the map (is the robot wider than the paved path?)"
        )
    return pose


def _region(
    name: str, heading: int, cells: np.ndarray, grid: SemanticGridMap, prefer: tuple[float, float]
) -> GoalRegion:
    """The goal region of the marked ``cells`` (a full-map mask) whose representative pose is the
    marked cell nearest to ``prefer`` (x, y)."""
    yy, xx = np.nonzero(cells)
    x, y = grid.cell_to_world(yy, xx)
    k = int(np.lexsort((xx, yy, (x - prefer[0]) ** 2 + (y - prefer[1]) ** 2))[0])
    iy0, iy1, ix0, ix1 = int(yy.min()), int(yy.max()), int(xx.min()), int(xx.max())
    pose = Pose(float(x[k]), float(y[k]), heading_angle(heading))
    return GoalRegion(heading, iy0, iy1, ix0, ix1, cells[iy0 : iy1 + 1, ix0 : ix1 + 1].copy(), pose, name)


def _corridor(grid: SemanticGridMap, layout: DetectedLayout, ix0: int, ix1: int) -> np.ndarray:
    """Full-map mask of the cells whose column lies in the strip columns ``[ix0, ix1]`` of the
    layout's frame (shifted along the rows' slope on every row)."""
    iy = np.arange(grid.shape[0])[:, None]
    ix = np.arange(grid.shape[1])[None, :] - layout.row_shift(iy)
    return (ix >= ix0) & (ix <= ix1)


def bed_goals(
    tables: ConstraintTables,
    grid: SemanticGridMap,
    layout: DetectedLayout,
    *,
    bed: Strip,
    end_tolerance_m: float,
) -> tuple[GoalRegion, GoalRegion]:
    """``(far end of the bed, back on the path in front of it)`` as goal regions for working ``bed``.

    Far end: states facing into the beds with the robot's centre over the bed (so, with Theta,
    a track in each of its two furrows) on the deepest row that valid states reach without
    a break from the path's edge, which must bring its front within ``end_tolerance_m`` of the
    bed's end. Back: states facing the bed on the paved path, in front of the bed and its
    furrows, where the robot can turn. Both follow the rows' slope. A bed without them raises a
    ``TaskError`` that names how far into the bed valid states reach and what stops them.
    """
    if why := layout.missing_furrow(bed):
        raise TaskError(why)
    step = layout.beds_towards_y
    hb = bed_heading(layout)
    half = tables.robot.length_m / 2
    bed_end = bed.y_max if step > 0 else bed.y_min
    depth = layout.depth(np.arange(grid.shape[0]))
    over_bed = _corridor(grid, layout, bed.ix0, bed.ix1) & (depth >= 0)[:, None]
    valid = over_bed & tables.state_ok[hb]
    deepest = _deepest_row(valid, depth)
    _, y = grid.cell_to_world(deepest, 0)
    if deepest < 0 or step * (bed_end - (float(y) + step * half)) > end_tolerance_m + 1e-9:
        why = _why_not_deep(tables, grid, layout, bed, over_bed, hb, deepest, bed_end, end_tolerance_m)
        raise TaskError(why)
    far = valid & (depth == depth[deepest])[:, None]
    centre = (bed.x_centre, float(y))
    back = entry_cells(tables, grid, layout, bed=bed)
    mid = (bed.x_centre, (layout.path_y_min + layout.path_y_max) / 2)
    return (
        _region(f"the far end of bed {bed.index}", hb, far, grid, centre),
        _region(f"the path in front of bed {bed.index}", hb, back, grid, mid),
    )


def bed_heading(layout: DetectedLayout) -> int:
    """The lattice heading that faces into the beds from the paved path."""
    return 2 if layout.beds_towards_y > 0 else 6


def entry_cells(
    tables: ConstraintTables, grid: SemanticGridMap, layout: DetectedLayout, *, bed: Strip
) -> np.ndarray:
    """Full-map mask of the paved path cells in front of ``bed`` and its furrows where a state
    facing the beds holds Theta and may turn; a ``TaskError`` when there are none."""
    if why := layout.missing_furrow(bed):
        raise TaskError(why)
    left, right = layout.furrows_beside(bed)
    hb = bed_heading(layout)
    path = np.zeros(grid.shape, bool)
    path[layout.path_iy0 : layout.path_iy1 + 1] = True
    turnable = tables.turn_ok[hb] | tables.turn_ok[(hb - 1) % N_HEADINGS]
    cells = path & _corridor(grid, layout, left.ix0, right.ix1) & tables.state_ok[hb] & turnable
    if not cells.any():
        raise TaskError(
            f"bed {bed.index}: nowhere on the paved path in front of it "
            f"(x {left.x_min:.2f}..{right.x_max:.2f} m) can the robot turn to face it"
        )
    return cells


def _deepest_row(valid: np.ndarray, depth: np.ndarray) -> int:
    """The map row deepest into the beds that rows holding a valid state reach from the path's
    edge (depth 0) without a break; -1 when the first bed row holds none."""
    rows = np.nonzero(valid.any(1))[0]
    ordered = rows[np.argsort(depth[rows])]
    if ordered.size == 0 or depth[ordered[0]] != 0:
        return -1
    gaps = np.nonzero(np.diff(depth[ordered]) > 1)[0]
    return int(ordered[gaps[0]] if gaps.size else ordered[-1])


def _why_not_deep(
    tables: ConstraintTables,
    grid: SemanticGridMap,
    layout: DetectedLayout,
    bed: Strip,
    over_bed: np.ndarray,
    hb: int,
    deepest: int,
    bed_end: float,
    end_tolerance_m: float,
) -> str:
    """Where valid states over the bed stop, and what the next row's footprint breaks there."""
    step = layout.beds_towards_y
    front = None
    if deepest < 0:
        deepest = layout.edge_row - step
    else:
        _, y = grid.cell_to_world(deepest, 0)
        front = float(y) + step * tables.robot.length_m / 2
    probe = int(np.clip(deepest + step, 0, grid.shape[0] - 1))
    cols = np.nonzero(over_bed[probe])[0]
    ix = int(cols[len(cols) // 2]) if cols.size else int(bed.ix0)
    x, y = grid.cell_to_world(probe, ix)
    parts = footprint(tables.robot, grid.resolution, heading_angle(hb))
    bad = violation_cells(grid, *parts, probe, ix)
    why = f"{describe_cells(grid, bad)}; {what_would_pass(bad)}" if bad else ""
    reach = "no valid state over the bed" if front is None else f"valid states reach only y = {front:.2f} m"
    if front is None:
        left, right = layout.furrows_beside(bed)
        gauge = tables.robot.width_m - tables.robot.track_width_m
        pitch = right.x_centre - left.x_centre  # type: ignore[union-attr]
        reach += f" (the robot's track gauge is {gauge:.2f} m, its furrows' centres {pitch:.2f} m apart)"
    return (
        f"bed {bed.index}: {reach} of the bed ending at {bed_end:.2f} m (asked: within {end_tolerance_m} m); "
        f"next, centred at ({float(x):.2f}, {float(y):.2f}): {why or 'no valid heading'}"
    )


def _check_poses_inside(task: Task, grid: SemanticGridMap) -> None:
    """A pose of the task outside the map is a mistake in the task (or the wrong map): say which."""
    x0, x1, y0, y1 = grid.extent
    named = [("start", task.start), ("end", task.end)]
    named += [(f"goals[{k}]", g.pose) for k, g in enumerate(task.goals)]
    for where, pose in named:
        if isinstance(pose, Pose) and not (x0 <= pose.x <= x1 and y0 <= pose.y <= y1):
            raise TaskError(
                f"{task.source}: {where}: pose ({pose.x:g}, {pose.y:g}) lies outside the map "
                f"(x {x0:.2f}..{x1:.2f} m, y {y0:.2f}..{y1:.2f} m)"
            )


def task_legs(
    task: Task,
    tables: ConstraintTables,
    *,
    grid: SemanticGridMap,
    layout: DetectedLayout | None,
    bed_motion: str,
    end_tolerance_m: float = BED_END_TOLERANCE_M,
) -> list[Leg]:
    """The legs of a task: one per pose goal, two per worked bed, one to the end.

    ``bed_motion``: ``lattice`` works a bed on SC-A*'s headings (goal regions at its far end and
    back on the path); ``row`` drives it along its fitted rows (``planning.rows``)."""
    if bed_motion not in BED_MOTIONS:
        raise ValueError(f"bed_motion must be one of {BED_MOTIONS}, got {bed_motion!r}")
    _check_poses_inside(task, grid)
    needs_layout = (
        task.start in ("entrance", "exit")
        or task.end in ("entrance", "exit")
        or any(g.bed is not None for g in task.goals)
    )
    if needs_layout and layout is None:
        raise TaskError(
            "this task names beds or the entrance/exit, but no greenhouse layout was found on the map"
        )

    def place(p: str | Pose) -> Pose:
        if isinstance(p, Pose):
            return p
        return _end_of_path(tables, grid, layout, task.exit if p == "exit" else task.entrance, p == "exit")

    legs: list[Leg] = []
    here = place(task.start)
    for goal in task.goals:
        if goal.pose is not None:
            legs.append(Leg(f"pose ({goal.pose.x:.2f}, {goal.pose.y:.2f})", here, goal.pose))
            here = goal.pose
            continue
        try:
            bed = layout.bed(goal.bed)  # type: ignore[union-attr]
            if bed_motion == "row" and goal.operate:
                entries = entry_cells(tables, grid, layout, bed=bed)
                far, entry = row_drives(tables, grid, layout, bed=bed, entries=entries,
                                        hb=bed_heading(layout), end_tolerance_m=end_tolerance_m)
            else:
                far, entry = bed_goals(tables, grid, layout, bed=bed, end_tolerance_m=end_tolerance_m)
        except (KeyError, TaskError, RowError) as err:
            # The robot stays where it is and the task goes on with the next goal.
            legs.append(Leg(f"bed {goal.bed}", here, None, error=f"goal invalid: {err.args[0]}"))
            continue
        if goal.operate:
            legs.append(Leg(f"bed {bed.index}: up to the far end", here, far))
            legs.append(Leg(f"bed {bed.index}: back to the path", far.pose, entry))
        else:
            legs.append(Leg(f"bed {bed.index}: to its entry", here, entry))
        here = entry.pose
    if task.end is not None:
        legs.append(
            Leg(f"to the {task.end if isinstance(task.end, str) else 'end pose'}", here, place(task.end))
        )
    return legs
