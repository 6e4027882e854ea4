"""One greenhouse layout (core.layout): alignment, measurement and planning read the same path band
and the same beds' side off one map."""

from __future__ import annotations

import numpy as np
import pytest

from core.classes import GREENHOUSE, UNKNOWN
from core.gridmap import SemanticGridMap
from core.layout import MIN_ROW_CELLS, PathBand, path_band
from mapping.ground import bed_yaw, yaw_matrix
from mapping.measure import measure_map
from planning.greenhouse import detect_layout

synthetic = pytest.importorskip("datasets.synthetic")


@pytest.fixture(scope="module")
def twin():
    from datasets.synthetic.config import GreenhouseConfig

    gh = synthetic.build_greenhouse(GreenhouseConfig(seed=3, hall_width=12.0, hall_length=10.0))
    return gh.true_raster(0.05), gh.scene_dict()


def _flipped(grid: SemanticGridMap) -> SemanticGridMap:
    """The map mirrored in y about its middle: the beds below the path."""
    return SemanticGridMap(grid.classes[::-1].copy(), grid.resolution, grid.origin, grid.class_table)


def _measured(grid: SemanticGridMap) -> list[tuple[str, float, float]]:
    strips = measure_map(grid)["strips"]
    return sorted((s["class"], s["distance"], round(s["x"], 6), round(s["width"], 6)) for s in strips)


@pytest.mark.parametrize("flip", [False, True])
def test_measurement_and_planning_read_one_band_and_one_side(twin, flip: bool) -> None:
    grid, scene = twin
    grid = _flipped(grid) if flip else grid
    band = path_band(grid)
    layout = detect_layout(grid)
    assert layout.band == band and band.beds_towards_y == (-1 if flip else 1)
    # the planner's path edge is where the measurements start counting the distances from
    y_min, y_max = band.y_range(grid)
    assert (layout.path_y_min, layout.path_y_max) == (y_min, y_max)
    assert band.edge_y(grid) == (y_min if flip else y_max)
    width = scene["path"]["y_max"] - scene["path"]["y_min"]
    assert y_max - y_min == pytest.approx(width, abs=0.06)
    strips = measure_map(grid)["strips"]
    assert strips and all((s["y"] < y_min) if flip else (s["y"] > y_max) for s in strips)
    # measured on the beds' side of the band: the same widths as on the unflipped map
    if flip:
        assert _measured(grid) == _measured(twin[0])
    # every measured bed lies on a bed the planner found, every furrow on a furrow
    for s in strips:
        found = layout.beds if s["class"] == "planting_bed" else layout.furrows
        assert any(f.x_min - 0.05 <= s["x"] <= f.x_max + 0.05 for f in found), s


def test_a_row_with_few_known_cells_is_no_path_row_for_anyone(twin) -> None:
    """A fringe row (fewer than MIN_ROW_CELLS known cells, all paved path) beside the band is left
    out by measurement and planning alike."""
    grid, _ = twin
    band = path_band(grid)
    classes = grid.classes.copy()
    below = band.iy0 - 1
    classes[below] = UNKNOWN
    classes[below, : MIN_ROW_CELLS - 1] = GREENHOUSE.id("paved_path")
    fringe = SemanticGridMap(classes, grid.resolution, grid.origin, grid.class_table)
    assert path_band(fringe) == band
    assert detect_layout(fringe).band == band
    classes[below, :MIN_ROW_CELLS] = GREENHOUSE.id("paved_path")  # now it is a path row
    widened = SemanticGridMap(classes, grid.resolution, grid.origin, grid.class_table)
    assert path_band(widened) == PathBand(below, band.iy1, band.beds_towards_y)
    assert detect_layout(widened).band == path_band(widened)


def test_no_path_row_no_band() -> None:
    grid = SemanticGridMap(np.full((20, 30), GREENHOUSE.id("planting_bed"), np.int8), 0.05)
    assert path_band(grid) is None
    assert measure_map(grid) == {"path_band_found": False}
    with pytest.raises(ValueError, match="no paved path found"):
        detect_layout(grid)


@pytest.mark.parametrize("flip", [False, True])
def test_the_bed_yaw_puts_the_beds_where_the_band_rule_finds_them(twin, flip: bool) -> None:
    """Points of the map (four per known cell), turned: the yaw turns them back with the path at
    small y, the side the band rule puts it on."""
    grid, _ = twin
    grid = _flipped(grid) if flip else grid
    iy, ix = np.nonzero(grid.classes != UNKNOWN)
    x, y = grid.cell_to_world(iy, ix)
    rng = np.random.default_rng(0)
    xy = np.repeat(np.stack([x, y], 1), 4, axis=0) + rng.uniform(-0.025, 0.025, (4 * len(x), 2))
    classes = np.repeat(grid.classes[iy, ix].astype(np.int64), 4)
    turned = xy @ yaw_matrix(np.radians(30.0))[:2, :2].T
    theta = bed_yaw(turned, classes, GREENHOUSE)
    expected = -30.0 + (180.0 if flip else 0.0)
    assert np.degrees(np.angle(np.exp(1j * (theta - np.radians(expected))))) == pytest.approx(0.0, abs=1.0)
