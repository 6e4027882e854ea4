"""A binary min-heap for the compiled searches: entries ``(f, h, state)`` in parallel arrays.

Order is lexicographic: lower f first, then lower h (the deeper state, which keeps A* from
widening across plateaus of equal f), then the lower state index, so ties are broken
deterministically. Stale entries are left in the heap (no decrease-key) and skipped on pop.
"""

from __future__ import annotations

import numba as nb
import numpy as np


@nb.njit(cache=True, inline="always")
def _less(fa: float, ha: float, sa: int, fb: float, hb: float, sb: int) -> bool:
    if fa != fb:
        return fa < fb
    if ha != hb:
        return ha < hb
    return sa < sb


@nb.njit(cache=True)
def heap_new(capacity: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return np.empty(capacity, np.float64), np.empty(capacity, np.float64), np.empty(capacity, np.int64)


@nb.njit(cache=True, inline="always")
def heap_push(
    f: np.ndarray, h: np.ndarray, s: np.ndarray, size: int, fv: float, hv: float, sv: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """Push one entry; returns the (possibly grown) arrays and the new size."""
    if size == f.shape[0]:
        nf, nh, ns = heap_new(2 * size + 16)
        nf[:size] = f[:size]
        nh[:size] = h[:size]
        ns[:size] = s[:size]
        f, h, s = nf, nh, ns
    i = size
    while i > 0:
        p = (i - 1) >> 1
        if not _less(fv, hv, sv, f[p], h[p], s[p]):
            break
        f[i], h[i], s[i] = f[p], h[p], s[p]
        i = p
    f[i], h[i], s[i] = fv, hv, sv
    return f, h, s, size + 1


@nb.njit(cache=True, inline="always")
def heap_pop(f: np.ndarray, h: np.ndarray, s: np.ndarray, size: int) -> tuple[int, int]:
    """Remove the smallest entry; returns its state and the new size (size must be > 0)."""
    top = s[0]
    size -= 1
    fv, hv, sv = f[size], h[size], s[size]
    i = 0
    while True:
        c = 2 * i + 1
        if c >= size:
            break
        if c + 1 < size and _less(f[c + 1], h[c + 1], s[c + 1], f[c], h[c], s[c]):
            c += 1
        if not _less(f[c], h[c], s[c], fv, hv, sv):
            break
        f[i], h[i], s[i] = f[c], h[c], s[c]
        i = c
    if size > 0:
        f[i], h[i], s[i] = fv, hv, sv
    return top, size
