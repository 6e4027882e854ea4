"""benchmarks/bench_geometry.py's table: known answers on hand-made figures."""

from __future__ import annotations

import pytest

from benchmarks.bench_geometry import table_rows


def test_rows_give_error_ratios_goals_and_the_observed_areas() -> None:
    on = {"miou": 0.9, "furrow_mre": 0.04, "bed_mre": None, "pole_mre": None, "furrow_iou": 0.8,
          "geometry_s": 0.05, "terrain_sums_s": 3.0, "observed_m2": 180.0}
    off = {"miou": 0.8, "furrow_mre": 0.12, "bed_mre": None, "pole_mre": None, "furrow_iou": 0.6,
           "observed_m2": 182.5}
    rows = {r["measure"].split(": ")[1]: r for r in table_rows("demo_survey", "quick model", on, off)}
    assert set(rows) == {"map mIoU", "furrow IoU", "furrow width MRE"}  # no bed or pole figures
    assert rows["map mIoU"]["ratio"] == pytest.approx(0.2 / 0.1)  # 1 - IoU off / on
    assert rows["furrow width MRE"]["ratio"] == pytest.approx(3.0)
    assert rows["map mIoU"]["goal"] == ">= 0.90" and rows["furrow width MRE"]["goal"] == "<= 0.05"
    assert rows["map mIoU"]["note"] == (
        "conversion 0.05 s, summing the cloud 3.00 s; observed 180.0 m^2 (off: 182.5 m^2)"
    )
    assert rows["furrow IoU"]["note"] is None
    case = table_rows("flat_beds", "true labels", on, off)
    assert case[0]["goal"] == "on >= off - 0.01"
