"""The tracked robot of figure 7 and its footprint rasterized on the map grid.

The robot is a rectangle ``L x W`` (length along the heading) with two tracks of width
``w_t`` along its long sides (eq. 15-16): the body is ``|x_l| <= L/2, |y_l| <= W/2`` in the
robot frame and a track is the part with ``|y_l| >= W/2 - w_t``. Headings come in 8 steps of
45 degrees, counter-clockwise from +x (heading ``h`` points at angle ``h * pi / 4``).

Rasterization rule: the robot centre sits on a cell centre, and a cell lies under a part of the
robot when the cell's centre lies inside that part or on its boundary (a tolerance of 1e-6 m).
The closed boundary is the conservative choice: an edge that falls exactly on a row of cell
centres counts that row. Footprints are cell offsets ``(dy, dx)`` from the centre cell.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

N_HEADINGS = 8
HEADING_STEP = math.pi / 4
_TOL = 1e-6


@dataclass(frozen=True)
class Robot:
    """Rectangle ``length_m x width_m`` with tracks ``track_width_m`` wide on both long sides."""

    length_m: float = 0.8
    width_m: float = 0.6
    track_width_m: float = 0.15

    def __post_init__(self) -> None:
        if not (self.length_m >= 0 and self.width_m >= 0 and self.track_width_m >= 0):
            raise ValueError(f"robot sizes must be non-negative, got {self}")
        if 2 * self.track_width_m > self.width_m + 1e-12:
            raise ValueError(
                f"two tracks of {self.track_width_m} m do not fit in a {self.width_m} m wide robot"
            )

    @property
    def half_diagonal_m(self) -> float:
        return math.hypot(self.length_m / 2, self.width_m / 2)


def heading_angle(h: int) -> float:
    """Angle in radians of discrete heading ``h`` (0..7)."""
    return (h % N_HEADINGS) * HEADING_STEP


def wrap_angle(angle: float) -> float:
    """An angle in radians wrapped into ``[-pi, pi)``."""
    return (angle + math.pi) % (2 * math.pi) - math.pi


def heading_index(theta: float) -> int:
    """Nearest discrete heading of an angle in radians."""
    return int(round(theta / HEADING_STEP)) % N_HEADINGS


def _offset_grid(robot: Robot, resolution: float) -> tuple[np.ndarray, np.ndarray]:
    reach = int(math.ceil(robot.half_diagonal_m / resolution)) + 1
    d = np.arange(-reach, reach + 1)
    dy, dx = np.meshgrid(d, d, indexing="ij")
    return dy.ravel(), dx.ravel()


def _parts_at(
    robot: Robot, resolution: float, theta: float, dy: np.ndarray, dx: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Masks over ``(dy, dx)``: cell centre under a track, cell centre under the body."""
    px, py = dx * resolution, dy * resolution
    c, s = math.cos(theta), math.sin(theta)
    # Inverse of eq. (14): world offset -> robot frame.
    xl = c * px + s * py
    yl = -s * px + c * py
    body = (np.abs(xl) <= robot.length_m / 2 + _TOL) & (np.abs(yl) <= robot.width_m / 2 + _TOL)
    track = body & (np.abs(yl) >= robot.width_m / 2 - robot.track_width_m - _TOL)
    return track, body


@lru_cache(maxsize=256)
def _footprint_cached(robot: Robot, resolution: float, theta: float) -> tuple[np.ndarray, np.ndarray]:
    dy, dx = _offset_grid(robot, resolution)
    track, body = _parts_at(robot, resolution, theta, dy, dx)
    return np.stack([dy[track], dx[track]], 1), np.stack([dy[body], dx[body]], 1)


def footprint(robot: Robot, resolution: float, theta: float) -> tuple[np.ndarray, np.ndarray]:
    """Cell offsets ``(dy, dx)`` under the tracks and under the whole body at angle ``theta``.

    The body offsets include the track offsets (eq. 15 covers the whole rectangle).
    """
    return _footprint_cached(robot, float(resolution), round(float(theta), 9))


def swept_footprint(robot: Robot, resolution: float, h: int) -> tuple[np.ndarray, np.ndarray]:
    """Cells swept by the tracks and by the body turning in place between headings ``h`` and ``h + 1``."""
    return swept_between(robot, resolution, heading_angle(h), heading_angle(h) + HEADING_STEP)


def swept_between(
    robot: Robot, resolution: float, theta0: float, theta1: float
) -> tuple[np.ndarray, np.ndarray]:
    """Cells swept by the tracks and by the body turning in place from ``theta0`` to ``theta1``.

    The turn is sampled at angles so close that the outermost corner moves at most 1/8 cell
    between samples; the union of the sampled footprints is the swept area (the same both ways).
    """
    return _swept_cached(robot, float(resolution), round(float(theta0), 9), round(float(theta1), 9))


@lru_cache(maxsize=256)
def _swept_cached(
    robot: Robot, resolution: float, theta0: float, theta1: float
) -> tuple[np.ndarray, np.ndarray]:
    dy, dx = _offset_grid(robot, resolution)
    steps = max(2, int(math.ceil(abs(theta1 - theta0) * robot.half_diagonal_m / (resolution / 8))) + 1)
    track = np.zeros(dy.shape, bool)
    body = np.zeros(dy.shape, bool)
    for theta in np.linspace(theta0, theta1, steps):
        t, b = _parts_at(robot, resolution, float(theta), dy, dx)
        track |= t
        body |= b
    return np.stack([dy[track], dx[track]], 1), np.stack([dy[body], dx[body]], 1)


def runs(offsets: np.ndarray) -> np.ndarray:
    """Offsets as horizontal runs ``(dy, dx_first, dx_last)``, one row per maximal run."""
    if len(offsets) == 0:
        return np.zeros((0, 3), np.int64)
    order = np.lexsort((offsets[:, 1], offsets[:, 0]))
    o = offsets[order]
    breaks = np.nonzero((np.diff(o[:, 0]) != 0) | (np.diff(o[:, 1]) != 1))[0] + 1
    starts = np.concatenate([[0], breaks])
    ends = np.concatenate([breaks - 1, [len(o) - 1]])
    return np.stack([o[starts, 0], o[starts, 1], o[ends, 1]], 1).astype(np.int64)


def difference(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Offsets of ``a`` that are not in ``b``."""
    if len(a) == 0 or len(b) == 0:
        return a
    # one integer per offset (|offset| < 2**20 on any sensible footprint), then a sorted membership test
    key = lambda o: o[:, 0].astype(np.int64) * (1 << 21) + o[:, 1]  # noqa: E731
    return a[~np.isin(key(a), key(b))]
