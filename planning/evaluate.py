"""The one evaluator of every planner's path: length, turns and violations of Theta.

A path is a list of waypoints ``(x, y, theta, action)``. Each waypoint is a state of the robot;
segments longer than one cell (RRT) are filled with states one cell apart carrying the
segment's heading. A state violates when Theta (eq. 17) fails for the footprint at its exact
angle, checked cell by cell (for the 8 discrete headings this is the same footprint the
planner's tables use). Consecutive waypoints at one place with different headings are a turn
in place; its swept area is checked by the same rule and counted separately as
``turn_violations``. ``turns`` counts turning episodes (a run of consecutive 45-degree turns
is one turn), ``turn_angle_deg`` the total rotation.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from core.gridmap import SemanticGridMap
from planning.constraint import describe, pose_violations
from planning.constraint import turn_violations as turn_violations_at
from planning.robot import Robot, wrap_angle
from planning.types import Waypoint

_SAME_PLACE = 1e-9


def waypoints_in_frame(waypoints: Sequence[Waypoint], T_target_source: np.ndarray) -> list[Waypoint]:
    """``waypoints`` carried by the rigid motion ``T_target_source`` (4x4; the plane z = 0 into the
    target's, its turn about the vertical added to each heading): a path planned on one map of the
    ground, judged on another map of it in another frame (a built map's path on the true raster)."""
    T = np.asarray(T_target_source, float)
    turn = math.atan2(T[1, 0], T[0, 0])
    out = []
    for w in waypoints:
        x = T[0, 0] * w.x + T[0, 1] * w.y + T[0, 3]
        y = T[1, 0] * w.x + T[1, 1] * w.y + T[1, 3]
        out.append(replace(w, x=float(x), y=float(y), theta=wrap_angle(w.theta + turn)))
    return out


def _states(waypoints: Sequence[Waypoint], resolution: float) -> list[tuple[float, float, float]]:
    """Waypoints plus states one cell apart inside longer segments."""
    out: list[tuple[float, float, float]] = []
    for k, w in enumerate(waypoints):
        if k > 0:
            p = waypoints[k - 1]
            dist = math.hypot(w.x - p.x, w.y - p.y)
            n = int(math.ceil(dist / resolution - 1e-9)) if dist > 1.5 * resolution else 1
            for i in range(1, n):
                t = i / n
                out.append((p.x + t * (w.x - p.x), p.y + t * (w.y - p.y), w.theta))
        out.append((w.x, w.y, w.theta))
    return out


def evaluate_path(
    grid: SemanticGridMap,
    robot: Robot,
    waypoints: Sequence[Waypoint],
    *,
    check_turn_sweep: bool = True,
    max_details: int = 20,
) -> dict:
    """Metrics of a path: ``length_m, turns, turn_angle_deg, violations, turn_violations``.

    ``violation_details`` lists the first ``max_details`` violating states with their cells.
    """
    res = grid.resolution
    length = sum(math.hypot(b.x - a.x, b.y - a.y) for a, b in zip(waypoints, waypoints[1:]))
    violations, details = 0, []
    for x, y, theta in _states(waypoints, res):
        bad = pose_violations(grid, robot, x, y, theta)
        if bad:
            violations += 1
            if len(details) < max_details:
                details.append({"x": x, "y": y, "theta": theta, "cells": describe(bad)})
    turns, turn_angle, turn_violations, turning = 0, 0.0, 0, False
    for a, b in zip(waypoints, waypoints[1:]):
        rotation = wrap_angle(b.theta - a.theta)
        in_place = math.hypot(b.x - a.x, b.y - a.y) < _SAME_PLACE and abs(rotation) > 1e-9
        if in_place:
            turns += 0 if turning else 1
            turn_angle += abs(rotation)
            if check_turn_sweep and turn_violations_at(grid, robot, a.x, a.y, a.theta, a.theta + rotation):
                turn_violations += 1
        turning = in_place
    return {
        "length_m": float(length),
        "turns": turns,
        "turn_angle_deg": float(np.degrees(turn_angle)),
        "violations": violations,
        "turn_violations": turn_violations,
        "states": len(waypoints),
        "violation_details": details,
    }
