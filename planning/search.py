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
from planning.heuristics import euclidean_to_box
from planning.primitives import BACKWARD, FORWARD, MOVE_DX, MOVE_DY, SHIFT_LEFT, START, TURN_LEFT, TURN_RIGHT

FOUND, EXHAUSTED, OUT_OF_EXPANSIONS, OUT_OF_TIME = 0, 1, 2, 3
_TIME_CHECK_EVERY = 4096


@nb.njit(cache=True)
def _now() -> float:
    with nb.objmode(t="float64"):
        t = time.perf_counter()
    return t


@nb.njit(cache=True, inline="always")
def _shift_move(h: int, a: int, shift_cells: int) -> tuple[int, int]:
    """``(dy, dx)`` of shift action ``a`` from axis heading ``h`` (planning/primitives.py)."""
    k = a - SHIFT_LEFT
    sign = 1 if k < 2 else -1
    side = 1 if k % 2 == 0 else -1
    return (
        sign * shift_cells * MOVE_DY[h] + side * MOVE_DX[h],
        sign * shift_cells * MOVE_DX[h] - side * MOVE_DY[h],
    )


@nb.njit(cache=True)
def _predecessor(s: int, a: int, n: int, shift_cells: int) -> int:
    """State from which action ``a`` led to state ``s = (iy * n + ix) * 8 + h``."""
    h = s & 7
    cell = s >> 3
    if a == FORWARD:
        return (cell - MOVE_DY[h] * n - MOVE_DX[h]) * 8 + h
    if a == BACKWARD:
        return (cell + MOVE_DY[h] * n + MOVE_DX[h]) * 8 + h
    if a == TURN_LEFT:
        return cell * 8 + (h + 7) % 8
    if a == TURN_RIGHT:
        return cell * 8 + (h + 1) % 8
    dy, dx = _shift_move(h, a, shift_cells)
    return (cell - dy * n - dx) * 8 + h


@nb.njit(cache=True, inline="always")
def _is_goal(iy: int, ix: int, h: int, goal: np.ndarray, goal_cells: np.ndarray) -> bool:
    """The state lies in the goal set: heading ``goal[0]`` (-1 = any) and a marked cell of the box
    ``goal[1]..goal[2]`` (rows) x ``goal[3]..goal[4]`` (columns)."""
    if goal[0] >= 0 and h != goal[0]:
        return False
    if iy < goal[1] or iy > goal[2] or ix < goal[3] or ix > goal[4]:
        return False
    return goal_cells[iy - goal[1], ix - goal[3]]


@nb.njit(cache=True)
def _goal_ahead(
    state_ok: np.ndarray, iy: int, ix: int, h: int, sign: int, goal: np.ndarray, goal_cells: np.ndarray
) -> bool:
    """A goal state lies on the straight run of valid states from ``(iy, ix, h)`` moving by ``sign``."""
    ny, nx, _ = state_ok.shape
    while 0 <= iy < ny and 0 <= ix < nx and state_ok[iy, ix, h]:
        if _is_goal(iy, ix, h, goal, goal_cells):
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
    shift_ok: np.ndarray,
    edge_count: np.ndarray,
    dead_fwd: np.ndarray,
    dead_bwd: np.ndarray,
    start: np.ndarray,
    goal: np.ndarray,
    goal_cells: np.ndarray,
    step: float,
    reverse: float,
    turn: float,
    shift_cells: int,
    shift_cost: float,
    edge_w: float,
    resolution: float,
    max_expansions: int,
    time_budget_s: float,
    g: np.ndarray,
    closed: np.ndarray,
    act: np.ndarray,
) -> tuple[int, int, float, np.ndarray, np.ndarray]:
    """A* from ``start`` (``(h, iy, ix)``) to the nearest state of the goal set (``_is_goal``).

    ``shift_ok[iy, ix, h, k]`` says where lateral shift ``SHIFT_LEFT + k`` may start (ignored
    when ``shift_cells`` is 0); ``shift_cost`` is the cost of a forward shift (a backward one
    costs its move part times ``reverse``). ``edge_w * edge_count[iy, ix, h]`` is added for every
    state a move or shift enters (planning/primitives.py, "Edge cost"; 0 = off). ``dead_fwd`` /
    ``dead_bwd`` (from ``dead_ends``, or all False for the plain Algorithm 2) let it skip moves
    into cul-de-sacs. All tables are laid
    out ``(iy, ix, h)`` so that the states of one cell share a cache line; state
    ``s = (iy * nx + ix) * 8 + h``. The heuristic, the Euclidean distance to the goal's box,
    is admissible for every cell in it. Returns ``(status, expansions, cost, path_states,
    path_actions)``; ``g``, ``closed`` and ``act`` must come in reset (inf, 0, -1) and are reset
    again before returning.
    """
    t0 = _now()
    ny, nx, _ = state_ok.shape
    s0 = (start[1] * nx + start[2]) * 8 + start[0]
    n_actions = 8 if shift_cells > 0 else 4
    shift_length = resolution * np.sqrt(shift_cells * shift_cells + 1.0)
    shift_turns = shift_cost - shift_length * step
    touched = np.empty(1024, np.int64)
    n_touched = 0
    hf, hh, hs = heap_new(1024)
    size = 0
    g[s0] = 0.0
    act[s0] = START
    touched[0] = s0
    n_touched = 1
    h0 = step * euclidean_to_box(start[1], start[2], goal, resolution)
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
        if _is_goal(iy, ix, h, goal, goal_cells):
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
        for a in range(n_actions):
            if a >= 4:
                a = a + 1  # skip START: the shifts are SHIFT_LEFT .. SHIFT_RIGHT_BACK
                if not shift_ok[iy, ix, h, a - SHIFT_LEFT]:
                    continue
                dy, dx = _shift_move(h, a, shift_cells)
                yy = iy + dy
                xx = ix + dx
                hn = h
                c = shift_length * step * (1.0 if a < SHIFT_LEFT + 2 else reverse) + shift_turns
                if edge_w > 0:
                    sign = 1 if a < SHIFT_LEFT + 2 else -1
                    side = 1 if (a - SHIFT_LEFT) % 2 == 0 else -1
                    for j in range(1, shift_cells + 1):
                        lat = side if 2 * j >= shift_cells else 0
                        cy = iy + sign * j * MOVE_DY[h] + lat * MOVE_DX[h]
                        cx = ix + sign * j * MOVE_DX[h] - lat * MOVE_DY[h]
                        c += edge_w * edge_count[cy, cx, h]
            elif a == FORWARD or a == BACKWARD:
                sign = 1 if a == FORWARD else -1
                yy = iy + sign * MOVE_DY[h]
                xx = ix + sign * MOVE_DX[h]
                if yy < 0 or yy >= ny or xx < 0 or xx >= nx or not state_ok[yy, xx, h]:
                    continue
                # closed first: the way back is the common case and needs no walk along the run
                if closed[(yy * nx + xx) * 8 + h]:
                    continue
                dead = dead_fwd[yy, xx, h] if a == FORWARD else dead_bwd[yy, xx, h]
                if dead and not _goal_ahead(state_ok, yy, xx, h, sign, goal, goal_cells):
                    continue
                hn = h
                length = resolution * (1.4142135623730951 if h % 2 else 1.0)
                c = length * step * (1.0 if a == FORWARD else reverse)
                if edge_w > 0:
                    c += edge_w * edge_count[yy, xx, h]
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
                hv = step * euclidean_to_box(yy, xx, goal, resolution)
                hf, hh, hs, size = heap_push(hf, hh, hs, size, tentative + hv, hv, sn)
    cost = np.inf
    n_path = 0
    if goal_state >= 0:
        cost = g[goal_state]
        s = goal_state
        n_path = 1
        while act[s] != START:
            s = _predecessor(s, act[s], nx, shift_cells)
            n_path += 1
    path = np.empty(n_path, np.int64)
    actions = np.empty(n_path, np.int8)
    if goal_state >= 0:
        s = goal_state
        for k in range(n_path - 1, -1, -1):
            path[k] = s
            actions[k] = act[s]
            if k > 0:
                s = _predecessor(s, act[s], nx, shift_cells)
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
        np.zeros((3, 3, 8, 4), np.bool_),
        np.zeros((3, 3, 8), np.int32),
        no,
        no,
        np.array([0, 1, 1]),
        np.array([0, 1, 1, 2, 2]),
        np.ones((1, 1), np.bool_),
        1.0,
        1.0,
        0.1,
        2,
        1.0,
        0.0,
        1.0,
        100,
        0.0,
        np.full(n, np.inf),
        np.zeros(n, np.uint8),
        np.full(n, -1, np.int8),
    )
