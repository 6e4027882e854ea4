"""What ``viewer=rerun`` shows of a mapping run (``core.viewer``; docs/mapping.md, "Live view").

Per keyframe: the camera at its pose with its image and predicted labels, a subsample of the
keyframe's fused points, the camera centres so far. Every ``rerun.grid_every`` keyframes, a
provisional grid map: the pipeline's own alignment and rasterization run on the subsample (the
noise filter, weights and geometry only come at the end), whose transform also sets the input
frame upright in the 3D view. At the end: the map, the final trajectory and a subsample of the
final map-frame cloud in place of the per-keyframe ones.
"""

from __future__ import annotations

import logging
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from core.gridmap import SemanticGridMap
from core.viewer import UNSEEN, Viewer, open_viewer
from mapping.cloud import SemanticCloud
from mapping.config import InferRGBDConfig
from mapping.readers import Frame, RGBDSequence
from mapping.semantics import PixelSemantics, SemanticSource

if TYPE_CHECKING:  # mapping.pipeline imports this module
    from mapping.pipeline import Timer, Trajectory

log = logging.getLogger(__name__)

#: Points of the cloud sample the provisional map's ground plane and bed yaw are fitted on.
PROVISIONAL_SAMPLE = 20_000
#: Most logged points kept for the provisional map: beyond it every keyframe's are thinned, so
#: that the view's memory and the map's cost stay bounded however long the drive.
SAMPLE_CAP = 400_000


def label_image(sem: PixelSemantics, scale: int) -> np.ndarray:
    """Class ids ``(ceil(H / scale), ceil(W / scale))`` of every ``scale``-th pixel: the labels
    of a label source, else the argmax of the scores' grid; ``UNSEEN`` where ``valid`` is False."""
    H, W = sem.image_size
    rows, cols = np.arange(0, H, scale), np.arange(0, W, scale)
    if sem.labels is not None:
        labels = sem.labels[np.ix_(rows, cols)].astype(np.int64)
    else:
        _, h, w = sem.scores.shape
        labels = sem.scores.argmax(axis=0)[np.ix_(rows * h // H, cols * w // W)]
    if sem.valid is not None:
        labels = np.where(sem.valid[np.ix_(rows, cols)], labels, UNSEEN)
    return labels


def thin(cloud: SemanticCloud, cap: int) -> SemanticCloud:
    """``cloud`` with every other point of each chunk dropped until it holds at most ``cap``."""
    while len(cloud) > cap:
        cloud = SemanticCloud([c.subset(np.arange(0, len(c), 2)) for c in cloud.chunks])  # copies: frees
    return cloud


def spread(n: int, m: int) -> np.ndarray:
    """``min(n, m)`` indices spread evenly over ``range(n)``."""
    return np.linspace(0, n - 1, min(n, m)).astype(np.int64) if n else np.zeros(0, np.int64)


class MapView:
    """Feeds a ``Viewer`` from the frame loop (``keyframe``) and the end (``finish``) of
    ``mapping.pipeline.run``; their time goes to the run's ``viewer`` and ``viewer_end`` stages."""

    def __init__(
        self, viewer: Viewer, cfg: InferRGBDConfig, source: SemanticSource, K: np.ndarray, timer: Timer
    ) -> None:
        self.viewer, self.cfg, self.source, self.timer = viewer, cfg, source, timer
        s = cfg.rerun.image_scale
        self.K = np.diag([1 / s, 1 / s, 1.0]) @ K
        self.sample = SemanticCloud()  # the logged points of each keyframe (input frame), thinned
        self.centres: list[np.ndarray] = []  # camera centres of the tracked frames so far
        self.keyframes = 0
        # the trajectory is logged in pieces of rerun.grid_every keyframes, each re-logged as it
        # grows: a recording that grows with the drive, not with its square
        self.piece_start = 0

    def keyframe(
        self, frame: Frame, pose: np.ndarray, sem: PixelSemantics, cloud: SemanticCloud, traj: Trajectory
    ) -> None:
        """Log a fused keyframe: ``cloud``'s last chunk when it is this keyframe's (the online
        mapper keeps none), ``traj`` the poses so far (``mapping.pipeline.Trajectory``)."""
        if not self.viewer.enabled:
            return
        with self.timer("viewer"):
            v, r = self.viewer, self.cfg.rerun
            v.time(frame.index)
            v.camera(
                "world/input/camera",
                frame.rgb[:: r.image_scale, :: r.image_scale],
                label_image(sem, r.image_scale),
                pose,
                self.K,
            )
            self.centres += [P[:3, 3] for P in traj.poses[len(self.centres) :]]
            v.line(_piece_entity(self.keyframes // r.grid_every), np.array(self.centres[self.piece_start :]))
            self.keyframes += 1
            if cloud.chunks and cloud.chunks[-1].keyframe == frame.index:
                chunk = cloud.chunks[-1].subset(spread(len(cloud.chunks[-1]), r.cloud_points))
                v.points(_cloud_entity(frame.index), chunk.points, chunk.scores.argmax(axis=1))
                self.sample = thin(SemanticCloud([*self.sample.chunks, chunk]), SAMPLE_CAP)
            if self.keyframes % r.grid_every == 0:
                self.piece_start = len(self.centres) - 1  # the next piece starts where this one ends
                if self.sample.chunks:
                    with self.timer("viewer_grid"):  # part of ``viewer``, timed apart for its cost
                        self._provisional_grid(traj)

    def _provisional_grid(self, traj: Trajectory) -> None:
        # mapping.pipeline imports this module: its steps are imported when first used
        from mapping.pipeline import Timer, alignment, rasterize

        # no path plane: a provisional grid is not levelled (and its plane would warn on every grid)
        cfg = replace(
            self.cfg, align=replace(self.cfg.align, sample_points=PROVISIONAL_SAMPLE, level_keyframes=False)
        )
        try:
            T, _ = alignment(self.sample, traj, self.source, cfg=cfg, timer=Timer())
            classes, spec, _ = rasterize(self.sample.transformed(T), self.source, cfg, Timer())
        except ValueError as err:  # e.g. no point in the height band yet: the view waits, mapping goes on
            log.info("live view: no provisional map at %d keyframes (%s)", self.keyframes, err)
            return
        self.viewer.transform("world/input", T)
        centres = np.array(self.centres) @ T[:3, :3].T + T[:3, 3]
        self.viewer.grid(
            "map/grid",
            classes.reshape(spec.shape),
            spec.origin,
            spec.resolution,
            {"trajectory": centres[:, :2]},
        )

    def finish(
        self, grid: SemanticGridMap, cloud: SemanticCloud, traj: Trajectory, map_from_input: np.ndarray
    ) -> None:
        """Log the map, the final poses (``traj``, input frame) and ``cloud`` (map frame), and
        close the recording."""
        if not self.viewer.enabled:
            return
        with self.timer("viewer_end"):
            v = self.viewer
            v.time(traj.indices[-1])
            v.transform("world/input", map_from_input)
            centres = np.array([P[:3, 3] for P in traj.poses])
            for piece in range(-(-self.keyframes // self.cfg.rerun.grid_every)):
                v.clear(_piece_entity(piece))
            v.line("world/input/trajectory", centres)
            for chunk in self.sample.chunks:
                v.clear(_cloud_entity(chunk.keyframe))
            if len(cloud):
                points, scores = cloud.sample(self.cfg.rerun.cloud_points * len(self.sample.chunks))
                v.points("world/map/cloud", points, scores.argmax(axis=1))
            xy = (centres @ map_from_input[:3, :3].T + map_from_input[:3, 3])[:, :2]
            v.grid("map/grid", grid.classes, grid.origin, grid.resolution, {"trajectory": xy})
            v.close()


def _cloud_entity(keyframe: int) -> str:
    return f"world/input/cloud/{keyframe:06d}"


def _piece_entity(piece: int) -> str:
    return f"world/input/trajectory/{piece:05d}"


def open_map_view(
    cfg: InferRGBDConfig, out_dir: Path, seq: RGBDSequence, source: SemanticSource, timer: Timer
) -> MapView:
    """The view of ``cfg.viewer`` for this run (a recording defaults to ``out_dir/live.rrd``);
    a recording that cannot be written stops the run here."""
    viewer = open_viewer(cfg.viewer, cfg.rerun, out_dir / "live.rrd", source.class_table)
    return MapView(viewer, cfg, source, seq.intrinsics.K, timer)
