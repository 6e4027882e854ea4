"""benchmarks/imperfect_maps.py: slanted truths and degraded observations of the twin's raster."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy import ndimage

from benchmarks.imperfect_maps import (
    BED,
    FURROW,
    Degradation,
    crop,
    first_row_above,
    imperfect_map,
    imperfect_maps,
    twin_map,
)
from core.classes import GREENHOUSE, UNKNOWN
from datasets.synthetic import build_greenhouse
from datasets.synthetic.config import GreenhouseConfig

X_RANGE = (0.0, 16.0)  # a 16 m hall: two zones, one pole line at x = 8 m
DEPTH = 5.0
# every observation effect off: what is left of a Degradation is the slant of the truth
NO_EFFECTS = Degradation(jitter_cells=0.0, speck_rate=0.0, breaks_per_m=0.0, mouth_fill=0.0,
                         path_speck_rate=0.0, holes_per_m2=0.0)


def small(seed: int, deg: Degradation, resolution: float = 0.05, x_range: tuple = X_RANGE,
          depth: float = DEPTH):
    return imperfect_map(seed, deg, resolution, depth_m=depth, x_range_m=x_range, hall_width=16.0)


def twin_crop(seed: int, resolution: float = 0.05, depth: float = DEPTH):
    twin, scene = twin_map(seed, resolution, 16.0)
    return crop(twin, X_RANGE, (0.0, scene["path"]["y_max"] + depth))


def furrow_slopes(grid, row0: int, furrow_x: np.ndarray) -> dict[int, float]:
    """dx/dy of a line fit of each furrow's per-row cell x-centroids, keyed by the nearest twin
    furrow; furrows cut by the map's side are left out (their centroids are truncated)."""
    res = grid.resolution
    labels, _ = ndimage.label(grid.classes[row0:] == FURROW)
    ys = grid.origin[1] + (np.arange(row0, grid.shape[0]) + 0.5) * res
    xs = grid.origin[0] + (np.arange(grid.shape[1]) + 0.5) * res
    out = {}
    for f, box in enumerate(ndimage.find_objects(labels), start=1):
        if box[1].start == 0 or box[1].stop == grid.shape[1] or box[0].stop - box[0].start < 20:
            continue
        cells = labels == f
        count = cells.sum(1)
        rows = count > 0
        cx = (cells * xs).sum(1)[rows] / count[rows]
        out[int(np.argmin(np.abs(furrow_x - cx[0])))] = np.polyfit(ys[rows], cx, 1)[0]
    return out


def test_severity_zero_is_the_twin_and_observed_is_truth():
    m = small(0, Degradation(severity=0.0))
    assert np.array_equal(m.observed.classes, m.truth.classes)
    assert np.array_equal(m.truth.classes, twin_crop(0).classes)
    assert m.scene["slant_deg"] == 0.0 and not np.any(m.scene["furrow_slant_deg"])


def test_no_slant_gives_the_twin_crop_but_still_degrades():
    m = small(1, Degradation(max_slant_deg=0.0, furrow_slant_deg=0.0))
    assert np.array_equal(m.truth.classes, twin_crop(1).classes)
    assert not np.array_equal(m.observed.classes, m.truth.classes)


def test_twin_raster_is_build_greenhouses():
    gh = build_greenhouse(GreenhouseConfig(seed=2, hall_width=8.0))
    grid, scene = twin_map(2, 0.05, 8.0)
    assert np.array_equal(grid.classes, gh.true_raster(0.05).classes)
    assert scene == gh.scene_dict()


def test_same_seed_same_maps_other_seed_other_maps():
    a, b = small(3, Degradation(severity=0.75)), small(3, Degradation(severity=0.75))
    assert np.array_equal(a.truth.classes, b.truth.classes)
    assert np.array_equal(a.observed.classes, b.observed.classes)
    assert a.scene["furrow_slant_deg"] == b.scene["furrow_slant_deg"]
    c = small(4, Degradation(severity=0.75))
    assert not np.array_equal(a.truth.classes, c.truth.classes)
    assert not np.array_equal(a.observed.classes, c.observed.classes)
    # a map of the set equals the same map made alone
    first = next(imperfect_maps([3], [0.75], [0.05], depth_m=DEPTH, x_range_m=X_RANGE, hall_width=16.0))
    assert np.array_equal(first.observed.classes, a.observed.classes)


@pytest.mark.parametrize("seed,resolution", [(0, 0.05), (3, 0.025), (4, 0.05)])
def test_measured_furrow_slant_matches_the_drawn_angle(seed, resolution):
    # 7 m of beds: nearest-neighbour rounding (half a cell) tilts a fit by about res / length
    m = small(seed, NO_EFFECTS, resolution, depth=7.0)
    flat = twin_crop(seed, resolution, depth=7.0)
    row0 = first_row_above(m.truth, m.scene["beds_y_min"])
    fx = np.array(m.scene["furrow_x"])
    drawn = np.array(m.scene["furrow_slant_deg"])
    assert abs(m.scene["slant_deg"]) > 0.5  # these seeds slant the greenhouse noticeably
    slanted, straight = furrow_slopes(m.truth, row0, fx), furrow_slopes(flat, row0, fx)
    common = sorted(set(slanted) & set(straight))
    assert len(common) >= 8
    # the twin's own furrows wander a little; the slant is what the warp adds to their fitted lines
    added = np.degrees(np.arctan([slanted[k] - straight[k] for k in common]))
    assert np.abs(added - drawn[common]).max() < 0.3
    # and the plain fit on the truth, the twin's wandering included, is close to the drawn angles
    plain = np.degrees(np.arctan([slanted[k] for k in common]))
    assert np.median(np.abs(plain - drawn[common])) < 0.3


def test_slant_leaves_the_path_band_and_kerb_alone():
    m = small(4, NO_EFFECTS)
    row0 = first_row_above(m.truth, m.scene["beds_y_min"])
    flat = twin_crop(4)
    assert np.array_equal(m.truth.classes[:row0], flat.classes[:row0])
    assert (m.truth.classes[row0 - 1] == GREENHOUSE.id("paved_path")).all()
    assert not np.array_equal(m.truth.classes[row0:], flat.classes[row0:])


def test_poles_move_with_their_furrow():
    m = small(4, NO_EFFECTS)
    row0 = first_row_above(m.truth, m.scene["beds_y_min"])
    area = m.truth.classes[row0:]
    poles, n = ndimage.label(area == GREENHOUSE.id("background"))
    pole_boxes = [b for b in ndimage.find_objects(poles) if b[1].stop - b[1].start <= 4]
    assert pole_boxes  # the 8 m pole line's poles, still small blobs
    for box in pole_boxes:
        rows, cols = box
        ring = area[max(rows.start - 1, 0) : rows.stop + 1, cols.start - 1 : cols.stop + 1]
        assert (ring[ring != GREENHOUSE.id("background")] == FURROW).all()


def test_jitter_moves_edges_at_most_two_cells():
    deg = replace(NO_EFFECTS, jitter_cells=2.0)
    m = small(1, deg)
    truth, obs = m.truth.classes, m.observed.classes
    changed = truth != obs
    assert changed.sum() > 100
    # cells beside a bed/furrow boundary of the truth, widened by 2 cells along x (+1 for rounding)
    a, b = truth[:, :-1], truth[:, 1:]
    boundary = ((a == BED) & (b == FURROW)) | ((a == FURROW) & (b == BED))
    beside = np.zeros_like(changed)
    beside[:, :-1] |= boundary
    beside[:, 1:] |= boundary
    near = ndimage.binary_dilation(beside, structure=np.ones((1, 2 * 2 + 1 + 2), bool))
    assert not (changed & ~near).any()
    # jitter only swaps bed and furrow; walls, poles and path stay
    assert set(np.unique(truth[changed])) <= {BED, FURROW}
    assert set(np.unique(obs[changed])) <= {BED, FURROW}


def test_unknown_holes_never_touch_the_border():
    deg = replace(NO_EFFECTS, holes_per_m2=0.5)
    # cut through beds at both sides, so that a hole could reach the border if it were let
    m = small(2, deg, x_range=(1.0, 9.0))
    obs = m.observed.classes
    unknown = obs == UNKNOWN
    assert unknown.sum() > 50
    border = np.ones_like(unknown)
    border[1:-1, 1:-1] = False
    assert not (unknown & border).any()
    row0 = first_row_above(m.observed, m.scene["beds_y_min"])
    assert not unknown[:row0].any()  # the holes are in the bed area
    labels, n = ndimage.label(unknown)
    assert n >= 5
    sizes = ndimage.sum(unknown, labels, range(1, n + 1))
    assert sizes.min() >= 5  # radius 1 disc or larger


def test_survey_reach_is_unknown_beyond_and_kept_before():
    m = small(0, Degradation(survey_reach_m=2.0))
    reach_row = first_row_above(m.observed, m.scene["beds_y_min"] + 2.0)
    assert (m.observed.classes[reach_row:] == UNKNOWN).all()
    assert (m.observed.classes[:reach_row] != UNKNOWN).mean() > 0.99


def test_finer_resolution_gives_proportionally_more_cells():
    coarse, fine = small(0, Degradation(), 0.05), small(0, Degradation(), 0.025)
    assert fine.truth.shape == (2 * coarse.truth.shape[0], 2 * coarse.truth.shape[1])
    assert fine.observed.shape == fine.truth.shape
    assert fine.truth.extent == pytest.approx(coarse.truth.extent)
    # the same greenhouse: the classes agree on most of the coarse cells' centres
    x, y = coarse.truth.cell_to_world(*np.mgrid[0 : coarse.truth.shape[0], 0 : coarse.truth.shape[1]])
    iy, ix = fine.truth.world_to_cell(x + 0.001, y + 0.001)
    assert (fine.truth.classes[iy, ix] == coarse.truth.classes).mean() > 0.97


def test_crop_keeps_world_coordinates():
    twin, _ = twin_map(0, 0.05, 16.0)
    part = crop(twin, (3.0, 9.0), (0.0, 6.0))
    assert part.origin == (3.0, 0.0) and part.shape == (120, 120)
    x, y = part.cell_to_world(np.arange(120)[:, None], np.arange(120)[None, :])
    iy, ix = twin.world_to_cell(x, y)
    assert np.array_equal(twin.classes[iy, ix], part.classes)
    m = small(0, Degradation(), x_range=(3.0, 9.0))
    assert m.truth.origin == (3.0, 0.0) and m.observed.origin == (3.0, 0.0)
    assert m.scene["entrance"][0] == 3.0 and m.scene["exit"][0] == 9.0


def test_class_ids_stay_in_the_table_and_scene_has_the_path_ends():
    for severity in (0.0, 0.5, 1.0):
        m = small(1, Degradation(severity=severity))
        assert set(np.unique(m.truth.classes)) <= set(range(len(GREENHOUSE)))
        assert set(np.unique(m.observed.classes)) <= set(range(len(GREENHOUSE))) | {UNKNOWN}
        path_y = m.scene["path"]["y_min"], m.scene["path"]["y_max"]
        for point in (m.scene["entrance"], m.scene["exit"]):
            assert path_y[0] < point[1] < path_y[1]
        assert m.scene["entrance"][0] == 0.0 and m.scene["exit"][0] == 16.0


def test_default_set_has_fifty_maps_of_two_resolutions():
    maps = list(imperfect_maps(depth_m=2.0))
    assert len(maps) == 50
    assert {m.resolution for m in maps} == {0.05, 0.025}
    assert len({m.name for m in maps}) == 50
    assert all(m.truth.extent[:2] == (0.0, 24.0) for m in maps)


def test_bad_degradation_is_refused():
    with pytest.raises(ValueError, match="severity"):
        Degradation(severity=1.5)
    with pytest.raises(ValueError, match="speck_rate"):
        Degradation(speck_rate=2.0)
