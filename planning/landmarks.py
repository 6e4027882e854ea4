"""Landmark lower bounds (ALT) for SC-A*: exact distances on a relaxed cell graph, once per map.

The relaxed graph has a node per cell where some heading satisfies Theta and an edge between
8-neighbours when one heading is valid at both cells along that direction (a forward or a
backward move), plus an edge for every lateral shift, both ways. Its weights are integers no
larger than the cheapest real action between the cells, in units of ``step * resolution /
AXIS_UNITS``: ``AXIS_UNITS`` for an axis move, ``DIAGONAL_UNITS`` (``< sqrt(2) * AXIS_UNITS``) for
a diagonal one, ``floor(sqrt(K^2 + 1) * AXIS_UNITS)`` for a shift; turns and the edge cost count
0. Every path of the robot maps onto a walk of the relaxed graph that costs no more, so the
relaxed distance ``d`` is a lower bound of the plan's cost, and for a landmark ``L`` the
triangle inequality gives ``cost(c, goal) >= |d(L, c) - d(L, goal)|``: admissible and, since it
changes by at most an edge's weight along an edge, consistent. Distances are integers, so the
bound has no rounding of its own.

Landmarks are picked farthest first (each the cell farthest from those picked so far), which
puts them at the ends of the map's corridors, where the bound is tight for legs that drive away
from or towards them.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from planning.primitives import AXIS_HEADINGS, MOVE_DX, MOVE_DY, SHIFTS, shift_offsets

AXIS_UNITS = 99
DIAGONAL_UNITS = 140  # 140 / 99 = 1.41414 < sqrt(2)
UNREACHED = np.uint32(0xFFFFFFFF)


def shift_units(shift_cells: int) -> int:
    """Relaxed weight of a lateral shift: its length rounded down (turns count 0)."""
    return math.floor(math.sqrt(shift_cells * shift_cells + 1.0) * AXIS_UNITS)


@nb.njit(cache=True, inline="always")
def _heap_push(heap: np.ndarray, size: int, key: int) -> tuple[np.ndarray, int]:
    """Push ``key`` on the binary min-heap ``heap[:size]`` (grown when full)."""
    if size == heap.shape[0]:
        grown = np.empty(2 * size, np.int64)
        grown[:size] = heap
        heap = grown
    i = size
    while i > 0:
        p = (i - 1) >> 1
        if heap[p] <= key:
            break
        heap[i] = heap[p]
        i = p
    heap[i] = key
    return heap, size + 1


@nb.njit(cache=True, inline="always")
def _heap_pop(heap: np.ndarray, size: int) -> tuple[int, int]:
    top = heap[0]
    size -= 1
    key = heap[size]
    i = 0
    while True:
        c = 2 * i + 1
        if c >= size:
            break
        if c + 1 < size and heap[c + 1] < heap[c]:
            c += 1
        if heap[c] >= key:
            break
        heap[i] = heap[c]
        i = c
    if size > 0:
        heap[i] = key
    return top, size


@nb.njit(cache=True)
def relaxed_distances(
    state_ok: np.ndarray,
    shift_ok: np.ndarray,
    shift_moves: np.ndarray,
    shift_w: int,
    source: int,
    dist: np.ndarray,
    done: np.ndarray,
) -> bool:
    """Dijkstra on the relaxed graph from cell ``source`` (``iy * nx + ix``) into ``dist`` (uint32
    per cell in units, ``UNREACHED`` where unreachable; ``done`` is scratch). ``state_ok`` and
    ``shift_ok`` are laid out ``(iy, ix, h[, k])``; ``shift_moves[h, k]`` is shift ``k``'s
    ``(dy, dx)`` from axis heading ``h`` (unused when ``shift_w`` is 0). False when a distance
    did not fit uint32 (``dist`` is then incomplete)."""
    ny, nx, _ = state_ok.shape
    dist[:] = UNREACHED
    done[:] = False
    bits = 1  # heap key = distance << bits | cell
    while (1 << bits) < ny * nx:
        bits += 1
    mask = (1 << bits) - 1
    heap = np.empty(1024, np.int64)
    dist[source] = 0
    heap[0] = source
    size = 1
    while size > 0:
        key, size = _heap_pop(heap, size)
        c = key & mask
        if done[c]:
            continue
        done[c] = True
        d = key >> bits
        iy = c // nx
        ix = c - iy * nx
        for m in range(8 + (8 * shift_ok.shape[3] if shift_w else 0)):
            if m < 8:
                yy = iy + MOVE_DY[m]
                xx = ix + MOVE_DX[m]
                if yy < 0 or yy >= ny or xx < 0 or xx >= nx:
                    continue
                back = (m + 4) % 8
                if not (state_ok[iy, ix, m] and state_ok[yy, xx, m]) and not (
                    state_ok[iy, ix, back] and state_ok[yy, xx, back]
                ):
                    continue
                dn = d + (DIAGONAL_UNITS if m % 2 else AXIS_UNITS)
            else:  # a shift that starts here or one that ends here, on an axis heading h
                j = m - 8
                way, j = j % 2, j // 2
                h, k = 2 * (j // shift_ok.shape[3]), j % shift_ok.shape[3]
                sign = 1 if way == 0 else -1
                yy = iy + sign * shift_moves[h, k, 0]
                xx = ix + sign * shift_moves[h, k, 1]
                if yy < 0 or yy >= ny or xx < 0 or xx >= nx:
                    continue
                if not (shift_ok[iy, ix, h, k] if way == 0 else shift_ok[yy, xx, h, k]):
                    continue
                dn = d + shift_w
            cn = yy * nx + xx
            if not done[cn] and dn < dist[cn]:
                if dn >= UNREACHED:
                    return False
                dist[cn] = dn
                heap, size = _heap_push(heap, size, (dn << bits) | cn)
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


def _shift_moves(shift_cells: int) -> np.ndarray:
    moves = np.zeros((8, len(SHIFTS), 2), np.int64)
    if shift_cells:
        for h in AXIS_HEADINGS:
            for k, action in enumerate(SHIFTS):
                moves[h, k] = shift_offsets(h, action, shift_cells)[-1]
    return moves


def landmark_table(state_ok: np.ndarray, shift_ok: np.ndarray, shift_cells: int, count: int) -> np.ndarray:
    """``(ny, nx, count)`` uint32 relaxed distances from ``count`` landmarks picked farthest first
    (``UNREACHED`` where a cell cannot be reached); tables laid out ``(iy, ix, h[, k])``.

    Raises ValueError where a distance does not fit uint32. A shortest walk visits a cell at most
    once, so without shifts no distance exceeds ``(cells - 1) * DIAGONAL_UNITS`` (3.0e7 cells fit).
    """
    ny, nx, _ = state_ok.shape
    out = np.full((ny, nx, count), UNREACHED, np.uint32)
    valid = np.flatnonzero(state_ok.reshape(ny * nx, -1).any(1)) if count else []
    if len(valid) == 0:
        return out
    args = (state_ok, shift_ok, _shift_moves(shift_cells), shift_units(shift_cells) if shift_cells else 0)
    dist = np.empty(ny * nx, np.uint32)
    done = np.empty(ny * nx, np.bool_)
    nearest = np.empty(ny * nx, np.uint32)
    # the first landmark: the cell farthest from the first valid cell (in its part of the map)
    source = int(valid[0])
    for k in range(-1, count):
        if not relaxed_distances(*args, source, dist, done):
            raise ValueError(
                f"search.landmarks: relaxed distances on this {ny} x {nx} map exceed uint32; use landmarks 0"
            )
        if k == 0:
            nearest[:] = dist
        elif k > 0:
            np.minimum(nearest, dist, out=nearest)
        if k >= 0:
            out[..., k] = dist.reshape(ny, nx)
        source = _farthest(dist if k < 0 else nearest)
    return out


def goal_bounds(table: np.ndarray, iy: np.ndarray, ix: np.ndarray) -> np.ndarray:
    """``(count, 2)`` int64: per landmark the least and the greatest distance of the goal cells
    ``(iy, ix)`` that it reaches; ``(-1, -1)`` where it reaches none (the landmark is not used)."""
    values = table[iy, ix].astype(np.int64)  # (cells, count)
    reached = values != int(UNREACHED)
    lo = np.where(reached, values, np.iinfo(np.int64).max).min(0, initial=np.iinfo(np.int64).max)
    hi = np.where(reached, values, -1).max(0, initial=-1)
    none = ~reached.any(0)
    lo[none] = -1
    return np.stack([lo, hi], 1)
