"""Several ORB-SLAM3 runs over the same frames, and the one to map with (``poses.orbslam_runs``).

ORB-SLAM3's threads race, so every run over the same frames gives another trajectory; now and
then one is centimetres worse than the rest, or closes no loop where the drive came back
(docs/experiments/2026-12-24-orbslam3-runs.md). No ground truth tells which, but the runs
tell on each other: the run that agrees most with the others (the medoid, by the RMS distance
of camera centres after the best rigid fit) is seldom the bad one. So the frames are tracked
``orbslam_runs`` times without fusing, and the kept run is replayed into the mapping loop
(``RecordedRun.replay``), which fuses each keyframe once.
"""

from __future__ import annotations

import itertools
import logging
from collections.abc import Callable, Iterable
from dataclasses import dataclass

import numpy as np
from tqdm import tqdm

from mapping.odometry import trajectory_errors, unclosed_revisit
from mapping.readers import Frame

log = logging.getLogger(__name__)

Step = tuple[np.ndarray, bool] | None  # what a tracker's step gives: (pose, is_keyframe) or no pose


@dataclass
class RecordedRun:
    """One tracking run: ``step``'s answer per frame index, ``finish``'s final trajectory
    (``mapping.orbslam.ORBSLAM3Trajectory``) and the tracker's failure count."""

    steps: dict[int, Step]
    final: object
    failures: int

    def replay(self) -> ReplayedTracker:
        """A tracker that answers as this run did (the mapping loop's ``tracker``)."""
        return ReplayedTracker(self)

    def final_poses(self) -> dict[int, np.ndarray]:
        """Final camera pose by frame index."""
        return {int(i): P for i, P in zip(self.final.indices, self.final.poses)}

    def came_back_without_loop(self) -> bool:
        """The final trajectory returns to an earlier place and no loop was closed
        (``mapping.odometry.unclosed_revisit``)."""
        return self.final.loop_events == 0 and unclosed_revisit(np.asarray(self.final.poses)) is not None


class ReplayedTracker:
    """``step`` / ``finish`` / ``failures`` of a recorded run, frame for frame."""

    def __init__(self, run: RecordedRun) -> None:
        self.run = run
        self.failures = run.failures

    def step(self, frame: Frame) -> Step:
        return self.run.steps.get(frame.index)

    def finish(self):
        return self.run.final


def record_run(tracker, frames: Iterable[Frame], total: int, label: str) -> RecordedRun:
    """Track ``frames`` with ``tracker`` (frames without depth are not given to it, as in the
    mapping loop) and finish it; closes the tracker on an error."""
    steps: dict[int, Step] = {}
    try:
        for frame in tqdm(frames, total=total, desc=label, unit="frame"):
            if (frame.depth > 0).any():
                steps[frame.index] = tracker.step(frame)
        final = tracker.finish()
    except BaseException:
        tracker.close()
        raise
    return RecordedRun(steps, final, tracker.failures)


def disagreement(a: RecordedRun, b: RecordedRun) -> float:
    """RMS distance (m) between the two runs' camera centres over the frames both placed,
    after the best rigid fit of one onto the other; inf with fewer than two such frames."""
    pa, pb = a.final_poses(), b.final_poses()
    common = sorted(set(pa) & set(pb))
    if len(common) < 2:
        return float("inf")
    both = [np.array([poses[i] for i in common]) for poses in (pa, pb)]
    return trajectory_errors(*both)["ate_rmse_m"]


def pick_run(runs: list[RecordedRun]) -> tuple[int, dict]:
    """The run to map with, and what decided it.

    Runs that came back to an earlier place without closing a loop are set aside while another
    run closed its loop; of the rest, the one with the smallest summed ``disagreement`` with the
    others is kept (the first on a tie, as with two)."""
    unclosed = [k for k, r in enumerate(runs) if r.came_back_without_loop()]
    candidates = [k for k in range(len(runs)) if k not in unclosed] or list(range(len(runs)))
    D = np.zeros((len(runs), len(runs)))
    for a, b in itertools.combinations(range(len(runs)), 2):
        D[a, b] = D[b, a] = disagreement(runs[a], runs[b])
    spread = D[np.ix_(candidates, candidates)].sum(axis=1) / max(len(candidates) - 1, 1)
    kept = candidates[int(np.argmin(spread))]
    return kept, {
        "count": len(runs),
        "kept": kept,
        "set_aside_without_loop": unclosed if len(candidates) < len(runs) else [],
        "mean_disagreement_m": [round(float(d), 4) for d in D.sum(axis=1) / max(len(runs) - 1, 1)],
    }


def best_of_runs(
    new_tracker: Callable[[], object], frames: Callable[[], Iterable[Frame]], total: int, count: int
) -> tuple[RecordedRun, dict]:
    """Track the frames ``count`` times (``new_tracker()`` each time, ``frames()`` read anew)
    and return the kept run (``pick_run``) with what decided it."""
    runs = [record_run(new_tracker(), frames(), total, f"ORB-SLAM3 run {k + 1}/{count}")
            for k in range(count)]
    kept, info = pick_run(runs)
    log.info("ORB-SLAM3: %d runs, mean disagreement %s m; run %d kept%s", count,
             info["mean_disagreement_m"], kept + 1,
             f" (set aside, no loop closed: {[k + 1 for k in info['set_aside_without_loop']]})"
             if info["set_aside_without_loop"] else "")
    return runs[kept], info
