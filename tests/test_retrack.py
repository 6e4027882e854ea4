"""poses.orbslam_retries: a run whose tracker closed no loop on a drive that came back is
tracked again, and the last attempt is the one kept (mapping.pipeline.track_and_fuse)."""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np
import pytest

from core.config import ConfigError, to_typed
from mapping import pipeline
from mapping.config import InferRGBDConfig
from mapping.pipeline import run
from tests.test_mapping_pipeline import _config, write_floor_sequence

XS = np.arange(0.0, 1.01, 0.2)  # 6 frames 0.2 m apart: every one a keyframe
REVISIT = (0, 5, 0.5, 25.0)  # what the patched unclosed_revisit claims: frame 0's place again at frame 5


@dataclass
class ScriptedTracker:
    """Steps on the frames' true poses; ``finish`` moves them by ``shift`` m along x and reports
    ``loops`` loop events (the stand-in for one ORB-SLAM3 run)."""

    shift: float
    loops: int
    failures: int = 0
    indices: list[int] = field(default_factory=list)
    poses: list[np.ndarray] = field(default_factory=list)

    def step(self, frame):
        self.indices.append(frame.index)
        self.poses.append(frame.pose)
        return frame.pose, True

    def finish(self):
        moved = np.array(self.poses)
        moved[:, 0, 3] += self.shift
        final = {i: P for i, P in zip(self.indices, moved)}
        return _Final(np.array(self.indices), moved, self.loops, final)


@dataclass
class _Final:
    indices: np.ndarray
    poses: np.ndarray
    loop_events: int
    by_index: dict

    def correction(self, index: int, online: np.ndarray) -> np.ndarray:
        return self.by_index[index] @ np.linalg.inv(online)


@pytest.fixture
def floor(tmp_path):
    return write_floor_sequence(tmp_path / "floor", XS)


def _scripted(monkeypatch, *trackers: ScriptedTracker) -> list[ScriptedTracker]:
    """``make_tracker`` hands out ``trackers`` in turn for ORB-SLAM3 (None, as ever, for given
    poses); every final trajectory 'came back'."""
    queue = list(trackers)
    monkeypatch.setattr(
        pipeline, "make_tracker", lambda seq, cfg, mode, _: queue.pop(0) if mode == "orbslam3" else None
    )
    monkeypatch.setattr(pipeline, "unclosed_revisit", lambda poses: REVISIT)
    return queue


def _orbslam(tmp_path, floor, **over):
    return _config(tmp_path, floor, **{"poses.source": "orbslam3", "output.clouds": False, **over})


def _shift_of(result) -> float:
    """Mean x offset of the kept poses from the true ones (frame k at x = XS[k])."""
    return float(np.mean([P[0, 3] for P in result.trajectory.poses] - XS))


def test_a_run_without_its_loop_is_tracked_again_and_the_second_kept(tmp_path, floor, monkeypatch, caplog):
    queue = _scripted(monkeypatch, ScriptedTracker(0.3, loops=0), ScriptedTracker(0.0, loops=1))
    with caplog.at_level(logging.WARNING):
        result = run(_orbslam(tmp_path / "retried", floor))
    reference = run(_config(tmp_path / "given", floor, **{"output.clouds": False}))
    assert not queue  # both trackers used
    tracking = result.metrics["tracking"]
    assert tracking["attempts"] == 2 and tracking["loop_events"] == 1 and "unclosed_revisit" not in tracking
    missed = {"frames": [0, 5], "distance_m": 0.5, "travelled_m": 25.0}
    assert tracking["unclosed_in_discarded_attempts"] == [missed]
    assert _shift_of(result) == pytest.approx(0.0)  # the second attempt's poses, not the first's 0.3 m
    np.testing.assert_array_equal(result.grid.classes, reference.grid.classes)
    assert result.metrics["keyframes"] == reference.metrics["keyframes"] == len(XS)  # nothing fused twice
    assert result.timings["discarded_attempts"] > 0
    assert "no loop closed between frames 0 and 5: tracking the sequence again (retry 1 of 1" in caplog.text


def test_when_every_attempt_misses_the_last_is_kept_and_says_so(tmp_path, floor, monkeypatch):
    _scripted(monkeypatch, ScriptedTracker(0.3, loops=0), ScriptedTracker(0.1, loops=0))
    tracking = (result := run(_orbslam(tmp_path, floor))).metrics["tracking"]
    assert tracking["attempts"] == 2 and len(tracking["unclosed_in_discarded_attempts"]) == 1
    assert tracking["unclosed_revisit"]["frames"] == [0, 5]  # the kept run's warning stays
    assert _shift_of(result) == pytest.approx(0.1)


def test_no_retries_keeps_the_first_run(tmp_path, floor, monkeypatch):
    queue = _scripted(monkeypatch, ScriptedTracker(0.3, loops=0), ScriptedTracker(0.0, loops=1))
    result = run(_orbslam(tmp_path, floor, **{"poses.orbslam_retries": 0}))
    assert len(queue) == 1 and result.metrics["tracking"]["attempts"] == 1
    assert "unclosed_revisit" in result.metrics["tracking"] and "discarded_attempts" not in result.timings
    assert _shift_of(result) == pytest.approx(0.3)


def test_the_online_mapper_starts_afresh_on_a_retry(tmp_path, floor, monkeypatch):
    """The online mapper sums keyframes at their online poses: a retry must not add them twice."""
    _scripted(monkeypatch, ScriptedTracker(0.3, loops=0), ScriptedTracker(0.0, loops=1))
    over = {"fusion.rho": 0, "online.enabled": True, "online.align_distance": 10.0}
    retried = run(_orbslam(tmp_path / "retried", floor, **over))
    once = run(_config(tmp_path / "given", floor, **{**over, "output.clouds": False}))
    assert retried.metrics["tracking"]["attempts"] == 2
    assert retried.metrics["points_fused"] == once.metrics["points_fused"]
    np.testing.assert_array_equal(retried.grid.classes, once.grid.classes)


def test_the_retry_count_is_checked():
    with pytest.raises(ConfigError, match="poses.orbslam_retries"):
        to_typed({"poses": {"orbslam_retries": -1}}, InferRGBDConfig)
