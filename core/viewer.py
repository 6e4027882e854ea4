"""Live view of a run with rerun (``viewer=rerun``; docs/mapping.md, "Live view").

``open_viewer`` gives a ``Viewer`` whose calls do nothing (``viewer=none``, the default) or a
``RerunViewer`` that logs plain arrays (images, label images, points with class ids, poses,
grids in map metres) to a recording file, a viewer it starts, or a running viewer. rerun-sdk is
imported only here and only for ``viewer=rerun``, so nothing else needs it installed.

Entities: ``world`` is the map frame (z up); ``world/input`` the frame the poses are given in,
placed in the map frame by its transform; ``map/...`` and ``plan/...`` are 2D grid images with
lines drawn over them in their pixels. Class ids are those of the class table, logged once as an
annotation context on ``/``; unknown cells and pixels without a label are ``UNSEEN``.
"""

from __future__ import annotations

import logging
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from core.classes import IGNORE_LABEL, UNKNOWN_COLOUR, ClassTable
from core.config import require

log = logging.getLogger(__name__)

VIEWERS = ("none", "rerun")
APPLICATION_ID = "greenhouse"
#: Class id of unknown grid cells and unlabelled pixels in the recording (ids must be >= 0).
UNSEEN = IGNORE_LABEL
#: Timeline of the mapping run: the frame index.
TIMELINE = "frame"


@dataclass
class RerunConfig:
    """Where ``viewer=rerun`` sends its data and how much of it.

    ``recording``: an ``.rrd`` file (null: ``live.rrd`` in the run's output folder, unless the
    data goes to a viewer: ``spawn`` or ``connect``); ``connect``: the URL of a running viewer,
    ``rerun+http://HOST:9876/proxy``. ``grid_every``: keyframes between updates of the growing
    grid map; ``cloud_points``: points of each keyframe's cloud logged; ``image_scale``: camera
    images and their labels logged at 1/``image_scale`` of the frame's size."""

    recording: str | None = None
    spawn: bool = False
    connect: str | None = None
    grid_every: int = 20
    cloud_points: int = 2000
    image_scale: int = 4

    def __post_init__(self) -> None:
        require(self.grid_every >= 1, "rerun.grid_every", "must be >= 1")
        require(self.cloud_points >= 1, "rerun.cloud_points", "must be >= 1")
        require(self.image_scale >= 1, "rerun.image_scale", "must be >= 1")


def check_viewer(kind: str) -> None:
    """``viewer`` must be one of ``VIEWERS``."""
    require(kind in VIEWERS, "viewer", f"must be one of {', '.join(VIEWERS)}")


class Viewer:
    """``viewer=none``: every call does nothing. ``RerunViewer`` logs them."""

    enabled = False

    def time(self, frame: int | None) -> None:
        """Later calls are logged at frame ``frame`` of the ``TIMELINE``; None: as static data,
        shown at every time (a run's final results)."""

    def camera(
        self,
        entity: str,
        rgb: np.ndarray,
        labels: np.ndarray | None,
        parent_from_camera: np.ndarray,
        K: np.ndarray,
    ) -> None:
        """A pinhole camera at its pose with its image and label image (same size; ``K`` theirs)."""

    def points(self, entity: str, points: np.ndarray, classes: np.ndarray) -> None:
        """``(N, 3)`` points coloured by their class ids."""

    def line(self, entity: str, points: np.ndarray) -> None:
        """A 3D line strip through ``(N, 3)`` points."""

    def transform(self, entity: str, parent_from_child: np.ndarray) -> None:
        """Place ``entity`` (and what is below it) in its parent's frame by a 4x4 rigid transform."""

    def grid(
        self,
        entity: str,
        classes: np.ndarray,
        origin: tuple[float, float],
        resolution: float,
        lines: dict[str, np.ndarray] | None = None,
    ) -> None:
        """A grid map ``classes[iy, ix]`` (``UNKNOWN`` unseen; row 0 the smallest y, drawn at the
        bottom) and 2D lines through ``(N, 2)`` map points over it, each as ``entity/<name>``."""

    def clear(self, entity: str) -> None:
        """Remove what ``entity`` shows from now on."""

    def close(self) -> None:
        """Send everything logged (the recording file is complete after it)."""


class RerunViewer(Viewer):
    """Logs to one rerun recording stream (see ``open_viewer``)."""

    enabled = True

    def __init__(self, stream, class_table: ClassTable) -> None:
        import rerun as rr

        self.rr, self.stream, self.static = rr, stream, False
        self.cameras: set[str] = set()
        labels = [
            (k, name, tuple(colour))
            for k, (name, colour) in enumerate(zip(class_table.names, class_table.palette))
        ]
        labels.append((UNSEEN, "unknown", UNKNOWN_COLOUR))
        stream.log("/", rr.AnnotationContext(labels), static=True)
        stream.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)

    def time(self, frame: int | None) -> None:
        self.static = frame is None
        if frame is not None:
            self.stream.set_time(TIMELINE, sequence=int(frame))

    def _log(self, entity: str, *archetypes) -> None:
        self.stream.log(entity, *archetypes, static=self.static)

    def camera(self, entity, rgb, labels, parent_from_camera, K) -> None:
        rr, h, w = self.rr, rgb.shape[0], rgb.shape[1]
        self.transform(entity, parent_from_camera)
        if entity not in self.cameras:  # the intrinsics stay: logged once, shown at every time
            self.stream.log(entity, rr.Pinhole(image_from_camera=K, resolution=[w, h]), static=True)
            self.cameras.add(entity)
        self._log(f"{entity}/image", rr.Image(np.ascontiguousarray(rgb)).compress(jpeg_quality=85))
        if labels is not None:
            self._log(f"{entity}/labels", rr.SegmentationImage(_ids(labels)))

    def points(self, entity, points, classes) -> None:
        self._log(entity, self.rr.Points3D(np.asarray(points, np.float32), class_ids=_ids(classes)))

    def line(self, entity, points) -> None:
        self._log(entity, self.rr.LineStrips3D([np.asarray(points, np.float32)]))

    def transform(self, entity, parent_from_child) -> None:
        T = np.asarray(parent_from_child, np.float64)
        self._log(entity, self.rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))

    def grid(self, entity, classes, origin, resolution, lines=None) -> None:
        ny = classes.shape[0]
        self._log(entity, self.rr.SegmentationImage(_ids(classes[::-1])))
        for name, xy in (lines or {}).items():
            xy = np.asarray(xy, np.float64).reshape(-1, 2)
            # pixel coordinates of the flipped image: columns along x, rows down from the largest y
            uv = np.column_stack(
                [(xy[:, 0] - origin[0]) / resolution, ny - (xy[:, 1] - origin[1]) / resolution]
            )
            self._log(f"{entity}/{name}", self.rr.LineStrips2D([uv.astype(np.float32)]))

    def clear(self, entity) -> None:
        self._log(entity, self.rr.Clear(recursive=False))

    def close(self) -> None:
        try:
            self.stream.flush()
        except RuntimeError as err:  # a viewer gone (closed, or never up): the run's own files still count
            log.warning("rerun: %s", _reason(err))
        self.stream.disconnect()


def _ids(classes: np.ndarray) -> np.ndarray:
    """Class ids as rerun takes them: unknown (negative) and ids past the table as ``UNSEEN``."""
    a = np.asarray(classes)
    return np.where((a < 0) | (a > UNSEEN), UNSEEN, a).astype(np.uint8)


def open_viewer(kind: str, cfg: RerunConfig, default_recording: Path, class_table: ClassTable) -> Viewer:
    """The viewer of ``viewer=KIND``; for ``rerun``, streaming to ``cfg.recording`` (or
    ``default_recording`` when neither ``spawn`` nor ``connect`` is set), a spawned viewer and
    ``cfg.connect``. A recording that cannot be written or a bad URL is a ``ValueError`` naming
    the key, raised here, before the run does any work."""
    check_viewer(kind)
    if kind == "none":
        return Viewer()
    try:
        import rerun as rr
    except ImportError as err:
        raise ValueError(f"viewer: rerun needs rerun-sdk (requirements.txt): {err}") from None
    recording = cfg.recording or (None if cfg.spawn or cfg.connect else str(default_recording))
    sinks = []
    if recording is not None:
        path = Path(recording)
        try:  # created here, so that a path that cannot be written stops the run before it starts
            if not path.parent.exists():
                path.parent.mkdir(parents=True)
            path.open("wb").close()
        except OSError as err:
            raise ValueError(f"rerun.recording: cannot write {path} ({_reason(err)})") from None
        sinks.append(rr.FileSink(str(path)))
    if cfg.connect:
        try:
            sinks.append(rr.GrpcSink(cfg.connect))
        except RuntimeError as err:  # what rerun raises for a URL it cannot parse
            raise ValueError(f"rerun.connect: {_reason(err)}") from None
    stream = rr.RecordingStream(APPLICATION_ID)
    if cfg.spawn:
        # the viewer comes with rerun-sdk beside this interpreter, on PATH only in an activated venv
        beside = Path(sys.executable).with_name("rerun")
        executable = str(beside) if beside.is_file() else None
        try:
            rr.spawn(connect=False, executable_path=executable, recording=stream)
        except RuntimeError as err:
            raise ValueError(f"rerun.spawn: {_reason(err)}") from None
        sinks.append(rr.GrpcSink())
    stream.set_sinks(*sinks)
    return RerunViewer(stream, class_table)


def _reason(err: BaseException) -> str:
    return err.strerror if isinstance(err, OSError) and err.strerror else " ".join(str(err).split())


def merge_recordings(paths: list[Path], out: Path) -> Path:
    """Write the chunks of the recordings ``paths`` into one recording ``out`` (the demo: the
    map's and the plan's, each written by its own command)."""
    from rerun.chunk import LazyChunkStream, RrdReader

    readers = [RrdReader(p) for p in paths]
    first = readers[0].recordings()[0]
    merged = LazyChunkStream.merge(*(r.stream() for r in readers))
    out.parent.mkdir(parents=True, exist_ok=True)
    merged.write_rrd(out, application_id=first.application_id, recording_id=first.recording_id)
    return out
