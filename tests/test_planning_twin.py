"""Planning on the digital twin's true rasters (skipped where datasets.synthetic is absent)."""

from __future__ import annotations

import pytest

from planning.greenhouse import detect_layout

synthetic = pytest.importorskip("datasets.synthetic")


@pytest.fixture(scope="module")
def small_greenhouse():
    from datasets.synthetic.config import GreenhouseConfig

    gh = synthetic.build_greenhouse(GreenhouseConfig(seed=3, hall_width=12.0, hall_length=10.0))
    return gh.true_raster(0.05), gh.scene_dict()


def test_layout_matches_the_twin_scene(small_greenhouse) -> None:
    grid, scene = small_greenhouse
    layout = detect_layout(grid)
    assert len(layout.beds) == scene["bed_count"]
    for bed, truth in zip(layout.beds, scene["beds"]):
        assert bed.index == truth["index"]
        assert bed.x_min == pytest.approx(truth["x_min"], abs=0.1)
        assert bed.x_max == pytest.approx(truth["x_max"], abs=0.1)
    assert layout.path_y_min == pytest.approx(scene["path"]["y_min"], abs=0.06)
    assert layout.path_y_max == pytest.approx(scene["path"]["y_max"], abs=0.06)
