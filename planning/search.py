"""The compiled SC-A* search (Algorithm 2) over states ``(heading, iy, ix)``.

The search reads the precomputed constraint tables (planning/constraint.py) instead of checking
footprints inside the loop. Its per-state records (``g``, the action that reached the state,
the closed flag) live in tiles of ``TILE x TILE`` cells (all 8 headings) taken from a pool the
first time the search writes into a tile (``SearchState``): memory follows the area a search
touches, not the map's, and a search's tiles sit together in memory. A tile index per map
says which pool slot holds each tile (-1: none, every state unreached); it is cleared after
each search, the pool is kept for the next leg.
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
DEAD_FORWARD, DEAD_BACKWARD = 1, 2  # bits of the dead-end table
TILE_BITS = 4
TILE = 1 << TILE_BITS
TILE_STATES = TILE * TILE * 8
_CLOSED = 64  # bit of a state's record beside the action that reached it (0 .. 8)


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
def dead_ends(state_ok: np.ndarray, turn_ok: np.ndarray) -> np.ndarray:
    """Valid states from which driving on (forward: bit ``DEAD_FORWARD``, backward:
    ``DEAD_BACKWARD``) never meets a state that can turn, as a uint8 table laid out ``(iy, ix, h)``.

    Such a run is a cul-de-sac (a bed entered from the path, say): a path that enters it can only
    come back the way it went in, so unless the goal lies on it no optimal path enters it, and
    the search may skip the move (exact pruning).
    """
    ny, nx, _ = state_ok.shape
    dead = np.zeros((ny, nx, 8), np.uint8)
    live = np.zeros((ny, nx), np.bool_)
    for d in range(2):
        sign = 1 if d == 0 else -1
        bit = DEAD_FORWARD if d == 0 else DEAD_BACKWARD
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
                    if not live[iy, ix]:
                        dead[iy, ix, h] |= bit
    return dead


class SearchState:
    """The search's tile index for one map and its pool of tiles (module docstring)."""

    def __init__(self, shape: tuple[int, int]) -> None:
        ny, nx = shape
        self.tiles_x = -(-nx // TILE)
        self.index = np.full(-(-ny // TILE) * self.tiles_x, -1, np.int32)
        self.g = np.empty((0, TILE_STATES), np.float64)
        self.record = np.empty((0, TILE_STATES), np.int8)
        self.tile_of = np.empty(0, np.int32)

    def memory_bytes(self) -> int:
        return self.index.nbytes + self.g.nbytes + self.record.nbytes + self.tile_of.nbytes


def closed_states(search: SearchState, n_used: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(iy, ix, h)`` of every state the last search expanded, read from the first ``n_used``
    tiles of its pool (the kernel's last return value)."""
    closed = (search.record[:n_used] & _CLOSED).reshape(n_used, TILE, TILE, 8) != 0
    k, ly, lx, h = np.nonzero(closed)
    ty, tx = np.divmod(search.tile_of[k].astype(np.int64), search.tiles_x)
    return ty * TILE + ly, tx * TILE + lx, h


@nb.njit(cache=True, inline="always")
def _tile(iy: int, ix: int, tiles_x: int) -> int:
    return (iy >> TILE_BITS) * tiles_x + (ix >> TILE_BITS)


@nb.njit(cache=True, inline="always")
def _in_tile(iy: int, ix: int, h: int) -> int:
    return ((((iy & (TILE - 1)) << TILE_BITS) | (ix & (TILE - 1))) << 3) | h


@nb.njit(cache=True)
def _take_tile(
    index: np.ndarray, tile: int, n_used: int, g: np.ndarray, record: np.ndarray, tile_of: np.ndarray
) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
    """Give ``tile`` the next pool slot (the pool doubles when full), its states unreached."""
    if n_used == tile_of.shape[0]:
        cap = max(64, 2 * n_used)
        g2 = np.empty((cap, TILE_STATES), np.float64)
        r2 = np.empty((cap, TILE_STATES), np.int8)
        t2 = np.empty(cap, np.int32)
        g2[:n_used] = g[:n_used]
        r2[:n_used] = record[:n_used]
        t2[:n_used] = tile_of[:n_used]
        g, record, tile_of = g2, r2, t2
    g[n_used, :] = np.inf  # unreached
    record[n_used, :] = 0
    index[tile] = n_used
    tile_of[n_used] = tile
    return n_used + 1, g, record, tile_of


@nb.njit(cache=True, inline="always")
def _landmark_bound(lm: np.ndarray, bounds: np.ndarray, iy: int, ix: int, h: int) -> int:
    """Largest landmark lower bound at the state, in relaxed units (planning/landmarks.py)."""
    best = 0
    for k in range(lm.shape[2]):
        lo = bounds[k, 0]
        if lo < 0:
            continue
        d = np.int64(lm[iy, ix, k, h & 3])
        if d == 0xFFFFFFFF:
            continue
        v = d - bounds[k, 1] if d > bounds[k, 1] else lo - d
        if v > best:
            best = v
    return best


@nb.njit(cache=True, inline="always")
def _heuristic(
    iy: int, ix: int, h: int, goal: np.ndarray, resolution: float, step: float, lm: np.ndarray,
    bounds: np.ndarray, unit: float,
) -> float:
    """``step`` x the Euclidean distance to the goal's box, or the landmark bound where larger."""
    euclid = step * euclidean_to_box(iy, ix, goal, resolution)
    return max(euclid, unit * _landmark_bound(lm, bounds, iy, ix, h))


@nb.njit(cache=True)
def sc_astar_kernel(
    state_ok: np.ndarray,
    turn_ok: np.ndarray,
    shift_ok: np.ndarray,
    edge_count: np.ndarray,
    dead: np.ndarray,
    lm: np.ndarray,
    lm_bounds: np.ndarray,
    lm_unit: float,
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
    index: np.ndarray,
    tiles_x: int,
    g_pool: np.ndarray,
    record: np.ndarray,
    tile_of: np.ndarray,
) -> tuple[int, int, float, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]:
    """A* from ``start`` (``(h, iy, ix)``) to the nearest state of the goal set (``_is_goal``).

    ``shift_ok[iy, ix, h, k]`` says where lateral shift ``SHIFT_LEFT + k`` may start (ignored
    when ``shift_cells`` is 0); ``shift_cost`` is the cost of a forward shift (a backward one
    costs its move part times ``reverse``). ``edge_w * edge_count[iy, ix, h]`` is added for every
    state a move or shift enters (planning/primitives.py, "Edge cost"; 0 = off). ``dead`` (from
    ``dead_ends``, or ``(1, 1, 8)`` for the plain Algorithm 2) lets it skip moves into
    cul-de-sacs. All tables are laid out ``(iy, ix, h)`` so that the states of one cell share a
    cache line; state ``s = (iy * nx + ix) * 8 + h``. The heuristic, the Euclidean distance to
    the goal's box, is admissible for every cell in it; with landmarks (``lm[iy, ix, k, h % 4]``, the
    goal's least and greatest distance ``lm_bounds[k]``, ``lm_unit`` metres per unit:
    planning/landmarks.py) the larger of the two bounds, admissible and consistent too.
    ``index``, ``tiles_x`` and the pool ``g_pool``, ``record``, ``tile_of`` are a
    ``SearchState``'s (``index`` all -1 on entry and again on return). Returns ``(status,
    expansions, cost, path_states, path_actions)``, the pool, grown where it had to, and the
    number of its tiles this search used (``closed_states`` reads them).
    """
    t0 = _now()
    ny, nx, _ = state_ok.shape
    prune = dead.shape[0] == ny and dead.shape[1] == nx
    s0 = (start[1] * nx + start[2]) * 8 + start[0]
    n_actions = 8 if shift_cells > 0 else 4
    shift_length = resolution * np.sqrt(shift_cells * shift_cells + 1.0)
    shift_turns = shift_cost - shift_length * step
    n_used = 0
    n_used, g_pool, record, tile_of = _take_tile(index, _tile(start[1], start[2], tiles_x), n_used, g_pool,
                                                 record, tile_of)
    heap = heap_new(1024)
    size = 0
    r0 = _in_tile(start[1], start[2], start[0])
    g_pool[0, r0] = 0.0
    record[0, r0] = START
    h0 = _heuristic(start[1], start[2], start[0], goal, resolution, step, lm, lm_bounds, lm_unit)
    heap, size = heap_push(heap, size, h0, h0, s0)
    status = EXHAUSTED
    expansions = 0
    goal_state = -1
    while size > 0:
        s, size = heap_pop(heap, size)
        h = s & 7
        cell = s >> 3
        iy = cell // nx
        ix = cell - iy * nx
        slot = index[_tile(iy, ix, tiles_x)]  # a state on the heap has a tile
        rs = _in_tile(iy, ix, h)
        if record[slot, rs] & _CLOSED:
            continue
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
        record[slot, rs] |= _CLOSED
        expansions += 1
        gs = g_pool[slot, rs]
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
                back = index[_tile(yy, xx, tiles_x)]
                if back >= 0 and record[back, _in_tile(yy, xx, h)] & _CLOSED:
                    continue
                if prune and dead[yy, xx, h] & (DEAD_FORWARD if a == FORWARD else DEAD_BACKWARD):
                    if not _goal_ahead(state_ok, yy, xx, h, sign, goal, goal_cells):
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
            tile = _tile(yy, xx, tiles_x)
            sl = index[tile]
            rn = _in_tile(yy, xx, hn)
            if sl >= 0 and record[sl, rn] & _CLOSED:
                continue
            tentative = gs + c
            if sl < 0 or tentative < g_pool[sl, rn]:
                if sl < 0:
                    sl = n_used
                    n_used, g_pool, record, tile_of = _take_tile(index, tile, n_used, g_pool, record, tile_of)
                g_pool[sl, rn] = tentative
                record[sl, rn] = a
                hv = _heuristic(yy, xx, hn, goal, resolution, step, lm, lm_bounds, lm_unit)
                heap, size = heap_push(heap, size, tentative + hv, hv, (yy * nx + xx) * 8 + hn)
    cost = np.inf
    n_path = 0
    if goal_state >= 0:
        s = goal_state
        cost = _g_of(s, nx, index, tiles_x, g_pool)
        n_path = 1
        while _action_of(s, nx, index, tiles_x, record) != START:
            s = _predecessor(s, _action_of(s, nx, index, tiles_x, record), nx, shift_cells)
            n_path += 1
    path = np.empty(n_path, np.int64)
    actions = np.empty(n_path, np.int8)
    if goal_state >= 0:
        s = goal_state
        for k in range(n_path - 1, -1, -1):
            path[k] = s
            actions[k] = _action_of(s, nx, index, tiles_x, record)
            if k > 0:
                s = _predecessor(s, actions[k], nx, shift_cells)
    for k in range(n_used):
        index[tile_of[k]] = -1
    return status, expansions, cost, path, actions, g_pool, record, tile_of, n_used


@nb.njit(cache=True, inline="always")
def _g_of(s: int, nx: int, index: np.ndarray, tiles_x: int, g_pool: np.ndarray) -> float:
    cell = s >> 3
    iy = cell // nx
    ix = cell - iy * nx
    return g_pool[index[_tile(iy, ix, tiles_x)], _in_tile(iy, ix, s & 7)]


@nb.njit(cache=True, inline="always")
def _action_of(s: int, nx: int, index: np.ndarray, tiles_x: int, record: np.ndarray) -> int:
    """The action that reached state ``s`` (on the search's tree, so its tile is there)."""
    cell = s >> 3
    iy = cell // nx
    ix = cell - iy * nx
    return record[index[_tile(iy, ix, tiles_x)], _in_tile(iy, ix, s & 7)] & ~_CLOSED


def compile_search() -> None:
    """Compile (or load from numba's cache) the search once, so that plan times exclude compilation."""
    ok = np.ones((3, 3, 8), np.bool_)
    state = SearchState((3, 3))
    sc_astar_kernel(
        ok,
        ok,
        np.zeros((3, 3, 8, 4), np.bool_),
        np.zeros((3, 3, 8), np.int32),
        np.zeros((1, 1, 8), np.uint8),
        np.zeros((3, 3, 1, 4), np.uint32),
        np.zeros((1, 2), np.int64),
        1.0,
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
        state.index,
        state.tiles_x,
        state.g,
        state.record,
        state.tile_of,
    )
