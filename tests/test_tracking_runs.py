"""poses.orbslam_runs: the frames tracked several times, the run that agrees most with the
others mapped (mapping.tracking_runs, mapping.pipeline.track_and_fuse)."""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from types import SimpleNamespace

import numpy as np
import pytest

from core.config import ConfigError, to_typed
from mapping import pipeline, tracking_runs
from mapping.config import InferRGBDConfig
from mapping.pipeline import run
from mapping.tracking_runs import RecordedRun, disagreement, pick_run
from tests.test_mapping_pipeline import _config, write_floor_sequence

XS = np.arange(0.0, 1.01, 0.2)  # 6 frames 0.2 m apart: every one a keyframe
SQUARE = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])


def _recorded(xy: np.ndarray, loops: int = 0) -> RecordedRun:
    poses = np.repeat(np.eye(4)[None], len(xy), axis=0)
    poses[:, :2, 3] = xy
    final = SimpleNamespace(indices=np.arange(len(xy)), poses=poses, loop_events=loops)
    return RecordedRun({}, final, 0)


def _square(outward: float) -> RecordedRun:
    """The unit square's corners, each moved ``outward`` m away from its centre: no rigid motion
    brings it nearer the square, so its RMS distance from it is ``outward``."""
    centre = SQUARE.mean(axis=0)
    unit = (SQUARE - centre) / np.linalg.norm(SQUARE - centre, axis=1, keepdims=True)
    return _recorded(SQUARE + outward * unit)


def test_disagreement_is_the_rms_distance_left_after_the_rigid_fit() -> None:
    assert disagreement(_square(0.0), _square(0.01)) == pytest.approx(0.01)
    assert disagreement(_square(0.01), _square(0.05)) == pytest.approx(0.04)
    moved = _square(0.0)
    moved.final.poses[:, :3, 3] += [3.0, -2.0, 1.0]  # a rigid shift costs nothing
    assert disagreement(_square(0.0), moved) == pytest.approx(0.0, abs=1e-9)
    assert disagreement(_square(0.0), _recorded(SQUARE[:1])) == float("inf")  # one common frame


def test_the_run_nearest_the_others_is_kept_by_hand() -> None:
    """0 and 0.01 and 0.05 m out: summed distances 0.06, 0.05, 0.09, so the middle run."""
    kept, info = pick_run([_square(0.0), _square(0.01), _square(0.05)])
    assert kept == 1 and info["count"] == 3 and info["set_aside_without_loop"] == []
    assert info["mean_disagreement_m"] == pytest.approx([0.03, 0.025, 0.045])


def test_a_run_that_came_back_without_its_loop_is_set_aside(monkeypatch) -> None:
    monkeypatch.setattr(tracking_runs, "unclosed_revisit", lambda poses: (0, 3, 0.5, 25.0))
    runs = [_square(0.0), _square(0.01), _square(0.05)]
    runs[0].final.loop_events = runs[2].final.loop_events = 1  # run 1 alone closed no loop
    kept, info = pick_run(runs)
    assert kept == 0 and info["set_aside_without_loop"] == [1]  # 0 and 2 tie at 0.05: the first
    for r in runs:
        r.final.loop_events = 0
    assert pick_run(runs) == (1, {**info, "kept": 1, "set_aside_without_loop": []})  # none closed: all count


@dataclass
class ScriptedTracker:
    """Steps on the frames' true poses; ``finish`` stretches them by ``stretch`` about x = 0.5 m
    (the stand-in for one ORB-SLAM3 run). Records the frames it saw."""

    stretch: float
    fail_at: int | None = None
    failures: int = 0
    closed: bool = False
    seen: list[int] = field(default_factory=list)
    poses: list[np.ndarray] = field(default_factory=list)

    def step(self, frame):
        if frame.index == self.fail_at:
            raise RuntimeError("the ORB-SLAM3 process died (exit code -11)")
        self.seen.append(frame.index)
        self.poses.append(frame.pose)
        return frame.pose, True

    def finish(self):
        final = np.array(self.poses)
        final[:, 0, 3] = 0.5 + (final[:, 0, 3] - 0.5) * (1 + self.stretch)
        by_index = dict(zip(self.seen, final))
        return SimpleNamespace(indices=np.array(self.seen), poses=final, loop_events=1,
                               correction=lambda i, online: by_index[i] @ np.linalg.inv(online))

    def close(self):
        self.closed = True


def _scripted(monkeypatch, *trackers: ScriptedTracker) -> list[ScriptedTracker]:
    """``make_tracker`` hands out ``trackers`` in turn for ORB-SLAM3 (None, as ever, for given
    poses)."""
    queue = list(trackers)
    monkeypatch.setattr(
        pipeline, "make_tracker", lambda seq, cfg, mode, _: queue.pop(0) if mode == "orbslam3" else None
    )
    return queue


@pytest.fixture
def floor(tmp_path):
    return write_floor_sequence(tmp_path / "floor", XS, empty=(2,))


def _orbslam(tmp_path, floor, **over):
    return _config(tmp_path, floor, **{"poses.source": "orbslam3", "output.clouds": False, **over})


def test_three_runs_map_with_the_middle_one_and_fuse_each_keyframe_once(tmp_path, floor, monkeypatch, caplog):
    trackers = [ScriptedTracker(0.0), ScriptedTracker(0.01), ScriptedTracker(0.1)]
    queue = _scripted(monkeypatch, *trackers)
    with caplog.at_level(logging.INFO):
        result = run(_orbslam(tmp_path, floor))
    assert not queue and all(t.seen == [0, 1, 3, 4, 5] for t in trackers)  # frame 2 has no depth
    runs = result.metrics["tracking"]["runs"]
    assert runs["count"] == 3 and runs["kept"] == 1
    kept = [0.5 + (x - 0.5) * 1.01 for x in np.delete(XS, 2)]
    np.testing.assert_allclose([P[0, 3] for P in result.trajectory.poses], kept)
    assert result.metrics["keyframes"] == 5 and result.metrics["skipped"]["empty_depth"] == 1
    assert "ORB-SLAM3: 3 runs, mean disagreement" in caplog.text and "run 2 kept" in caplog.text


def test_one_run_tracks_and_fuses_in_one_pass(tmp_path, floor, monkeypatch):
    queue = _scripted(monkeypatch, ScriptedTracker(0.1), ScriptedTracker(0.0))
    result = run(_orbslam(tmp_path, floor, **{"poses.orbslam_runs": 1}))
    assert len(queue) == 1 and "runs" not in result.metrics["tracking"]
    np.testing.assert_allclose(result.trajectory.poses[-1][0, 3], 0.5 + 0.5 * 1.1)


def test_the_online_mapper_gets_each_keyframe_once(tmp_path, floor, monkeypatch):
    _scripted(monkeypatch, ScriptedTracker(0.0), ScriptedTracker(0.0), ScriptedTracker(0.0))
    over = {"fusion.rho": 0, "online.enabled": True, "online.align_distance": 10.0}
    best = run(_orbslam(tmp_path / "runs", floor, **over))
    once = run(_config(tmp_path / "given", floor, **{**over, "output.clouds": False}))
    assert best.metrics["tracking"]["runs"]["count"] == 3
    assert best.metrics["points_fused"] == once.metrics["points_fused"]
    np.testing.assert_array_equal(best.grid.classes, once.grid.classes)


def test_a_run_that_fails_closes_its_tracker_and_stops_the_mapping(tmp_path, floor, monkeypatch):
    broken = ScriptedTracker(0.0, fail_at=3)
    _scripted(monkeypatch, ScriptedTracker(0.0), broken, ScriptedTracker(0.0))
    with pytest.raises(RuntimeError, match="exit code -11"):
        run(_orbslam(tmp_path, floor))
    assert broken.closed


def test_the_run_count_is_checked():
    with pytest.raises(ConfigError, match="poses.orbslam_runs"):
        to_typed({"poses": {"orbslam_runs": 0}}, InferRGBDConfig)
