"""The ORB-SLAM3 repeatability benchmark's figures (benchmarks/bench_orbslam3.py): known answers."""

from __future__ import annotations

from pathlib import Path

import pytest

from benchmarks.bench_orbslam3 import Sequence, run_figures, sequence_rows

SURVEY = Sequence("twin survey", Path("x"), "bundle", 0.05)


def _run(ate: float, miou: float | None, fps: float = 10.0) -> dict:
    return {"ate_m": ate, "ate_max_m": 2 * ate, "rpe_mm_per_frame": 1.0, "miou": miou, "frames": 100,
            "frames_per_s": fps}


def test_run_figures_take_the_segmentation_out_of_the_rate() -> None:
    metrics = {"trajectory": {"ate_rmse_m": 0.02, "ate_max_m": 0.05, "rpe_trans_rmse_m_per_frame": 0.003},
               "map": {"miou": 0.9}, "frames_tracked": 200, "tracking": {"loop_events": 2, "jumps": 1}}
    fig = run_figures(metrics, {"total": 50.0, "semantics": 10.0})
    assert fig["frames_per_s"] == pytest.approx(5.0) and fig["rpe_mm_per_frame"] == pytest.approx(3.0)
    assert fig["ate_m"] == 0.02 and fig["miou"] == 0.9 and fig["loop_events"] == 2 and fig["attempts"] == 1
    assert fig["path_laid_flat"] is False and fig["excursions_repaired"] == 0
    assert run_figures({"frames_tracked": 0}, {"total": 1.0})["miou"] is None  # no truth to score against


def test_sequence_rows_count_the_runs_within_each_goal() -> None:
    runs = [_run(0.02, 0.915), {**_run(0.06, 0.88), "path_laid_flat": True},
            {**_run(0.03, 0.925), "attempts": 2, "excursions_repaired": 1}]
    ate, miou, rate = sequence_rows(SURVEY, runs, reference_miou=0.93)
    assert ate["ours"] == pytest.approx(3.0) and "2/3 within the goal" in ate["note"]
    assert "tracked again (no loop closed) in 1/3; path plane laid flat in 1/3" in ate["note"]
    assert ate["note"].endswith("frames put back from an excursion 0, 0, 1")
    assert miou["ours"] == pytest.approx(0.915) and miou["reference"] == 0.93
    assert "2/3 within 0.02" in miou["note"]  # 0.015 and 0.005 below; 0.05 is not
    assert rate["ours"] == pytest.approx(10.0) and rate["unit"] == "frames/s"


def test_sequence_rows_without_a_map_reference_have_no_map_row() -> None:
    rows = sequence_rows(SURVEY, [_run(0.02, None)], reference_miou=None)
    assert [r["unit"] for r in rows] == ["cm", "frames/s"]
