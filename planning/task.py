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

from core.gridmap import SemanticGridMap
from planning.constraint import ConstraintTables, describe, violations_of
from planning.greenhouse import Layout, Strip
from planning.robot import N_HEADINGS, footprint, heading_angle
from planning.types import Pose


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
    """One search: ``start`` to ``goal``; ``error`` says why no goal state exists (then not planned)."""

    name: str
    start: Pose
    goal: Pose | None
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
    """Read a task YAML file."""
    path = Path(path)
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
    layout: Layout,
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


def _run_end(ok: np.ndarray, r: int, step: int) -> int:
    """Last index of the run of True values in ``ok`` that starts at ``r`` and moves by ``step``."""
    while 0 <= r + step < len(ok) and ok[r + step]:
        r += step
    return r


def bed_states(
    tables: ConstraintTables, grid: SemanticGridMap, layout: Layout, bed: Strip, end_tolerance_m: float
) -> tuple[Pose, Pose]:
    """``(entry on the path facing the bed, far end of the bed)`` for working ``bed``.

    Among the columns near the bed, the robot drives straight from a path row where it can turn
    into the bed heading; the column reaching farthest wins (ties: closest to the middle between
    the two furrows). The far end must come within ``end_tolerance_m`` of the bed's end.
    """
    left, right = layout.furrows_beside(bed)
    if left is None or right is None:
        raise TaskError(
            f"bed {bed.index}: a furrow is missing on its {'low' if left is None else 'high'}-x side, "
            "so the tracks cannot straddle it"
        )
    step = layout.beds_towards_y
    hb = 2 if step > 0 else 6
    centre = (left.x_centre + right.x_centre) / 2
    rows = range(layout.path_iy0, layout.path_iy1 + 1)
    best: tuple | None = None
    for ix in range(left.ix0, right.ix1 + 1):
        ok = tables.state_ok[hb, :, ix]
        can_turn = tables.turn_ok[hb, :, ix] | tables.turn_ok[(hb - 1) % N_HEADINGS, :, ix]
        for r in rows:
            if ok[r] and can_turn[r]:
                far = _run_end(ok, r, step)
                x, _ = grid.cell_to_world(0, ix)
                key = (
                    abs(far - r),
                    -abs(float(x) - centre),
                    -abs(r - (layout.path_iy0 + layout.path_iy1) / 2),
                )
                if best is None or key > best[0]:
                    best = (key, ix, r, far)
    if best is None:
        iy = (layout.path_iy1 + 1) if step > 0 else layout.path_iy0 - 1
        mid_x = int(round((centre - grid.origin[0]) / grid.resolution - 0.5))
        probe = int(np.clip(iy + step * int(round(1.0 / grid.resolution)), 0, grid.shape[0] - 1))
        why = describe(
            violations_of(grid, *footprint(tables.robot, grid.resolution, heading_angle(hb)), probe, mid_x)
        )
        raise TaskError(
            f"bed {bed.index}: no column lets the robot turn on the path and drive into the bed "
            f"(1 m into the bed at its centre line: {why or 'no violation, but no turning spot'})"
        )
    _, ix, r, far = best
    entry_x, entry_y = grid.cell_to_world(r, ix)
    _, far_y = grid.cell_to_world(far, ix)
    front = float(far_y) + step * tables.robot.length_m / 2
    bed_end = bed.y_max if step > 0 else bed.y_min
    if step * (bed_end - front) > end_tolerance_m:
        why = describe(
            violations_of(grid, *footprint(tables.robot, grid.resolution, heading_angle(hb)), far + step, ix)
        )
        raise TaskError(
            f"bed {bed.index}: the robot can drive only to y = {front:.2f} m of the bed ending at "
            f"{bed_end:.2f} m (next state: {why})"
        )
    theta = heading_angle(hb)
    return Pose(float(entry_x), float(entry_y), theta), Pose(float(entry_x), float(far_y), theta)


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
    grid: SemanticGridMap,
    layout: Layout | None,
    end_tolerance_m: float = 0.5,
) -> list[Leg]:
    """The legs of a task: one per pose goal, two per worked bed, one to the end."""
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
            entry, far = bed_states(tables, grid, layout, bed, end_tolerance_m)
        except (KeyError, TaskError) as err:
            # The robot stays where it is and the task goes on with the next goal.
            legs.append(Leg(f"bed {goal.bed}", here, None, error=f"goal invalid: {err.args[0]}"))
            continue
        if goal.operate:
            legs.append(Leg(f"bed {bed.index}: up to the far end", here, far))
            legs.append(Leg(f"bed {bed.index}: back to the path", far, entry))
        else:
            legs.append(Leg(f"bed {bed.index}: to its entry", here, entry))
        here = entry
    if task.end is not None:
        legs.append(
            Leg(f"to the {task.end if isinstance(task.end, str) else 'end pose'}", here, place(task.end))
        )
    return legs
