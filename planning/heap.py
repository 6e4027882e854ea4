"""A 4-ary min-heap for the compiled searches: entries ``(f, h, state)`` as rows of one array.

Order is lexicographic: lower f first, then lower h (the deeper state, which keeps A* from
widening across plateaus of equal f), then the lower state index, so ties are broken
deterministically and the order of pops does not depend on the heap's shape. Stale entries are
left in the heap (no decrease-key) and skipped on pop. One row holds an entry (the state as a
float64, exact below 2^53) and four children sit side by side, so a level costs one or two
cache lines, and a 4-ary heap has half the levels of a binary one.
"""

from __future__ import annotations

import numba as nb
import numpy as np


@nb.njit(cache=True, inline="always")
def _less(heap: np.ndarray, i: int, f: float, h: float, s: float) -> bool:
    """Entry ``i`` comes before ``(f, h, s)``."""
    if heap[i, 0] != f:
        return heap[i, 0] < f
    if heap[i, 1] != h:
        return heap[i, 1] < h
    return heap[i, 2] < s


@nb.njit(cache=True)
def heap_new(capacity: int) -> np.ndarray:
    return np.empty((capacity, 3), np.float64)


@nb.njit(cache=True, inline="always")
def heap_push(heap: np.ndarray, size: int, fv: float, hv: float, sv: int) -> tuple[np.ndarray, int]:
    """Push one entry; returns the (possibly grown) heap and the new size."""
    if size == heap.shape[0]:
        grown = heap_new(2 * size + 16)
        grown[:size] = heap[:size]
        heap = grown
    s = float(sv)
    i = size
    while i > 0:
        p = (i - 1) >> 2
        if _less(heap, p, fv, hv, s):
            break
        heap[i, 0], heap[i, 1], heap[i, 2] = heap[p, 0], heap[p, 1], heap[p, 2]
        i = p
    heap[i, 0], heap[i, 1], heap[i, 2] = fv, hv, s
    return heap, size + 1


@nb.njit(cache=True, inline="always")
def heap_pop(heap: np.ndarray, size: int) -> tuple[int, int]:
    """Remove the smallest entry; returns its state and the new size (size must be > 0)."""
    top = int(heap[0, 2])
    size -= 1
    fv, hv, sv = heap[size, 0], heap[size, 1], heap[size, 2]
    i = 0
    while True:
        c = 4 * i + 1
        if c >= size:
            break
        best = c
        for k in range(c + 1, min(c + 4, size)):
            if _less(heap, k, heap[best, 0], heap[best, 1], heap[best, 2]):
                best = k
        if not _less(heap, best, fv, hv, sv):
            break
        heap[i, 0], heap[i, 1], heap[i, 2] = heap[best, 0], heap[best, 1], heap[best, 2]
        i = best
    if size > 0:
        heap[i, 0], heap[i, 1], heap[i, 2] = fv, hv, sv
    return top, size
