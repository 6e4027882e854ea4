"""Plan files (plan.csv, plan.json) and plain occupancy grids (MovingAI ``.map`` benchmarks).

plan.csv has one row per waypoint: ``x,y,heading,action,leg`` (metres, radians, the action
that reached the waypoint, the leg index). plan.json holds the same waypoints, the task
metrics ``{time_s, length_m, turns, violations, expansions, status, reason, ...}``, the
metrics of each leg, the robot and the planner settings.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from core.classes import GREENHOUSE
from core.gridmap import SemanticGridMap
from core.io import write_json, write_text
from planning.runner import TaskOutcome
from planning.types import GoalRegion, Pose, RowDrive

_FREE, _BLOCKED = "paved_path", "background"


def occupancy_grid(free: np.ndarray, resolution: float = 1.0) -> SemanticGridMap:
    """A plain free/blocked grid as a semantic map: free cells become paved path, blocked background.

    Every planner then treats free cells as drivable for tracks and body alike, so a robot of
    size 0 x 0 is a point robot on the grid.
    """
    free = np.asarray(free, bool)
    classes = np.where(free, GREENHOUSE.id(_FREE), GREENHOUSE.id(_BLOCKED)).astype(np.int8)
    return SemanticGridMap(classes, resolution)


def read_movingai_map(path: str | os.PathLike, resolution: float = 1.0) -> SemanticGridMap:
    """Read a MovingAI grid benchmark ``.map`` ('.' and 'G' passable); file row r becomes map row r."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: map file not found")
    lines = path.read_text().splitlines()
    try:
        start = lines.index("map") + 1
        header = dict(line.split(maxsplit=1) for line in lines[: start - 1])
        height, width = int(header["height"]), int(header["width"])
    except (ValueError, KeyError) as err:
        raise ValueError(f"{path}: not a MovingAI map (header type/height/width/map: {err})") from None
    rows = lines[start : start + height]
    if len(rows) != height or any(len(r) < width for r in rows):
        raise ValueError(f"{path}: expected {height} rows of {width} characters")
    free = np.array([[c in ".G" for c in r[:width]] for r in rows])
    return occupancy_grid(free, resolution)


def read_movingai_scen(path: str | os.PathLike) -> list[dict]:
    """Scenarios of a ``.scen`` file: ``{start: (x, y), goal: (x, y), optimal: length}`` in cells."""
    path = Path(path)
    out = []
    for line_no, line in enumerate(path.read_text().splitlines()[1:], start=2):
        parts = line.split()
        if not parts:
            continue
        if len(parts) < 9:
            raise ValueError(f"{path}:{line_no}: expected 9 fields, got {len(parts)}")
        sx, sy, gx, gy = (int(v) for v in parts[4:8])
        out.append({"start": (sx, sy), "goal": (gx, gy), "optimal": float(parts[8])})
    return out


def plan_rows(outcome: TaskOutcome) -> list[str]:
    lines = ["x,y,heading,action,leg"]
    lines += [f"{w.x:.4f},{w.y:.4f},{w.theta:.6f},{w.action},{k}" for k, w in outcome.waypoints]
    return lines


def _goal_json(goal: Pose | GoalRegion | RowDrive | None) -> list | dict | None:
    """A goal pose as ``[x, y, theta]``; a goal region as its name, box and representative pose;
    a drive along a bed's rows as its name, ends and body angle."""
    if goal is None:
        return None
    if isinstance(goal, RowDrive):
        return {"row_drive": goal.name, "forward": goal.forward, "entry": list(goal.states[0]),
                "far_end": list(goal.states[-1]), "theta": goal.theta, "entry_theta": goal.entry_theta,
                "pose": [goal.pose.x, goal.pose.y, goal.pose.theta]}
    if isinstance(goal, GoalRegion):
        p = goal.pose
        return {"region": goal.name, "rows": [goal.iy0, goal.iy1], "columns": [goal.ix0, goal.ix1],
                "cells": int(goal.cells.sum()), "pose": [p.x, p.y, p.theta]}
    return [goal.x, goal.y, goal.theta]


def write_plan(out_dir: str | os.PathLike, outcome: TaskOutcome, info: dict) -> Path:
    """Write ``plan.csv`` and ``plan.json`` into ``out_dir``; returns the JSON path."""
    out_dir = Path(out_dir)
    write_text(out_dir / "plan.csv", "\n".join(plan_rows(outcome)) + "\n")
    legs = []
    for leg in outcome.legs:
        r = leg.result
        legs.append(
            {
                "name": leg.leg.name,
                "status": r.status,
                "reason": r.reason,
                "time_s": r.time_s,
                "expansions": r.expansions,
                "cost": None if not r.found else r.cost,
                "goal": _goal_json(leg.leg.goal),
                "on_fallback": leg.on_fallback,
                **{k: v for k, v in leg.metrics.items()},
            }
        )
    data = {
        "planner": outcome.planner,
        "metrics": outcome.totals(),
        "legs": legs,
        **info,
        "waypoints": [
            {"x": w.x, "y": w.y, "heading": w.theta, "action": w.action, "leg": k}
            for k, w in outcome.waypoints
        ],
    }
    write_json(out_dir / "plan.json", data)
    return out_dir / "plan.json"
