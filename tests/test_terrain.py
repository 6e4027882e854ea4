"""The ground's shape as map evidence (mapping/terrain.py): known answers and invariants."""

from __future__ import annotations

import numpy as np
import pytest

from core.classes import GREENHOUSE, UNKNOWN
from core.config import ConfigError
from mapping.config import RasterConfig
from mapping.raster import GridSpec
from mapping.terrain import (
    DepressionReading,
    TerrainGrid,
    depression,
    depression_fraction,
    edge_bias,
    furrow_depths,
    furrow_log_likelihood_ratio,
    fuse_terrain,
    glimpsed,
    mix_furrow_shares,
    network_log_posterior,
    soil_regions,
    unsupported_blobs,
)

BG, BED, FURROW, PATH = (GREENHOUSE.id(n) for n in GREENHOUSE.names)
RES = 0.05


def bed_profile(nx: int = 60, ny: int = 20, low_bed: float = 0.0, high_bed: float = 0.1, depth: float = 0.15):
    """Heights of two beds (cells 0-19 at ``low_bed``, 26-59 at ``high_bed``) and a 0.3 m furrow
    (cells 20-25) ``depth`` below the lower one; and the true classes."""
    x = np.arange(nx)
    row = np.where(x < 20, low_bed, high_bed)
    furrow = (x >= 20) & (x < 26)
    row = np.where(furrow, low_bed - depth, row)
    classes = np.where(furrow, FURROW, BED)
    return np.tile(row, (ny, 1)).astype(np.float64), np.tile(classes, (ny, 1))


def test_depression_is_the_depth_below_the_lower_bank() -> None:
    height, truth = bed_profile()
    dep = depression(height, window_cells=12)
    np.testing.assert_allclose(dep[truth == FURROW], 0.15, atol=1e-6)
    np.testing.assert_allclose(dep[truth == BED], 0.0, atol=1e-6)


def test_depression_ignores_a_floor_sloping_across_the_beds() -> None:
    """A floor tilted along x (3 degrees) is no dip: closing a monotonic profile leaves it as it is."""
    height, truth = bed_profile()
    tilted = height + 0.0025 * np.arange(height.shape[1])[None, :]
    dep = depression(tilted, window_cells=12)
    np.testing.assert_allclose(dep[truth == BED], 0.0, atol=1e-6)
    assert (dep[truth == FURROW] > 0.13).all()


def test_unobserved_cells_never_make_a_dip() -> None:
    """A bed cell next to unseen cells has no depression; a furrow seen with one bank only
    gets none from the unseen side."""
    height, _ = bed_profile()
    height[:, 26:] = np.nan  # the right bank is unseen
    dep = depression(height, window_cells=12)
    assert np.all(dep[:, 26:] == 0)
    np.testing.assert_allclose(dep[:, :20], 0.0, atol=1e-6)
    np.testing.assert_allclose(dep[:, 20:26], 0.0, atol=1e-6)


def test_terrain_grid_agrees_with_numpy() -> None:
    rng = np.random.default_rng(0)
    spec = GridSpec((0.0, 0.0), RES, (10, 12))
    points = np.column_stack(
        [rng.uniform(-0.1, 0.7, 5000), rng.uniform(-0.1, 0.6, 5000), rng.uniform(-1, 3, 5000)]
    )
    grid = TerrainGrid(spec, h0=0.5, stand_height=0.35, stand_top=2.5)
    grid.add(points[:2000])
    grid.add(points[2000:])
    ix = np.floor(points[:, 0] / RES).astype(int)
    iy = np.floor(points[:, 1] / RES).astype(int)
    inside = (ix >= 0) & (ix < 12) & (iy >= 0) & (iy < 10)
    band = inside & (np.abs(points[:, 2]) < 0.5)
    cell = iy * 12 + ix
    n = np.bincount(cell[band], minlength=120)
    total = np.bincount(cell[band], weights=points[band, 2], minlength=120)
    stand = inside & (points[:, 2] > 0.35) & (points[:, 2] < 2.5)
    expected = np.where(n > 0, total / np.maximum(n, 1), np.nan).reshape(10, 12)
    np.testing.assert_allclose(grid.height(), expected, rtol=1e-5)
    np.testing.assert_array_equal(grid.standing(), np.bincount(cell[stand], minlength=120).reshape(10, 12))
    on_floor = band & (np.abs(points[:, 2]) < 0.05)
    floor = np.bincount(cell[on_floor], minlength=120)
    expected_share = np.where(n > 0, floor / np.maximum(n, 1), np.nan).reshape(10, 12)
    np.testing.assert_allclose(grid.floor_share(), expected_share, rtol=1e-12)
    # the floor points' centroid, from the cell's centre, in cells
    offsets = points[on_floor, :2] / RES - np.floor(points[on_floor, :2] / RES) - 0.5
    sums = [np.bincount(cell[on_floor], weights=offsets[:, k], minlength=120) for k in (0, 1)]
    with np.errstate(invalid="ignore"):
        centroid = (np.hypot(*sums) / floor).reshape(10, 12)
    np.testing.assert_allclose(grid.floor_centroid(), centroid, atol=1e-6)  # float32 points


def test_log_likelihood_ratio_favours_furrow_at_furrow_depth_and_is_flat_without_dips() -> None:
    height, truth = bed_profile()
    dep = depression(height, 12)
    observed = np.ones(dep.shape, bool)
    p_furrow = np.where(truth == FURROW, 0.6, 0.1)
    llr, _ = furrow_log_likelihood_ratio(dep, observed, 1 - p_furrow, p_furrow)
    assert (llr[truth == FURROW] > 1).all() and (llr[truth == BED] < 0).all()
    flat, _ = furrow_log_likelihood_ratio(np.zeros_like(dep), observed, 1 - p_furrow, p_furrow)
    np.testing.assert_allclose(flat, 0.0, atol=1e-9)  # flat-planted beds: no evidence


def test_network_log_posterior_normalizes_and_keeps_unobserved_unknown() -> None:
    mean = np.array([[[1.0, np.nan]], [[3.0, np.nan]], [[-2.0, np.nan]], [[0.0, np.nan]]])
    logp = network_log_posterior(mean, logits=True)
    np.testing.assert_allclose(np.exp(logp[:, 0, 0]).sum(), 1.0)
    assert logp[:, 0, 0].argmax() == 1 and np.isnan(logp[:, 0, 1]).all()
    votes = network_log_posterior(np.array([[[1.0]], [[0.0]]]), logits=False)
    np.testing.assert_allclose(votes[:, 0, 0], [0.0, np.log(1e-3)])


def _posterior(truth: np.ndarray, missed: np.ndarray) -> np.ndarray:
    """A weak network's log-posterior: right but unsure on beds and most furrow cells, and
    calling the ``missed`` furrow cells bed (0.6 against 0.3)."""
    p = np.full((4, *truth.shape), 0.05)
    p[BED] = np.where(truth == BED, 0.8, 0.3)
    p[FURROW] = np.where(truth == FURROW, 0.6, 0.1)
    p[BED][missed], p[FURROW][missed] = 0.6, 0.3
    return np.log(p / p.sum(axis=0))


def _terrain(height: np.ndarray, standing: np.ndarray | None = None) -> TerrainGrid:
    """A terrain grid holding ``height`` (one point per cell) and ``standing`` counts."""
    ny, nx = height.shape
    grid = TerrainGrid(GridSpec((0.0, 0.0), RES, (ny, nx)))
    grid.acc[:, 0] = 1.0
    grid.acc[:, 1] = height.ravel()
    if standing is not None:
        grid.acc[:, 2] = standing.ravel()
    return grid


def test_fusion_recovers_furrow_cells_the_network_missed() -> None:
    height, truth = bed_profile()
    missed = (truth == FURROW) & (np.arange(truth.shape[1])[None, :] % 3 == 0)
    logp = _posterior(truth, missed)
    shares = np.exp(logp)
    result = fuse_terrain(logp, shares, _terrain(height), GREENHOUSE, window_m=0.6, pole_points=10)
    assert (logp.argmax(axis=0)[missed] == BED).all()  # the network alone misses them
    np.testing.assert_array_equal(result.classes, truth)
    assert result.info["cells_changed_to_furrow"] == missed.sum()
    np.testing.assert_allclose(result.info["furrow_depth_m"], 0.15, atol=1e-6)


def test_fusion_changes_nothing_on_flat_planted_beds() -> None:
    _, truth = bed_profile()
    missed = (truth == FURROW) & (np.arange(truth.shape[1])[None, :] % 3 == 0)
    logp = _posterior(truth, missed)
    flat = np.zeros(truth.shape)
    result = fuse_terrain(logp, np.exp(logp), _terrain(flat), GREENHOUSE, window_m=0.6, pole_points=10)
    np.testing.assert_array_equal(result.classes, logp.argmax(axis=0))


def test_standing_points_make_a_pole_and_a_bare_background_blob_is_relabelled() -> None:
    height, truth = bed_profile()
    logp = _posterior(truth, np.zeros(truth.shape, bool))
    stray = (slice(4, 6), slice(5, 7))  # colour says obstacle, nothing stands there
    logp[BG][stray] = 5.0
    standing = np.zeros(truth.shape)
    standing[10, 40] = 50  # a pole in the right bed
    result = fuse_terrain(logp, np.exp(logp), _terrain(height, standing), GREENHOUSE, 0.6, pole_points=10)
    assert result.classes[10, 40] == BG
    assert (result.classes[stray] == BED).all()
    assert result.info["pole_cells"] == 1 and result.info["stray_background_cells"] == 4


def test_the_floor_at_an_obstacles_foot_is_not_background_but_the_obstacle_is() -> None:
    # a paved path (z = 0) along a kerb: rows 0-3 kerb (its points 0.1-0.3 m up), row 4 cut by
    # the kerb's face, which colour and the face's depth noise call background
    ny, nx = 12, 20
    height = np.zeros((ny, nx))
    logp = np.full((4, ny, nx), np.log(0.02))
    logp[PATH] = np.log(0.94)
    logp[BG, :5] = np.log(0.94)
    logp[PATH, :5] = np.log(0.02)
    logp[PATH, 4] = np.log(0.3)  # the foot: background first, path second
    terrain = _terrain(height)
    n = 30.0
    terrain.acc[:, 0] = n
    share = np.ones((ny, nx))
    share[:4] = 0.0  # the kerb: nothing on the floor plane
    share[4] = 2 / 3  # the foot: two thirds floor, a third the kerb face's noisy points
    share[8, 10] = 0.9  # a pole on the path: floor all round it in its cell, and standing points
    standing = np.zeros((ny, nx))
    standing[8, 10] = 40
    logp[BG, 8, 10], logp[PATH, 8, 10] = np.log(0.94), np.log(0.02)
    terrain.acc[:, 3] = (share * n).ravel()
    terrain.acc[:, 2] = standing.ravel()
    # where the face cuts row 4: floor over 80 % of the cell from its path side (the floor
    # points' centroid 0.1 cell from the centre) in columns 0-9, over 40 % (0.3 cell) in 10-19
    offset = np.zeros((ny, nx))
    offset[4, :10], offset[4, 10:] = 0.1, 0.3
    terrain.acc[:, 5] = (offset * share * n).ravel()
    result = fuse_terrain(logp, np.exp(logp), terrain, GREENHOUSE, 0.6, pole_points=10)
    assert (result.classes[:4] == BG).all()
    assert (result.classes[4, :10] == PATH).all()  # the cell's centre is on the floor
    assert (result.classes[4, 10:] == BG).all()  # the cell's centre is under the kerb
    assert result.classes[8, 10] == BG
    assert result.info["bare_floor_cells"] == 10 + 1  # the foot and the pole; the pole stands


def test_unsupported_blobs_are_thin_whatever_their_length_and_nothing_stands_on_them() -> None:
    classes = np.full((30, 30), BED)
    classes[:, :8] = BG  # a wall-sized region along the border: 8 cells deep into the map
    classes[10:12, 14:16] = BG  # a pole-sized blob with a standing point
    classes[2:4, 14:16] = BG  # a bare blob
    classes[6, 10:28] = BG  # a bare strip one cell thick and 18 long (more cells than a pole's 5 x 5)
    classes[18:25, 12:28] = BG  # a bare strip 7 cells thick: its middle row lies 4 cells inside
    classes[27:29, 12:28] = BG  # and 2 thick: 1 cell inside
    standing = np.zeros((30, 30))
    standing[10, 14] = 3
    bare = unsupported_blobs(classes, BG, standing, max_thickness_cells=5)
    assert bare[2:4, 14:16].all() and bare[6, 10:28].all() and bare[27:29, 12:28].all()
    assert bare.sum() == 4 + 18 + 32  # the wall, the standing blob and the thick strip stay
    # a strip 5 thick is the most that qualifies at 5 cells; 6 reads as 5 (its two middle rows 3 inside)
    for rows, expected in ((5, True), (6, True), (7, False)):
        strip = np.full((12, 20), BED)
        strip[2 : 2 + rows, 5:15] = BG
        assert unsupported_blobs(strip, BG, np.zeros(strip.shape), 5)[3, 8] == expected


def _two_furrows(ny: int = 10) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Depressions of a row of beds (level 0.01 m, the closing's lift) with a 0.12 m and a
    0.18 m deep furrow, each with a half-depth cell at each edge; the reference classes; the true
    furrow fractions."""
    row = np.full(30, 0.01)
    frac = np.zeros(30)
    for start, depth in ((5, 0.12), (18, 0.18)):
        row[start : start + 5] = 0.01 + depth
        row[[start - 1, start + 5]] = 0.01 + depth / 2
        frac[start : start + 5], frac[[start - 1, start + 5]] = 1.0, 0.5
    classes = np.where(frac >= 0.5, FURROW, BED)
    return np.tile(row, (ny, 1)), np.tile(classes, (ny, 1)), np.tile(frac, (ny, 1))


def test_depression_fraction_reads_each_furrow_against_its_own_depth() -> None:
    dep, classes, truth = _two_furrows()
    regions = soil_regions(classes, np.ones(dep.shape, bool), BED, FURROW)
    np.testing.assert_allclose(furrow_depths(dep, regions, 0.0)[0, [4, 10, 17, 23]], [0.13, 0.13, 0.19, 0.19])
    reading, info = depression_fraction(dep, regions)
    np.testing.assert_allclose(reading.linear, truth, atol=1e-6)  # one global depth would misread both edges
    assert info["bed_level_m"] == pytest.approx(0.01) and info["roughness_m"] == pytest.approx(0.01)
    # separating: 0 at the beds' roughness, 1 from the median furrow depth (0.13) less it
    np.testing.assert_allclose(reading.separating[truth == 0], 0.0)
    np.testing.assert_allclose(reading.separating[0, 18:23], 1.0)
    flat, _ = depression_fraction(np.full(dep.shape, 0.01), regions)
    assert flat is None  # flat-planted beds: no evidence


def test_edge_bias_shifts_the_clipped_mean_onto_the_depression() -> None:
    net, geo = np.array([0.0, 0.7, 1.0]), np.array([0.0, 0.5, 1.0])
    # clip(net - b) has mean 0.5 where 0.7 - b + 1 - b = 1.5: b = 0.1, not the 0.067 of the means
    assert edge_bias(net, geo) == pytest.approx(0.1, abs=1e-6)
    assert edge_bias(geo, geo) == pytest.approx(0.0, abs=1e-6)


def test_share_mix_trusts_the_more_accurate_estimate_and_removes_the_networks_edge_bias() -> None:
    dep, classes, truth = _two_furrows()
    regions = soil_regions(classes, np.ones(dep.shape, bool), BED, FURROW)
    noisy = np.clip(truth + np.random.default_rng(0).normal(0, 0.3, truth.shape), 0, 1)
    wide = np.clip(truth + np.where(regions.edge, 0.2, 0.0), 0, 1)  # paints every edge too wide
    mixed, w, _ = mix_furrow_shares(wide, DepressionReading(noisy, noisy), regions)
    assert w > 0.99  # right inside the beds and furrows: trusted
    np.testing.assert_array_equal(mixed[regions.furrow_inside], 1.0)
    np.testing.assert_array_equal(mixed[regions.bed_inside], 0.0)
    mixed, w, bias = mix_furrow_shares(wide, DepressionReading(truth, truth), regions)  # an exact depression
    assert bias == pytest.approx(0.2, abs=1e-6)
    np.testing.assert_allclose(mixed, truth, atol=1e-6)
    _, w_swapped, _ = mix_furrow_shares(noisy, DepressionReading(truth, truth), regions)
    assert w_swapped < 0.01


@pytest.mark.parametrize("observed_columns", [slice(0, 60), slice(0, 30)])
def test_unobserved_cells_stay_unknown(observed_columns) -> None:
    height, truth = bed_profile()
    logp = _posterior(truth, np.zeros(truth.shape, bool))
    mask = np.zeros(truth.shape, bool)
    mask[:, observed_columns] = True
    logp[:, ~mask] = np.nan
    height[~mask] = np.nan
    result = fuse_terrain(logp, np.exp(logp), _terrain(height), GREENHOUSE, 0.6, 10)
    assert (result.classes[~mask] == UNKNOWN).all() and (result.classes[mask] != UNKNOWN).all()


def test_ray_floor_is_the_lowest_height_a_ray_passed_at() -> None:
    """One ray from a camera 0.6 m up to a furrow floor point 1 m ahead, 0.15 m down: over each
    cell it crosses below ``ray_top`` the floor is the ray's height at the cell's far edge
    (within the half-cell sampling), nothing before it comes down through ``ray_top`` or within
    ``ray_stop`` of the point."""
    spec = GridSpec((0.0, 0.0), RES, (20, 30))
    grid = TerrainGrid(spec, ray_top=0.25, ray_stop=0.05)
    grid.add(np.array([[1.0, 0.51, -0.15]]), camera=np.array([0.0, 0.51, 0.6]))
    floor = grid.ray_floor()[10]  # y = 0.51 m: row 10
    height_at = lambda s: 0.6 - 0.75 * s  # noqa: E731  (horizontal distance s from the camera)
    first = int(np.ceil((0.6 - 0.25) / 0.75 / RES))  # the ray is below 0.25 m from s = 0.467 m
    last = int(np.floor(0.96 / RES))  # it stops 0.05 m (of its 1.25 m) short of the point
    assert np.isinf(floor[: first - 1]).all() and np.isinf(floor[last + 1 :]).all()
    for ix in range(first, last):
        assert abs(floor[ix] - height_at((ix + 1) * RES)) < 0.75 * RES / 2 + 1e-6
    assert np.isinf(np.delete(grid.ray_floor(), 10, axis=0)).all()  # only its own row
    before = grid.ray_floor().copy()
    grid.add(np.array([[1.0, 0.51, 0.3]]), camera=np.array([0.0, 0.51, 0.6]))  # never below ray_top
    np.testing.assert_array_equal(grid.ray_floor(), before)


def _with_hidden_mouth(depth: float = 0.15, floor: float | None = None):
    """The bed profile with the furrow's first rows (the mouth) unobserved, and a terrain grid
    whose rays passed over those cells at ``floor`` (default: the furrow's floor)."""
    height, truth = bed_profile(depth=depth)
    mouth = (truth == FURROW) & (np.arange(truth.shape[0])[:, None] < 4)
    logp = _posterior(truth, np.zeros(truth.shape, bool))
    height[mouth], logp[:, mouth] = np.nan, np.nan
    terrain = _terrain(height)
    terrain.acc[mouth.ravel(), 0] = 0.0
    ray = np.full(truth.shape, np.inf)
    ray[mouth] = -depth if floor is None else floor
    terrain.floor = ray.ravel()
    return logp, terrain, truth, mouth


def test_a_furrow_mouth_seen_through_becomes_furrow() -> None:
    """Unobserved cells the rays passed over at the furrow's floor become furrow (share 1);
    where no ray passed, or rays passed at the beds' height (an unseen bed), they stay unknown;
    flat-planted beds (no furrow depth) get nothing."""
    logp, terrain, truth, mouth = _with_hidden_mouth()
    result = fuse_terrain(logp, np.exp(np.nan_to_num(logp, nan=-np.inf)), terrain, GREENHOUSE, 0.6, 10)
    np.testing.assert_array_equal(result.classes, truth)
    assert result.info["hidden_furrow_cells"] == mouth.sum()
    np.testing.assert_allclose(result.shares[FURROW][mouth], 1.0)
    for floor in (np.inf, 0.0):
        logp, terrain, truth, mouth = _with_hidden_mouth(floor=floor)
        result = fuse_terrain(logp, np.exp(np.nan_to_num(logp, nan=-np.inf)), terrain, GREENHOUSE, 0.6, 10)
        assert (result.classes[mouth] == UNKNOWN).all() and result.info["hidden_furrow_cells"] == 0
    logp, terrain, truth, mouth = _with_hidden_mouth(depth=0.0, floor=-0.05)
    result = fuse_terrain(logp, np.exp(np.nan_to_num(logp, nan=-np.inf)), terrain, GREENHOUSE, 0.6, 10)
    assert (result.classes[mouth] == UNKNOWN).all()


def test_glimpsed_cells_have_a_sliver_of_the_points_of_the_best_seen_cell_beside_them() -> None:
    """Known answer along one row, window 5 (two cells each side), share 0.02: 1 point beside
    100 is a glimpse; 2 points (exactly the share) and cells without points are not; a row seen
    thinly everywhere has no glimpse, and 8 cells away the 100 no longer count."""
    counts = np.array([[100.0, 100, 1, 100, 0, 2, 100, 1, 1, 1, 1, 1, 1, 1, 1]])
    expected = np.zeros(counts.shape, bool)
    expected[0, 2] = True
    expected[0, 7:9] = True  # within two cells of the 100 at index 6
    np.testing.assert_array_equal(glimpsed(counts, 5, 0.02), expected)
    assert not glimpsed(counts, 5, 0.0).any()
    assert not glimpsed(np.ones((3, 8)), 5, 0.02).any()


@pytest.mark.parametrize("share", [-0.01, 1.0])
def test_a_glimpse_share_outside_zero_to_one_is_refused_naming_the_key(share: float) -> None:
    with pytest.raises(ConfigError, match=r"^raster.glimpse_share: must be in \[0, 1\)$"):
        RasterConfig(glimpse_share=share)


def test_a_furrow_mouth_grazed_at_its_rim_becomes_furrow_when_glimpses_count_as_unseen() -> None:
    """The mouth's first rows hold one point each at the banks' height (its rim, which the
    network calls bed) while the beds beside got 100: as observed cells they are bed; as
    glimpses they are unobserved, and the rays that passed over them at the furrow's floor make
    them furrow."""
    logp, terrain, truth, mouth = _with_hidden_mouth()
    terrain.acc[:, 0] = 100.0
    terrain.acc[:, 1] *= 100.0
    terrain.acc[mouth.ravel(), 0] = 1.0
    terrain.acc[mouth.ravel(), 1] = 0.0  # the rim, at the lower bank's height
    logp[:, mouth] = np.log(np.array([0.05, 0.8, 0.1, 0.05]))[:, None]
    shares = np.exp(logp)
    seen = fuse_terrain(logp, shares, terrain, GREENHOUSE, 0.6, 10)
    assert (seen.classes[mouth] == BED).all() and seen.info["glimpsed_cells"] == 0
    grazed = fuse_terrain(logp, shares, terrain, GREENHOUSE, 0.6, 10, glimpse_share=0.02)
    np.testing.assert_array_equal(grazed.classes, truth)
    assert grazed.info["glimpsed_cells"] == mouth.sum() == grazed.info["hidden_furrow_cells"]


def test_ray_floor_skips_rays_that_come_down_only_near_their_point() -> None:
    """A point just below ``ray_top`` seen from above: the ray crosses ``ray_top`` within
    ``ray_stop`` of the point, so it marks nothing (and does not fail)."""
    grid = TerrainGrid(GridSpec((0.0, 0.0), RES, (10, 10)), ray_top=0.25, ray_stop=0.05)
    grid.add(np.array([[0.2, 0.2, 0.24], [0.21, 0.2, 0.22]]), camera=np.array([0.2, 0.2, 0.6]))
    assert np.isinf(grid.ray_floor()).all()


def _ray_floor_reference(points, camera, spec: GridSpec, z_top: float, stop: float) -> np.ndarray:
    """The sampling rule of ``TerrainGrid``'s ray floor, one ray at a time in plain Python."""
    floor = np.full(spec.shape, np.inf)
    c = np.asarray(camera, np.float64)
    x0, y0 = spec.first_cell
    for p in np.asarray(points, np.float32).astype(np.float64):
        d = p - c
        length, horizontal = np.linalg.norm(d), np.hypot(d[0], d[1])
        if p[2] >= z_top or c[2] <= p[2] or length <= stop or horizontal <= 0:
            continue
        t0, t1 = max(0.0, (z_top - c[2]) / d[2]), 1.0 - stop / length
        if t1 <= t0:
            continue
        steps = int((t1 - t0) * horizontal / (0.5 * spec.resolution)) + 1
        for t in t0 + (t1 - t0) * np.arange(steps + 1) / steps:
            ix = int(np.floor((c[0] + t * d[0]) / spec.resolution)) - x0
            iy = int(np.floor((c[1] + t * d[1]) / spec.resolution)) - y0
            if 0 <= ix < spec.shape[1] and 0 <= iy < spec.shape[0]:
                floor[iy, ix] = min(floor[iy, ix], c[2] + t * d[2])
    return floor


def test_ray_floor_of_many_rays_matches_one_ray_at_a_time() -> None:
    """300 rays fanning out from a camera 1.2 m up over a grid that holds only part of them
    (points beyond its edges, above ``ray_top``, above the camera), in two chunks: the compiled
    kernel gives the plain per-ray rule's floor exactly, the lower of the two chunks' rays."""
    rng = np.random.default_rng(4)
    points = np.column_stack([rng.uniform(-1.0, 4.0, 300), rng.uniform(-0.5, 3.0, 300),
                              rng.uniform(-0.3, 1.5, 300)]).astype(np.float32)
    camera = np.array([0.4, 0.3, 1.2])
    spec = GridSpec((0.0, 0.0), RES, (50, 60))
    expected = _ray_floor_reference(points, camera, spec, 0.25, 0.05)
    assert np.isfinite(expected).sum() > 200  # the rays cover a good part of the grid
    grid = TerrainGrid(spec, ray_top=0.25, ray_stop=0.05)
    grid.add(points[:150], camera=camera)
    grid.add(points[150:], camera=camera)
    np.testing.assert_array_equal(grid.ray_floor(), expected)
