"""The semantic constraint Theta(s) of eq. (17), checked for every state of the map at once.

Theta(s) holds when every cell under a track is furrow or paved path and no cell under the
body is background. Unknown cells and cells outside the map are forbidden to both. Optionally
the area swept while turning in place 45 degrees must obey the same rule (the paper checks
only the states; we check the turn too by default, because a robot turning between two valid
states can still sweep its track corners over the crop).

Because Theta depends on the state alone, it is computed for the whole map per heading before
any search: each footprint is stored as horizontal runs of cells, each mask as row-wise prefix
sums, so one state costs one subtraction per run (with an early exit on the first forbidden
run). The result is exact integer arithmetic, equal to checking the cells one by one.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numba as nb
import numpy as np

from core.classes import UNKNOWN
from core.gridmap import SemanticGridMap
from planning.primitives import AXIS_HEADINGS, SHIFTS, shift_body_angle, shift_offsets
from planning.robot import (
    N_HEADINGS,
    Robot,
    difference,
    footprint,
    heading_angle,
    runs,
    swept_between,
    swept_footprint,
    wrap_angle,
)

# numba tries TBB first for parallel loops and warns when the installed TBB is too old; it then
# falls back to OpenMP or its own work queue, which is all we need.
warnings.filterwarnings("ignore", message="The TBB threading layer requires TBB", category=nb.NumbaWarning)

TRACK_CLASSES = ("furrow", "paved_path")
BODY_FORBIDDEN = ("background",)


def forbidden_masks(grid: SemanticGridMap) -> tuple[np.ndarray, np.ndarray]:
    """Boolean masks ``(forbidden under a track, forbidden under the body)`` of each cell."""
    c = grid.classes
    track_ok = np.zeros(c.shape, bool)
    for name in TRACK_CLASSES:
        track_ok |= c == grid.class_table.id(name)
    body_bad = c == UNKNOWN
    for name in BODY_FORBIDDEN:
        body_bad |= c == grid.class_table.id(name)
    return ~track_ok, body_bad


@nb.njit(cache=True)
def _row_prefix(mask: np.ndarray, pad: int) -> np.ndarray:
    """Row-wise prefix sums of ``mask`` padded by ``pad`` forbidden cells on every side."""
    h, w = mask.shape
    out = np.empty((h + 2 * pad, w + 2 * pad + 1), np.int32)
    for y in range(h + 2 * pad):
        out[y, 0] = 0
        inside_y = pad <= y < h + pad
        for x in range(w + 2 * pad):
            inside = inside_y and pad <= x < w + pad
            v = mask[y - pad, x - pad] if inside else True
            out[y, x + 1] = out[y, x] + (1 if v else 0)
    return out


@nb.njit(cache=True)
def _runs_clear(prefix: np.ndarray, runs: np.ndarray, y0: int, x0: int) -> bool:
    """No forbidden cell on any run ``(dy, dx_first, dx_last)`` of a footprint placed at ``(y0, x0)``
    (``prefix`` = row-wise prefix counts of forbidden cells, padded)."""
    for k in range(runs.shape[0]):
        y = y0 + runs[k, 0]
        if prefix[y, x0 + runs[k, 2] + 1] != prefix[y, x0 + runs[k, 1]]:
            return False
    return True


@nb.njit(cache=True, parallel=True)
def _theta_kernel(
    track_prefix: np.ndarray,
    body_prefix: np.ndarray,
    track_runs: np.ndarray,
    body_runs: np.ndarray,
    pad: int,
    candidates: np.ndarray,
) -> np.ndarray:
    """True at candidate cells where no run of the track footprint meets a track-forbidden cell
    and no run of the chassis a body-forbidden one."""
    h, w = candidates.shape
    out = np.zeros((h, w), np.bool_)
    for iy in nb.prange(h):
        for ix in range(w):
            if not candidates[iy, ix]:
                continue
            out[iy, ix] = _runs_clear(track_prefix, track_runs, iy + pad, ix + pad) and _runs_clear(
                body_prefix, body_runs, iy + pad, ix + pad
            )
    return out


@nb.njit(cache=True, parallel=True)
def _count_kernel(prefix: np.ndarray, runs: np.ndarray, pad: int, candidates: np.ndarray) -> np.ndarray:
    """At candidate cells, how many marked cells (``prefix`` = row-wise prefix counts) the runs cover."""
    h, w = candidates.shape
    out = np.zeros((h, w), np.int32)
    for iy in nb.prange(h):
        for ix in range(w):
            if candidates[iy, ix]:
                n = 0
                for k in range(runs.shape[0]):
                    y = iy + pad + runs[k, 0]
                    n += prefix[y, ix + pad + runs[k, 2] + 1] - prefix[y, ix + pad + runs[k, 1]]
                out[iy, ix] = n
    return out


def edge_cells(grid: SemanticGridMap) -> np.ndarray:
    """Cells a track may use (furrow, paved path) next to one it may not (8-neighbours)."""
    from scipy import ndimage

    track_bad, _ = forbidden_masks(grid)
    return ndimage.binary_dilation(track_bad, structure=np.ones((3, 3), bool)) & ~track_bad


def edge_counts(grid: SemanticGridMap, robot: Robot, state_ok: np.ndarray) -> np.ndarray:
    """``(8, ny, nx)``: per valid state, the cells under its tracks that are ``edge_cells``."""
    pad = _pad_for(robot, grid.resolution)
    prefix = _row_prefix(edge_cells(grid), pad)
    out = np.zeros(state_ok.shape, np.int32)
    for h in range(N_HEADINGS):
        track, _ = footprint(robot, grid.resolution, heading_angle(h))
        out[h] = _count_kernel(prefix, runs(track), pad, state_ok[h])
    return out


def _pad_for(robot: Robot, resolution: float) -> int:
    return int(np.ceil(robot.half_diagonal_m / resolution)) + 2


def theta_map(
    prefixes: tuple[np.ndarray, np.ndarray],
    track: np.ndarray,
    body: np.ndarray,
    pad: int,
    candidates: np.ndarray,
) -> np.ndarray:
    """Theta for one footprint (track offsets, body offsets) at the candidate cells (False elsewhere)."""
    # Body cells under a track are already checked by the stricter track rule.
    chassis = difference(body, track)
    return _theta_kernel(prefixes[0], prefixes[1], runs(track), runs(chassis), pad, candidates)


@dataclass
class ConstraintTables:
    """Theta per heading and cell, where turning in place is allowed, and where a shift may start.

    ``state_ok[h, iy, ix]``: Theta holds for the state. ``turn_ok[h, iy, ix]``: the robot may
    turn between headings ``h`` and ``h + 1`` at that cell (both states valid, the swept area
    valid when ``check_turn_sweep``, and the centre cell in the turn zone when one is set).
    ``shift_ok[h, k, iy, ix]``: lateral shift ``SHIFTS[k]`` from the state is valid (every rule
    of planning/primitives.py); ``(8, 4, 1, 1)`` and all False when ``shift_cells`` is 0.
    ``compute_tables`` stores them cell-major (``(iy, ix, h[, k])``, one cell's states side by
    side) and gives these transposed views of that storage (``cell_major``).
    """

    state_ok: np.ndarray
    turn_ok: np.ndarray
    resolution: float
    origin: tuple[float, float]
    robot: Robot
    check_turn_sweep: bool
    turn_zone: tuple[str, ...] | None
    shift_ok: np.ndarray | None = None
    shift_cells: int = 0

    @property
    def shape(self) -> tuple[int, int]:
        return self.state_ok.shape[1:]

    def cell_major(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``state_ok``, ``turn_ok``, ``shift_ok`` laid out ``(iy, ix, h[, k])``, C-contiguous (the
        storage itself for tables from ``compute_tables``, a copy otherwise)."""
        return (
            np.ascontiguousarray(self.state_ok.transpose(1, 2, 0)),
            np.ascontiguousarray(self.turn_ok.transpose(1, 2, 0)),
            np.ascontiguousarray(self.shift_ok.transpose(2, 3, 0, 1)),
        )


def _shifted(mask: np.ndarray, dy: int, dx: int) -> np.ndarray:
    """``out[iy, ix] = mask[iy + dy, ix + dx]``, False where that cell is off the map."""
    ny, nx = mask.shape
    out = np.zeros_like(mask)
    if abs(dy) < ny and abs(dx) < nx:
        out[max(0, -dy) : ny - max(0, dy), max(0, -dx) : nx - max(0, dx)] = mask[
            max(0, dy) : ny + min(0, dy), max(0, dx) : nx + min(0, dx)
        ]
    return out


def _shift_table(
    prefixes: tuple[np.ndarray, np.ndarray],
    robot: Robot,
    res: float,
    pad: int,
    state_ok: np.ndarray,
    h: int,
    action: int,
    shift_cells: int,
    check_turn_sweep: bool,
) -> np.ndarray:
    """Cells from which shift ``action`` on axis heading ``h`` is valid (planning/primitives.py)."""
    theta, phi = heading_angle(h), shift_body_angle(h, action, shift_cells)
    everywhere = np.ones(state_ok.shape[1:], bool)
    at_phi = theta_map(prefixes, *footprint(robot, res, phi), pad, everywhere)
    offsets = shift_offsets(h, action, shift_cells)
    ok = state_ok[h].copy()
    for dy, dx in offsets:
        ok &= _shifted(at_phi, int(dy), int(dx))
    end_dy, end_dx = (int(v) for v in offsets[-1])
    ok &= _shifted(state_ok[h], end_dy, end_dx)
    if check_turn_sweep:
        # the same angles the evaluator turns through (planning/evaluate.py)
        ok = theta_map(prefixes, *swept_between(robot, res, theta, theta + wrap_angle(phi - theta)), pad, ok)
        ends = _shifted(ok, -end_dy, -end_dx)
        back = theta_map(prefixes, *swept_between(robot, res, phi, phi + wrap_angle(theta - phi)), pad, ends)
        ok &= _shifted(back, end_dy, end_dx)
    return ok


def compute_tables(
    grid: SemanticGridMap,
    robot: Robot,
    *,
    check_turn_sweep: bool = True,
    turn_zone: tuple[str, ...] | list[str] | None = None,
    shift_cells: int = 0,
) -> ConstraintTables:
    """Precompute Theta for every state of ``grid`` (and the turn and shift tables) for ``robot``."""
    res = grid.resolution
    pad = _pad_for(robot, res)
    track_bad, body_bad = forbidden_masks(grid)
    prefixes = (_row_prefix(track_bad, pad), _row_prefix(body_bad, pad))
    # stored cell-major (iy, ix, h), the layout the search reads; the tables are views (h, iy, ix)
    state_ok = np.empty((*grid.shape, N_HEADINGS), bool).transpose(2, 0, 1)
    everywhere = np.ones(grid.shape, bool)
    for h in range(N_HEADINGS):
        state_ok[h] = theta_map(prefixes, *footprint(robot, res, heading_angle(h)), pad, everywhere)
    turn_ok = np.empty((*grid.shape, N_HEADINGS), bool).transpose(2, 0, 1)
    zone = None
    if turn_zone:
        zone = np.zeros(grid.shape, bool)
        for name in turn_zone:
            zone |= grid.classes == grid.class_table.id(name)
    for h in range(N_HEADINGS):
        turn_ok[h] = state_ok[h] & state_ok[(h + 1) % N_HEADINGS]
        if zone is not None:
            turn_ok[h] &= zone
        if check_turn_sweep:
            # the sweep only matters where both end states are valid (and in the turn zone)
            turn_ok[h] = theta_map(prefixes, *swept_footprint(robot, res, h), pad, turn_ok[h])
    # without shifts the table is never read: keep it one cell large (it would cost 32 bytes a cell)
    cells = grid.shape if shift_cells else (1, 1)
    shift_ok = np.zeros((*cells, N_HEADINGS, len(SHIFTS)), bool).transpose(2, 3, 0, 1)
    if shift_cells:
        for h in AXIS_HEADINGS:
            for k, action in enumerate(SHIFTS):
                shift_ok[h, k] = _shift_table(
                    prefixes, robot, res, pad, state_ok, h, action, shift_cells, check_turn_sweep
                )
    return ConstraintTables(
        state_ok=state_ok,
        turn_ok=turn_ok,
        resolution=res,
        origin=grid.origin,
        robot=robot,
        check_turn_sweep=check_turn_sweep,
        turn_zone=tuple(turn_zone) if turn_zone else None,
        shift_ok=shift_ok,
        shift_cells=int(shift_cells),
    )


# ------------------------------------------------------------------ one pose, cell by cell
def cells_under(grid: SemanticGridMap, offsets: np.ndarray, iy: int, ix: int) -> np.ndarray:
    """Class ids under ``offsets`` placed at cell ``(iy, ix)``; outside the map reads as unknown."""
    y = iy + offsets[:, 0]
    x = ix + offsets[:, 1]
    inside = (y >= 0) & (y < grid.shape[0]) & (x >= 0) & (x < grid.shape[1])
    ids = np.full(len(offsets), UNKNOWN, np.int64)
    ids[inside] = grid.classes[y[inside], x[inside]]
    return ids


def violation_cells(
    grid: SemanticGridMap, track: np.ndarray, body: np.ndarray, iy: int, ix: int
) -> dict[str, np.ndarray]:
    """Cells ``(iy, ix)`` breaking Theta for a footprint at cell ``(iy, ix)``, per rule and class.

    Keys look like ``"track on planting_bed"`` or ``"body on unknown"``; cells outside the map
    are included (they read as unknown); empty when Theta holds.
    """
    table = grid.class_table
    allowed = [table.id(n) for n in TRACK_CLASSES]
    body_bad = [table.id(n) for n in BODY_FORBIDDEN] + [UNKNOWN]

    def name(cid: int) -> str:
        return "unknown" if cid == UNKNOWN else table.names[cid]

    chassis = difference(body, track)
    track_ids = cells_under(grid, track, iy, ix)
    body_ids = cells_under(grid, chassis, iy, ix)
    out: dict[str, np.ndarray] = {}
    for rule, offsets, ids, bad in (
        ("track", track, track_ids, ~np.isin(track_ids, allowed)),
        ("body", chassis, body_ids, np.isin(body_ids, body_bad)),
    ):
        cells = offsets + np.array([iy, ix])
        for cid in np.unique(ids[bad]).tolist():
            out[f"{rule} on {name(cid)}"] = cells[ids == cid]
    return out


def violations_of(
    grid: SemanticGridMap, track: np.ndarray, body: np.ndarray, iy: int, ix: int
) -> dict[str, int]:
    """Cells breaking Theta for a footprint at cell ``(iy, ix)``, counted per rule and class.

    Keys look like ``"track on planting_bed"`` or ``"body on unknown"``; empty when Theta holds.
    """
    return {k: len(v) for k, v in violation_cells(grid, track, body, iy, ix).items()}


def states_ok(
    grid: SemanticGridMap, robot: Robot, xs: np.ndarray, ys: np.ndarray, theta: float
) -> np.ndarray:
    """Theta for many poses at one angle at once (centres snapped to their cells, as
    ``pose_violations``): ``(n,)`` booleans; cells outside the map read as unknown."""
    track, body = footprint(robot, grid.resolution, theta)
    iy, ix = (np.asarray(v, np.int64) for v in grid.world_to_cell(np.asarray(xs), np.asarray(ys)))
    track_bad, body_bad = forbidden_masks(grid)
    ny, nx = grid.shape

    def any_bad(offsets: np.ndarray, bad: np.ndarray) -> np.ndarray:
        y = iy[:, None] + offsets[None, :, 0]
        x = ix[:, None] + offsets[None, :, 1]
        inside = (y >= 0) & (y < ny) & (x >= 0) & (x < nx)
        hit = np.ones(y.shape, bool)  # outside: unknown, forbidden under a track and the body
        hit[inside] = bad[y[inside], x[inside]]
        return hit.any(1)

    return ~(any_bad(track, track_bad) | any_bad(difference(body, track), body_bad))


def pose_violation_cells(
    grid: SemanticGridMap, robot: Robot, x: float, y: float, theta: float
) -> dict[str, np.ndarray]:
    """``violation_cells`` for a pose at any angle (centre snapped to its cell)."""
    iy, ix = grid.world_to_cell(x, y)
    return violation_cells(grid, *footprint(robot, grid.resolution, theta), int(iy), int(ix))


def pose_violations(grid: SemanticGridMap, robot: Robot, x: float, y: float, theta: float) -> dict[str, int]:
    """Theta checked cell by cell for a pose at any angle (centre snapped to its cell)."""
    return {k: len(v) for k, v in pose_violation_cells(grid, robot, x, y, theta).items()}


def turn_violations(
    grid: SemanticGridMap, robot: Robot, x: float, y: float, theta0: float, theta1: float
) -> dict[str, int]:
    """Cells breaking the rule in the area swept turning in place from ``theta0`` to ``theta1``."""
    iy, ix = grid.world_to_cell(x, y)
    return violations_of(grid, *swept_between(robot, grid.resolution, theta0, theta1), int(iy), int(ix))


def describe(violations: dict[str, int]) -> str:
    """``"track on planting_bed (12 cells), body on background (3 cells)"``."""
    return ", ".join(f"{k} ({v} cell{'s' if v != 1 else ''})" for k, v in sorted(violations.items()))


def describe_cells(grid: SemanticGridMap, cells: dict[str, np.ndarray]) -> str:
    """``"track on planting_bed (2 cells at x 4.95-5.00, y 0.57)"``: ``violation_cells`` per rule
    and class, with the span of their centres in metres."""
    parts = []
    for key, at in sorted(cells.items()):
        x, y = grid.cell_to_world(at[:, 0], at[:, 1])
        parts.append(f"{key} ({len(at)} cell{'s' if len(at) != 1 else ''} at x {_span(x)}, y {_span(y)})")
    return ", ".join(parts)


def what_would_pass(cells: dict[str, np.ndarray]) -> str:
    """What the cells of ``violation_cells`` would have to be for Theta to hold there."""
    needs = []
    if any(key.startswith("track") for key in cells):
        needs.append(f"the cells under the tracks were {' or '.join(TRACK_CLASSES)}")
    if any(key.startswith("body") for key in cells):
        which = "those" if needs else "the cells"
        needs.append(f"{which} under the body were neither {' nor '.join((*BODY_FORBIDDEN, 'unknown'))}")
    return "it would pass if " + " and ".join(needs) if needs else ""


def _span(values: np.ndarray) -> str:
    """``"1.25"`` or ``"0.35-1.15"``: where cell centres lie along one axis."""
    lo, hi = float(values.min()), float(values.max())
    return f"{lo:.2f}" if np.isclose(lo, hi) else f"{lo:.2f}-{hi:.2f}"
