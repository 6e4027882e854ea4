"""The furrow-row fit of the cleanup stage: straight fitted furrows repair jitter and breaks,
and never relabel a cell that is bed in the truth (beyond the margin), nor any obstacle."""

from __future__ import annotations

import numpy as np
import pytest

from core.classes import UNKNOWN
from core.gridmap import SemanticGridMap
from planning.cleanup import ROW_FITTED, CleanupConfig, clean_map, fit_furrow_rows
from planning.greenhouse import robust_line
from planning.types import OK
from tests.test_planning import BED, BG, FURROW, PATH
from tests.test_planning_rows import slanted_map


def test_robust_line_ignores_outliers() -> None:
    t = np.arange(40.0)
    v = 3.0 + 0.25 * t
    v[[5, 17, 30]] += [4.0, -5.0, 3.0]  # a break's ends, a speck
    a, b = robust_line(t, v)
    assert a == pytest.approx(3.0, abs=1e-9) and b == pytest.approx(0.25, abs=1e-9)


def _second_furrow(grid: SemanticGridMap, row: int) -> np.ndarray:
    """Columns of the second run of furrow cells on ``row``."""
    f = np.concatenate([[0], (grid.classes[row] == FURROW).astype(int), [0]])
    starts, ends = np.nonzero(np.diff(f) == 1)[0], np.nonzero(np.diff(f) == -1)[0]
    return np.arange(starts[1], ends[1])


def _damaged(truth: SemanticGridMap, seed: int) -> SemanticGridMap:
    """Truth with every furrow edge jittered by a cell here and there and two furrow breaks."""
    rng = np.random.default_rng(seed)
    c = truth.classes.copy()
    rows = np.arange(14, c.shape[0] - 1)
    for iy in rng.choice(rows, size=len(rows) // 2, replace=False):
        edges = np.nonzero((c[iy, 1:] != c[iy, :-1]) & np.isin(c[iy, 1:], [BED, FURROW]))[0]
        for e in edges:  # narrow the furrow by one cell on that side
            if c[iy, e] == FURROW and c[iy, e + 1] == BED:
                c[iy, e] = BED
            elif c[iy, e] == BED and c[iy, e + 1] == FURROW:
                c[iy, e + 1] = BED
    c[40:43, _second_furrow(truth, 40)] = BED  # a 0.3 m break across a furrow
    return SemanticGridMap(c, truth.resolution)


@pytest.mark.parametrize("degrees", [0.0, 3.0])
def test_fitted_rows_repair_furrows_without_touching_true_beds(degrees: float) -> None:
    truth = slanted_map(degrees, furrow_cells=5)
    damaged = _damaged(truth, 0)
    fitted, n = fit_furrow_rows(damaged, margin_m=0.0)
    changed = fitted.classes != damaged.classes
    assert n == changed.sum() > 0
    # only bed and furrow trade places: the band inside the fitted edges becomes furrow, furrow
    # cells beside it bed
    assert np.isin(fitted.classes[changed], [BED, FURROW]).all()
    assert np.isin(damaged.classes[changed], [BED, FURROW]).all()
    assert (fitted.classes[40:43, _second_furrow(truth, 40)[1:-1]] == FURROW).all()  # the break is closed
    # an edge narrowed by a cell on half the rows: the fit (a median width) comes out within a
    # cell of the truth, so the fitted map is nearer the truth than the damaged one (what is
    # left: a cell where the truth's sheared rows step on other rows than the fitted line rounds)
    damage = (damaged.classes != truth.classes).sum()
    assert (fitted.classes != truth.classes).sum() <= (0.5 if degrees == 0 else 0.7) * damage
    assert ((fitted.classes == BG) == (damaged.classes == BG)).all()
    assert ((fitted.classes == PATH) == (damaged.classes == PATH)).all()


def test_fitted_furrows_are_straight_bands_of_one_width() -> None:
    truth = slanted_map(0.0, furrow_cells=5)
    fitted, _ = fit_furrow_rows(_damaged(truth, 3), margin_m=0.0)
    rows = fitted.classes[14:-1]
    widths = {int(w) for w in (rows == FURROW).sum(1)}
    assert len(widths) == 1  # every bed row has the same number of furrow cells
    columns = {tuple(np.nonzero(r == FURROW)[0]) for r in rows}
    assert len(columns) == 1  # on the same columns: the rows run straight along the grid here


def test_a_margin_keeps_the_relabelled_band_inside_the_fitted_edges() -> None:
    truth = slanted_map(3.0, furrow_cells=5)
    damaged = _damaged(truth, 1)
    narrow, _ = fit_furrow_rows(damaged, margin_m=0.1)
    wide, _ = fit_furrow_rows(damaged, margin_m=0.0)
    made_furrow = (narrow.classes == FURROW) & (damaged.classes != FURROW)
    assert (truth.classes[made_furrow] == FURROW).all()  # a cell of margin: nothing lands on a true bed
    # the margin narrows each fitted band by a cell on both sides
    assert (narrow.classes == FURROW).sum() < (wide.classes == FURROW).sum()


def test_a_fractional_margin_counts_cell_centres() -> None:
    truth = slanted_map(0.0, furrow_cells=5)  # 0.1 m cells, straight furrows of 5 cells
    # a cell stays furrow while its centre lies at least the margin inside the band's edges:
    # the outer cells' centres are 0.05 m inside
    kept, n = fit_furrow_rows(truth, margin_m=0.05)
    assert n == 0 and (kept.classes == truth.classes).all()
    narrowed, _ = fit_furrow_rows(truth, margin_m=0.06)
    rows = narrowed.classes[14:-1]
    assert {int(w) for w in (rows == FURROW).sum(1)} == {3 * int((truth.classes[14] == FURROW).sum()) // 5}
    assert ((narrowed.classes == FURROW) <= (truth.classes == FURROW)).all()


def test_row_fit_is_off_by_default_and_logged_as_its_own_layer() -> None:
    truth = slanted_map(3.0)
    damaged = _damaged(truth, 2)
    assert clean_map(damaged, CleanupConfig()).counts["furrow_row_cells_fitted"] == 0
    result = clean_map(damaged, CleanupConfig(fit_furrow_rows_margin_m=0.0125, close_furrow_breaks_m=None))
    assert result.counts["furrow_row_cells_fitted"] == (result.layer == ROW_FITTED).sum() > 0
    assert np.isin(result.grid.classes[result.layer == ROW_FITTED], [BED, FURROW]).all()


def test_no_paved_path_or_unknown_map_is_left_alone() -> None:
    blank = SemanticGridMap(np.full((20, 20), UNKNOWN, np.int8), 0.1)
    assert fit_furrow_rows(blank, 0.05)[1] == 0
    beds_only = SemanticGridMap(np.full((20, 20), BED, np.int8), 0.1)
    assert fit_furrow_rows(beds_only, 0.05)[1] == 0


def test_path_edge_specks_go_and_poles_stay() -> None:
    from planning.cleanup import remove_path_specks

    grid = slanted_map(0.0)  # 0.1 m cells: path rows 1..12, beds from row 13
    c = grid.classes.copy()
    c[12, 4] = BG  # a one-cell speck on the path's edge
    c[13, 9] = BG  # another, in a furrow's mouth, touching the path
    c[30:32, 9:11] = BG  # a 0.2 m x 0.2 m pole in a furrow, far from the path
    c[5:7, 20:22] = BG  # a 0.04 m^2 obstacle standing on the path
    dirty = SemanticGridMap(c, grid.resolution)
    cleaned, n = remove_path_specks(dirty, max_area_m2=0.02)
    assert n == 2
    assert cleaned.classes[12, 4] == PATH and cleaned.classes[13, 9] in (FURROW, PATH)
    assert (cleaned.classes[30:32, 9:11] == BG).all() and (cleaned.classes[5:7, 20:22] == BG).all()
    assert (cleaned.classes[0] == BG).all()  # the wall row behind the path stays
    assert remove_path_specks(dirty, max_area_m2=0.0)[1] == 0


def test_bed_padding_covers_the_path_in_front_of_beds_only() -> None:
    from planning.cleanup import pad_beds

    grid = slanted_map(0.0)  # 0.1 m cells: path rows 1..12, beds from row 13
    bed_columns = grid.classes[13] == BED
    padded, n = pad_beds(grid, 0.2)  # two cells along the beds
    assert n == 2 * bed_columns.sum()
    assert (padded.classes[11:13, bed_columns] == BED).all()
    assert (padded.classes[11:13, ~bed_columns] == PATH).all()  # the furrows' mouths stay open
    unchanged = np.r_[0:11, 13 : grid.shape[0]]
    assert (padded.classes[unchanged] == grid.classes[unchanged]).all()
    assert pad_beds(grid, 0.05)[1] == 0  # under a cell: nothing
    # the fill axis is found, not assumed: the transposed map pads its columns
    turned, n_turned = pad_beds(SemanticGridMap(np.ascontiguousarray(grid.classes.T), 0.1), 0.2)
    assert n_turned == n and (turned.classes == padded.classes.T).all()


def test_bed_padding_keeps_a_turning_track_off_a_bed_mapped_a_cell_short() -> None:
    from planning.cleanup import BED_PADDED, pad_beds
    from planning.evaluate import evaluate_path
    from tests.test_planning_rows import ROBOT, _work_bed_2

    truth = slanted_map(0.0)
    c = truth.classes.copy()
    c[13][c[13] == BED] = PATH  # the built map ends every bed a cell short of the truth
    built = SemanticGridMap(c, truth.resolution)

    def crushed(grid: SemanticGridMap) -> list[int]:
        _, outcome = _work_bed_2(grid, 0)
        assert outcome.totals()["status"] == OK
        return [evaluate_path(truth, ROBOT, leg.result.waypoints, check_turn_sweep=True)["violations"]
                for leg in outcome.legs]

    assert sum(crushed(built)) > 0  # the turn in front of bed 2 sweeps a track over its true end
    assert sum(crushed(pad_beds(built, 0.1)[0])) == 0
    assert clean_map(built, CleanupConfig(pad_beds_m=None)).counts["path_cells_padded"] == 0
    result = clean_map(built, CleanupConfig())  # on by default: 0.05 m, a cell of this map rounded down
    assert result.counts["path_cells_padded"] == 0
    result = clean_map(built, CleanupConfig(pad_beds_m=0.1))
    padded_cells = (result.layer == BED_PADDED).sum()
    assert padded_cells == result.counts["path_cells_padded"] == (truth.classes[13] == BED).sum()


@pytest.mark.parametrize("value", [0.0, -0.05])
def test_bed_padding_must_be_off_or_positive(value: float) -> None:
    from core.config import ConfigError

    with pytest.raises(ConfigError, match="pad_beds_m"):
        CleanupConfig(pad_beds_m=value)


def test_pole_padding_grows_small_background_blobs_off_the_path_only() -> None:
    from planning.cleanup import POLE_PADDED, pad_poles

    res = 0.05
    c = np.full((40, 30), FURROW, np.int8)
    c[:, 10:20] = BED
    c[:5] = PATH
    c[:2] = BG  # the kerb: touches the path
    c[39] = BG  # the hall's far wall: 1.5 m long, no pole
    c[20, 5] = BG  # a pole in a furrow
    c[4, 25] = BG  # a speck on the path's edge: not a pole
    grid = SemanticGridMap(c, res)
    padded, n = pad_poles(grid, 0.05)  # one cell, 8-connected: the 3x3 block around the pole
    assert n == 8
    assert (padded.classes[19:22, 4:7] == BG).all()
    changed = padded.classes != c
    assert changed.sum() == 8 and changed[19:22, 4:7].sum() == 8
    assert pad_poles(grid, 0.04)[1] == 0  # under a cell: nothing
    two, n_two = pad_poles(grid, 0.1)  # two cells: a 5x5 block
    assert n_two == 24 and (two.classes[18:23, 3:8] == BG).all()
    # beside a bed the keep-out covers bed cells too (the body passes over beds, not poles)
    c2 = c.copy()
    c2[20, 5] = FURROW
    c2[20, 9] = BG
    near_bed, _ = pad_poles(SemanticGridMap(c2, res), 0.05)
    assert (near_bed.classes[19:22, 10] == BG).all()
    # in the cleanup stage: off by default, a layer code of its own when on
    assert clean_map(grid, CleanupConfig()).counts["pole_cells_padded"] == 0
    result = clean_map(grid, CleanupConfig(pad_poles_m=0.05))
    assert result.counts["pole_cells_padded"] == 8 == (result.layer == POLE_PADDED).sum()


@pytest.mark.parametrize("value", [0.0, -0.05])
def test_pole_padding_must_be_off_or_positive(value: float) -> None:
    from core.config import ConfigError

    with pytest.raises(ConfigError, match="pad_poles_m"):
        CleanupConfig(pad_poles_m=value)
