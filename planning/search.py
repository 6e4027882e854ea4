"""The compiled SC-A* search (Algorithm 2) over states ``(heading, iy, ix)``.

The search reads the precomputed constraint tables (planning/constraint.py) instead of checking
footprints inside the loop. Per-state arrays (``g``, closed flag, the action that reached the
state) are allocated once per map and reset after each search only where the search wrote,
so legs after the first pay nothing for their size.
"""

from __future__ import annotations

import time

import numba as nb
import numpy as np

from planning.heap import heap_new, heap_pop, heap_push
from planning.heuristics import euclidean
from planning.primitives import BACKWARD, FORWARD, MOVE_DX, MOVE_DY, START, TURN_LEFT

FOUND, EXHAUSTED, OUT_OF_EXPANSIONS, OUT_OF_TIME = 0, 1, 2, 3
_TIME_CHECK_EVERY = 4096


@nb.njit(cache=True)
def _now() -> float:
    with nb.objmode(t="float64"):
        t = time.perf_counter()
    return t


@nb.njit(cache=True)
def _predecessor(s: int, a: int, n: int) -> int:
    """State from which action ``a`` led to state ``s = (iy * n + ix) * 8 + h``."""
    h = s & 7
    cell = s >> 3
    if a == FORWARD:
        return (cell - MOVE_DY[h] * n - MOVE_DX[h]) * 8 + h
    if a == BACKWARD:
        return (cell + MOVE_DY[h] * n + MOVE_DX[h]) * 8 + h
    if a == TURN_LEFT:
        return cell * 8 + (h + 7) % 8
    return cell * 8 + (h + 1) % 8


@nb.njit(cache=True)
def _goal_ahead(state_ok: np.ndarray, iy: int, ix: int, h: int, sign: int, gh: int, gy: int, gx: int) -> bool:
    """The goal lies on the straight run of valid states from ``(iy, ix, h)`` moving by ``sign``."""
    if gh >= 0 and gh != h:
        return False
    ny, nx, _ = state_ok.shape
    while 0 <= iy < ny and 0 <= ix < nx and state_ok[iy, ix, h]:
        if iy == gy and ix == gx:
            return True
        iy += sign * MOVE_DY[h]
        ix += sign * MOVE_DX[h]
    return False


@nb.njit(cache=True)
def dead_ends(state_ok: np.ndarray, turn_ok: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Valid states from which driving on (forward, resp. backward) never meets a state that can turn.

    Laid out ``(iy, ix, h)`` like the tables. Such a run is a cul-de-sac (a bed entered from the
    path, say): a path that enters it can only come back the way it went in, so unless the goal
    lies on it no optimal path enters it, and the search may skip the move (exact pruning).
    """
    ny, nx, _ = state_ok.shape
    dead = np.zeros((2, ny, nx, 8), np.bool_)
    live = np.zeros((ny, nx), np.bool_)
    for d in range(2):
        sign = 1 if d == 0 else -1
        for h in range(8):
            dy, dx = sign * MOVE_DY[h], sign * MOVE_DX[h]
            # visit the next cell along the motion before the cell itself
            for k in range(ny):
                iy = ny - 1 - k if dy > 0 else k
                for j in range(nx):
                    ix = nx - 1 - j if dx > 0 else j
                    if not state_ok[iy, ix, h]:
                        live[iy, ix] = False
                        continue
                    turnable = turn_ok[iy, ix, h] or turn_ok[iy, ix, (h + 7) % 8]
                    y2, x2 = iy + dy, ix + dx
                    ahead = 0 <= y2 < ny and 0 <= x2 < nx and state_ok[y2, x2, h] and live[y2, x2]
                    live[iy, ix] = turnable or ahead
                    dead[d, iy, ix, h] = not live[iy, ix]
    return dead[0], dead[1]


@nb.njit(cache=True)
def sc_astar_kernel(
    state_ok: np.ndarray,
    turn_ok: np.ndarray,
    dead_fwd: np.ndarray,
    dead_bwd: np.ndarray,
    start: np.ndarray,
    goal: np.ndarray,
    step: float,
    reverse: float,
    turn: float,
    resolution: float,
    max_expansions: int,
    time_budget_s: float,
    g: np.ndarray,
    closed: np.ndarray,
    act: np.ndarray,
) -> tuple[int, int, float, np.ndarray, np.ndarray]:
    """A* from ``start`` to ``goal`` (``(h, iy, ix)``; goal heading -1 = any heading).

    ``dead_fwd`` / ``dead_bwd`` (from ``dead_ends``, or all False for the plain Algorithm 2)
    let it skip moves into cul-de-sacs. All tables are laid out ``(iy, ix, h)`` so that the
    states of one cell share a cache line; state ``s = (iy * nx + ix) * 8 + h``. Returns
    ``(status, expansions, cost, path_states, path_actions)``; ``g``, ``closed`` and ``act``
    must come in reset (inf, 0, -1) and are reset again before returning.
    """
    t0 = _now()
    ny, nx, _ = state_ok.shape
    gh, gy, gx = goal[0], goal[1], goal[2]
    s0 = (start[1] * nx + start[2]) * 8 + start[0]
    touched = np.empty(1024, np.int64)
    n_touched = 0
    hf, hh, hs = heap_new(1024)
    size = 0
    g[s0] = 0.0
    act[s0] = START
    touched[0] = s0
    n_touched = 1
    h0 = step * euclidean(start[1], start[2], gy, gx, resolution)
    hf, hh, hs, size = heap_push(hf, hh, hs, size, h0, h0, s0)
    status = EXHAUSTED
    expansions = 0
    goal_state = -1
    while size > 0:
        s, size = heap_pop(hf, hh, hs, size)
        if closed[s]:
            continue
        h = s & 7
        cell = s >> 3
        iy = cell // nx
        ix = cell - iy * nx
        if iy == gy and ix == gx and (gh < 0 or h == gh):
            status = FOUND
            goal_state = s
            break
        if expansions >= max_expansions:
            status = OUT_OF_EXPANSIONS
            break
        if time_budget_s > 0 and expansions % _TIME_CHECK_EVERY == 0 and _now() - t0 > time_budget_s:
            status = OUT_OF_TIME
            break
        closed[s] = 1
        expansions += 1
        gs = g[s]
        for a in range(4):
            if a == FORWARD or a == BACKWARD:
                sign = 1 if a == FORWARD else -1
                yy = iy + sign * MOVE_DY[h]
                xx = ix + sign * MOVE_DX[h]
                if yy < 0 or yy >= ny or xx < 0 or xx >= nx or not state_ok[yy, xx, h]:
                    continue
                # closed first: the way back is the common case and needs no walk along the run
                if closed[(yy * nx + xx) * 8 + h]:
                    continue
                dead = dead_fwd[yy, xx, h] if a == FORWARD else dead_bwd[yy, xx, h]
                if dead and not _goal_ahead(state_ok, yy, xx, h, sign, gh, gy, gx):
                    continue
                hn = h
                length = resolution * (1.4142135623730951 if h % 2 else 1.0)
                c = length * step * (1.0 if a == FORWARD else reverse)
            else:
                yy = iy
                xx = ix
                hn = (h + 1) % 8 if a == TURN_LEFT else (h + 7) % 8
                # turn_ok[k] covers the turn between headings k and k + 1, in either direction.
                if not turn_ok[iy, ix, h if a == TURN_LEFT else hn]:
                    continue
                c = turn
            sn = (yy * nx + xx) * 8 + hn
            if closed[sn]:
                continue
            tentative = gs + c
            if tentative < g[sn]:
                if g[sn] == np.inf:
                    if n_touched == touched.shape[0]:
                        grown = np.empty(2 * n_touched, np.int64)
                        grown[:n_touched] = touched
                        touched = grown
                    touched[n_touched] = sn
                    n_touched += 1
                g[sn] = tentative
                act[sn] = a
                hv = step * euclidean(yy, xx, gy, gx, resolution)
                hf, hh, hs, size = heap_push(hf, hh, hs, size, tentative + hv, hv, sn)
    cost = np.inf
    n_path = 0
    if goal_state >= 0:
        cost = g[goal_state]
        s = goal_state
        n_path = 1
        while act[s] != START:
            s = _predecessor(s, act[s], nx)
            n_path += 1
    path = np.empty(n_path, np.int64)
    actions = np.empty(n_path, np.int8)
    if goal_state >= 0:
        s = goal_state
        for k in range(n_path - 1, -1, -1):
            path[k] = s
            actions[k] = act[s]
            if k > 0:
                s = _predecessor(s, act[s], nx)
    for k in range(n_touched):
        t = touched[k]
        g[t] = np.inf
        closed[t] = 0
        act[t] = -1
    return status, expansions, cost, path, actions


def compile_search() -> None:
    """Compile (or load from numba's cache) the search once, so that plan times exclude compilation."""
    ok = np.ones((3, 3, 8), np.bool_)
    n = ok.size
    no = np.zeros_like(ok)
    sc_astar_kernel(
        ok,
        ok,
        no,
        no,
        np.array([0, 1, 1]),
        np.array([0, 1, 2]),
        1.0,
        1.0,
        0.1,
        1.0,
        100,
        0.0,
        np.full(n, np.inf),
        np.zeros(n, np.uint8),
        np.full(n, -1, np.int8),
    )
