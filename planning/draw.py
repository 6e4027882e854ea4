"""Pictures of plans: the map in its palette, the path per leg, the robot drawn at intervals."""

from __future__ import annotations

import math
import os
from pathlib import Path

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.patches import Polygon  # noqa: E402

from core.gridmap import SemanticGridMap  # noqa: E402
from core.io import save_png  # noqa: E402
from planning.cleanup import layer_overlay  # noqa: E402
from planning.robot import Robot  # noqa: E402
from planning.runner import TaskOutcome  # noqa: E402


def _rectangle(x: float, y: float, theta: float, x0: float, x1: float, y0: float, y1: float) -> list:
    """Corners of the robot-frame box ``[x0, x1] x [y0, y1]`` placed at pose ``(x, y, theta)`` (eq. 14)."""
    c, s = math.cos(theta), math.sin(theta)
    return [(x + c * a - s * b, y + s * a + c * b) for a, b in ((x0, y0), (x1, y0), (x1, y1), (x0, y1))]


def draw_robot(ax: plt.Axes, robot: Robot, x: float, y: float, theta: float, colour: str) -> None:
    """Body outline and both tracks filled."""
    hl, hw, t = robot.length_m / 2, robot.width_m / 2, robot.track_width_m
    ax.add_patch(Polygon(_rectangle(x, y, theta, -hl, hl, -hw, hw), fill=False, ec=colour, lw=0.6))
    for y0, y1 in ((hw - t, hw), (-hw, -hw + t)):
        ax.add_patch(Polygon(_rectangle(x, y, theta, -hl, hl, y0, y1), fc=colour, ec="none", alpha=0.6))


def draw_plans(
    grid: SemanticGridMap,
    robot: Robot,
    outcomes: list[TaskOutcome],
    *,
    path: str | os.PathLike,
    footprint_every_m: float | None = None,
    title: str = "",
    cleanup_layer: np.ndarray | None = None,
) -> Path:
    """One panel per planner: map, path coloured by leg, footprint every ``footprint_every_m`` metres,
    and the cells a cleanup step edited (``planning.cleanup``) in their edit's colour."""
    x0, x1, y0, y1 = grid.extent
    if footprint_every_m is None:
        footprint_every_m = max(x1 - x0, y1 - y0) / 12
    aspect = (y1 - y0) / max(x1 - x0, 1e-9)
    width = 12.0
    fig, axes = plt.subplots(
        len(outcomes), 1, figsize=(width, max(2.5, width * aspect) * len(outcomes) + 0.6), squeeze=False
    )
    cmap = plt.get_cmap("tab10")
    for ax, outcome in zip(axes[:, 0], outcomes):
        ax.imshow(grid.to_rgb(), extent=(x0, x1, y0, y1), interpolation="nearest")
        if cleanup_layer is not None:
            ax.imshow(layer_overlay(cleanup_layer), extent=(x0, x1, y0, y1), interpolation="nearest")
        travelled, next_mark = 0.0, 0.0
        for k, leg in enumerate(outcome.legs):
            wps = leg.result.waypoints
            if not wps:
                continue
            colour = cmap(k % 10)
            ax.plot([w.x for w in wps], [w.y for w in wps], "-", color=colour, lw=1.2, label=leg.leg.name)
            for a, b in zip(wps, wps[1:] + [wps[-1]]):
                if travelled >= next_mark:
                    draw_robot(ax, robot, a.x, a.y, a.theta, "white")
                    next_mark = travelled + footprint_every_m
                travelled += math.hypot(b.x - a.x, b.y - a.y)
            for d in leg.metrics.get("violation_details", []):
                ax.plot(d["x"], d["y"], "x", color="red", ms=4)
        m = outcome.totals()
        ax.set_title(
            f"{outcome.planner}: {m['status']}, {m['length_m']:.1f} m, {m['turns']} turns, "
            f"{m['violations']} violations, {m['time_s'] * 1000:.1f} ms",
            fontsize=9,
        )
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        if ax.get_legend_handles_labels()[0]:  # no leg planned: nothing to name
            ax.legend(fontsize=6, loc="upper right")
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return save_png(fig, path)
