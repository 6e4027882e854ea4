"""Landmark lower bounds (ALT) for SC-A*: exact distances on a relaxed state graph, once per map.

The relaxed graph merges each heading ``h`` with ``h + 4`` (the same line of motion: backing up
costs at least as much as driving forward) into an axis class ``a = h mod 4``: a node per cell
and class where one of the two headings satisfies Theta. Edges: a move between 8-neighbours
along the class' direction when one of its headings is valid at both cells, a turn between
classes ``a`` and ``a + 1`` of a cell where one of the two turns (``h`` to ``h + 1``, ``h + 4`` to
``h + 5``) is allowed, and a lateral shift, both ways. Weights are integers no larger than the
real action's cost, in units of ``step * resolution / AXIS_UNITS``: ``AXIS_UNITS`` for an axis
move, ``DIAGONAL_UNITS`` (``< sqrt(2) * AXIS_UNITS``) for a diagonal one, ``floor(sqrt(K^2 + 1)
* AXIS_UNITS)`` for a shift, ``turn_units`` for a turn; the edge cost counts 0. Every path of the
robot maps onto a walk of the relaxed graph that costs no more, so the relaxed distance ``d`` is
a lower bound of the plan's cost, and for a landmark ``L`` the triangle inequality gives
``cost(s, goal) >= |d(L, s) - d(L, goal)|``: admissible and, since it changes by at most an
edge's weight along an edge, consistent. Distances are integers, so the bound has no rounding of
its own. Counting the turns matters: without them the bound misses the turns of a long leg, and
on wide paved paths the search then expands every heading of every cell within that gap.

Landmarks are picked farthest first (each the cell farthest from those picked so far, starting
from a cell where the robot may turn), which puts them at the ends of the map's corridors, where
the bound is tight for legs that drive away from or towards them.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from planning.heap import heap_new, heap_pop, heap_push
from planning.primitives import AXIS_HEADINGS, MOVE_DX, MOVE_DY, SHIFTS, shift_offsets

AXIS_UNITS = 99
DIAGONAL_UNITS = 140  # 140 / 99 = 1.41414 < sqrt(2)
UNREACHED = np.uint32(0xFFFFFFFF)


def shift_units(shift_cells: int) -> int:
    """Relaxed weight of a lateral shift: its length rounded down (its small turns count 0)."""
    return math.floor(math.sqrt(shift_cells * shift_cells + 1.0) * AXIS_UNITS)


def turn_units(turn: float, unit: float) -> int:
    """Relaxed weight of a 45-degree turn costing ``turn``: the most units of ``unit`` not above it."""
    w = math.floor(turn / unit)
    while w > 0 and w * unit > turn:
        w -= 1
    return w


@nb.njit(cache=True)
def relaxed_distances(
    state_ok: np.ndarray,
    turn_ok: np.ndarray,
    shift_ok: np.ndarray,
    shift_moves: np.ndarray,
    shift_w: int,
    turn_w: int,
    source: int,
    dist: np.ndarray,
) -> bool:
    """Dijkstra on the relaxed graph from every class of cell ``source`` (``iy * nx + ix``) into
    ``dist[iy, ix, a]`` (uint32 units, ``UNREACHED`` where unreachable). The tables are laid out
    ``(iy, ix, h[, k])``; ``shift_moves[h, k]`` is shift ``k``'s ``(dy, dx)`` from axis heading
    ``h`` (unused when ``shift_w`` is 0). False when a distance did not fit uint32."""
    ny, nx, _ = state_ok.shape
    dist[:] = UNREACHED
    heap = heap_new(1024)  # entries (distance, 0, node), node = cell * 4 + class
    size = 0
    sy, sx = source // nx, source % nx
    for a in range(4):
        if state_ok[sy, sx, a] or state_ok[sy, sx, a + 4]:
            dist[sy, sx, a] = 0
            heap, size = heap_push(heap, size, 0.0, 0.0, source * 4 + a)
    while size > 0:
        d = np.int64(heap[0, 0])  # integers below 2^32: exact as float64
        node, size = heap_pop(heap, size)
        c, a = node >> 2, node & 3
        iy = c // nx
        ix = c - iy * nx
        if d > dist[iy, ix, a]:
            continue  # a stale entry: the node was reached cheaper
        n_shifts = 4 * shift_ok.shape[3] if shift_w and a % 2 == 0 else 0  # 2 headings, 2 ways
        for m in range(4 + n_shifts):
            b = a
            if m < 2:  # a move along the class' direction, forward or backward
                sign = 1 - 2 * m
                yy = iy + sign * MOVE_DY[a]
                xx = ix + sign * MOVE_DX[a]
                if yy < 0 or yy >= ny or xx < 0 or xx >= nx:
                    continue
                if not (state_ok[iy, ix, a] and state_ok[yy, xx, a]) and not (
                    state_ok[iy, ix, a + 4] and state_ok[yy, xx, a + 4]
                ):
                    continue
                dn = d + (DIAGONAL_UNITS if a % 2 else AXIS_UNITS)
            elif m < 4:  # a turn to the next class (a + 1) or the previous one (a - 1)
                b = (a + 1) % 4 if m == 2 else (a + 3) % 4
                low = a if m == 2 else b  # turn_ok[low] covers low <-> low + 1
                if not (turn_ok[iy, ix, low] or turn_ok[iy, ix, low + 4]):
                    continue
                yy, xx = iy, ix
                dn = d + turn_w
            else:  # a shift that starts here or one that ends here, from axis heading a or a + 4
                j = m - 4
                way, j = j % 2, j // 2
                h, k = a + 4 * (j // shift_ok.shape[3]), j % shift_ok.shape[3]
                sign = 1 if way == 0 else -1
                yy = iy + sign * shift_moves[h, k, 0]
                xx = ix + sign * shift_moves[h, k, 1]
                if yy < 0 or yy >= ny or xx < 0 or xx >= nx:
                    continue
                if not (shift_ok[iy, ix, h, k] if way == 0 else shift_ok[yy, xx, h, k]):
                    continue
                dn = d + shift_w
            if dn >= UNREACHED:  # before comparing: a sum past uint32 must not pass as unreachable
                return False
            if dn < dist[yy, xx, b]:
                dist[yy, xx, b] = dn
                heap, size = heap_push(heap, size, float(dn), 0.0, (yy * nx + xx) * 4 + b)
    return True


@nb.njit(cache=True)
def _farthest(nearest: np.ndarray) -> int:
    """The cell with the largest finite distance (the first such; -1 if none is reached)."""
    best, at = -1, -1
    for c in range(nearest.shape[0]):
        v = np.int64(nearest[c])
        if v != UNREACHED and v > best:
            best, at = v, c
    return at


@nb.njit(cache=True)
def _nearest_update(nearest: np.ndarray, dist: np.ndarray, first: bool) -> None:
    """``nearest[cell]``: the least distance over the cell's classes and the landmarks so far."""
    ny, nx, _ = dist.shape
    for iy in range(ny):
        for ix in range(nx):
            v = min(dist[iy, ix, 0], dist[iy, ix, 1], dist[iy, ix, 2], dist[iy, ix, 3])
            c = iy * nx + ix
            nearest[c] = v if first else min(nearest[c], v)


def _shift_moves(shift_cells: int) -> np.ndarray:
    moves = np.zeros((8, len(SHIFTS), 2), np.int64)
    if shift_cells:
        for h in AXIS_HEADINGS:
            for k, action in enumerate(SHIFTS):
                moves[h, k] = shift_offsets(h, action, shift_cells)[-1]
    return moves


def landmark_table(
    state_ok: np.ndarray, turn_ok: np.ndarray, shift_ok: np.ndarray, shift_cells: int, turn_w: int, count: int
) -> np.ndarray:
    """``(ny, nx, count, 4)`` uint32 relaxed distances (per cell and axis class) from ``count``
    landmarks picked farthest first, ``UNREACHED`` where a node cannot be reached; a turn weighs
    ``turn_w`` units (``turn_units``). Tables laid out ``(iy, ix, h[, k])``.

    Raises ValueError where a distance does not fit uint32. A shortest walk visits a node at most
    once, so without shifts no distance exceeds ``(4 * cells - 1) * max(DIAGONAL_UNITS, turn_w)``.
    """
    ny, nx, _ = state_ok.shape
    out = np.full((ny, nx, count, 4), UNREACHED, np.uint32)
    valid = np.flatnonzero(state_ok.reshape(ny * nx, -1).any(1)) if count else []
    if len(valid) == 0:
        return out
    shift_w = shift_units(shift_cells) if shift_cells else 0
    args = (state_ok, turn_ok, shift_ok, _shift_moves(shift_cells), shift_w, int(turn_w))
    nearest = np.empty(ny * nx, np.uint32)
    # the first landmark: the cell farthest from the first cell where the robot may turn (else the
    # first valid one): all its classes meet there, so its part of the map is the open one, not a
    # short run it cannot leave; that search writes where the first landmark's will
    turnable = np.flatnonzero(turn_ok.reshape(ny * nx, -1).any(1))
    source = int(turnable[0] if len(turnable) else valid[0])
    for k in range(-1, count):
        dist = out[:, :, max(k, 0)]
        if not relaxed_distances(*args, source, dist):
            raise ValueError(
                f"search.landmarks: relaxed distances on this {ny} x {nx} map exceed uint32; use landmarks 0"
            )
        _nearest_update(nearest, dist, k <= 0)
        source = _farthest(nearest)
    return out


def goal_bounds(table: np.ndarray, iy: np.ndarray, ix: np.ndarray, heading: int) -> np.ndarray:
    """``(count, 2)`` int64: per landmark the least and the greatest distance of the goal cells
    ``(iy, ix)`` (at ``heading``'s class, or any class when ``heading`` is -1) that it reaches;
    ``(-1, -1)`` where it reaches none (the landmark is not used)."""
    values = table[iy, ix].astype(np.int64)  # (cells, count, 4)
    values = values[..., [heading % 4]] if heading >= 0 else values
    values = values.transpose(1, 0, 2).reshape(table.shape[2], values.shape[0] * values.shape[2])
    reached = values != int(UNREACHED)
    big = np.iinfo(np.int64).max
    lo = np.where(reached, values, big).min(1, initial=big)
    hi = np.where(reached, values, -1).max(1, initial=-1)
    lo[~reached.any(1)] = -1
    return np.stack([lo, hi], 1)
