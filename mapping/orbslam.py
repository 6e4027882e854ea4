"""ORB-SLAM3 RGB-D poses through ``pyorbslam3`` (optional, GPL-3.0), with the per-frame interface
of ``mapping.odometry.RGBDOdometry``.

``ORBSLAM3Tracker.step(frame)`` returns ``(camera-to-world pose, is_keyframe)`` or None for a
frame without a pose; poses are in the first tracked camera's frame (the first pose is the
identity), as the odometry's. Keyframes for fusion are chosen by ``KeyframeSelector`` on the
tracked poses, as with every other pose source (ORB-SLAM3's own keyframes are a different,
denser set). ``finish()`` shuts ORB-SLAM3 down and returns its final poses, after local bundle
adjustment, loop closure and global bundle adjustment: every tracked frame's pose from the
full trajectory (each frame's pose relative to its reference keyframe, on the optimized
keyframes) and ORB-SLAM3's keyframe trajectory, mapped back to frame indices. A few frames that
the full trajectory places off the drive and back (a frame tracked during a loop correction) are
interpolated between their neighbours (``repair_excursions``).

After ORB-SLAM3 loses tracking for good (state LOST) it starts a new map with its own origin;
the tracker chains the new map to the last tracked pose (a jump in the map, counted in
``map_resets``), as the odometry continues from its guess after a failure. A frame that ORB-SLAM3
only predicts (RECENTLY_LOST) is returned with its predicted pose but is never a keyframe, and
counts as a failure.

ORB-SLAM3 keeps the first frame's calibration for the whole process (static members of its
``Frame``): a tracker for another camera in the same process is refused; use a new process.

Settings: ORB-SLAM3's 1.0 settings file (``File.version: "1.0"``), written from the sequence's
intrinsics by ``write_settings`` or given by the user (checked by ``read_settings``: ORB-SLAM3
itself exits the process on a missing key). Depth is handed over in the units the settings
declare (``RGBD.DepthMapFactor`` raw units per metre).
"""

from __future__ import annotations

import logging
import os
import shutil
import tempfile
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from core.io import atomic_path
from core.tum import Intrinsics, read_trajectory
from mapping.odometry import (
    KeyframeSelector,
    OdometryResult,
    frame_points,
    motion_exceeds,
    track_frames,
    umeyama,
)
from mapping.readers import DEPTH_INVALID_U16, Frame, RGBDSequence, interpolate_poses
from mapping.vocabulary import check_vocabulary, find_vocabulary

log = logging.getLogger(__name__)

DEBIAN_LIBS = "libopengl0 libglx0 libegl1 libx11-6 libxext6 libsm6 libice6"
TRAJECTORY_FILE = "orbslam3_CameraTrajectory.txt"
KEYFRAME_FILE = "orbslam3_KeyFrameTrajectory.txt"
SETTINGS_FILE = "orbslam3_settings.yaml"

# Keys ORB-SLAM3 1.0 requires for an RGB-D camera, with their types (its reader exits the
# process on a missing key or a wrong type: "30" is an integer, "30.0" a real).
_REAL, _INT, _STRING = "a real number (with a decimal point)", "an integer", "a string"
REQUIRED_KEYS: dict[str, str] = {
    "File.version": _STRING,
    "Camera.type": _STRING,
    "Camera1.fx": _REAL,
    "Camera1.fy": _REAL,
    "Camera1.cx": _REAL,
    "Camera1.cy": _REAL,
    "Camera.width": _INT,
    "Camera.height": _INT,
    "Camera.fps": _INT,
    "Camera.RGB": _INT,
    "RGBD.DepthMapFactor": _REAL,
    "Stereo.ThDepth": _REAL,
    "Stereo.b": _REAL,
    "ORBextractor.nFeatures": _INT,
    "ORBextractor.scaleFactor": _REAL,
    "ORBextractor.nLevels": _INT,
    "ORBextractor.iniThFAST": _INT,
    "ORBextractor.minThFAST": _INT,
    **{
        f"Viewer.{k}": _REAL
        for k in (
            "KeyFrameSize",
            "KeyFrameLineWidth",
            "GraphLineWidth",
            "PointSize",
            "CameraSize",
            "CameraLineWidth",
            "ViewpointX",
            "ViewpointY",
            "ViewpointZ",
            "ViewpointF",
        )
    },
}
# Required once their group's first key is there.
_DISTORTION = {
    "PinHole": ("Camera1.k2", "Camera1.p1", "Camera1.p2"),  # when Camera1.k1 is given
    "KannalaBrandt8": ("Camera1.k1", "Camera1.k2", "Camera1.k3", "Camera1.k4"),
}
CAMERA_TYPES = ("PinHole", "KannalaBrandt8", "Rectified")


def import_pyorbslam3():
    """``pyorbslam3``, or one ImportError saying what to install."""
    try:
        import pyorbslam3
    except ImportError as err:
        raise ImportError(
            f"ORB-SLAM3 poses need pyorbslam3 (pip install pyorbslam3==0.1.1, GPL-3.0) and the "
            f"Debian libraries {DEBIAN_LIBS} ({err})"
        ) from None
    return pyorbslam3


# --------------------------------------------------------------------------- settings
@dataclass
class Settings:
    """What the tracker needs from an ORB-SLAM3 settings file."""

    path: Path
    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    depth_map_factor: float  # raw depth units per metre
    distortion: tuple[float, ...] = ()

    @property
    def camera(self) -> tuple:
        """What ORB-SLAM3 fixes per process on its first frame (``Frame``'s static calibration)."""
        return (self.fx, self.fy, self.cx, self.cy, self.width, self.height, *self.distortion)


def _f(v: float) -> str:
    """A real in OpenCV YAML: always with a decimal point, else ORB-SLAM3 reads an integer."""
    s = repr(float(v))
    return s if ("." in s or "e" in s or "inf" in s or "nan" in s) else s + ".0"


def write_settings(
    path: str | os.PathLike,
    intrinsics: Intrinsics,
    fps: float = 30.0,
    features: int = 1000,
    baseline: float = 0.08,
    th_depth: float = 40.0,
    loop_closing: bool = True,
) -> Path:
    """Write an ORB-SLAM3 1.0 RGB-D settings file for a pinhole camera without distortion.

    ``RGBD.DepthMapFactor`` is the sequence's depth scale (raw units per metre), the depth the
    tracker hands over. ``baseline`` (m) and ``th_depth`` set ORB-SLAM3's near/far split of
    points (near: closer than ``baseline * th_depth`` = 3.2 m by default). ``loop_closing``
    off (``loopClosing: 0``) keeps ORB-SLAM3 from closing loops (on the twin's periodic beds it
    closes false ones).
    """
    i = intrinsics
    lines = [
        "%YAML:1.0",
        "# ORB-SLAM3 RGB-D settings written by mapping.orbslam from the sequence's intrinsics",
        'File.version: "1.0"',
        'Camera.type: "PinHole"',
        f"Camera1.fx: {_f(i.fx)}",
        f"Camera1.fy: {_f(i.fy)}",
        f"Camera1.cx: {_f(i.cx)}",
        f"Camera1.cy: {_f(i.cy)}",
        "Camera1.k1: 0.0",
        "Camera1.k2: 0.0",
        "Camera1.p1: 0.0",
        "Camera1.p2: 0.0",
        f"Camera.width: {int(i.width)}",
        f"Camera.height: {int(i.height)}",
        f"Camera.fps: {max(1, int(round(fps)))}",
        "Camera.RGB: 1",
        f"Stereo.ThDepth: {_f(th_depth)}",
        f"Stereo.b: {_f(baseline)}",
        f"RGBD.DepthMapFactor: {_f(i.depth_scale)}",
        f"ORBextractor.nFeatures: {int(features)}",
        "ORBextractor.scaleFactor: 1.2",
        "ORBextractor.nLevels: 8",
        "ORBextractor.iniThFAST: 20",
        "ORBextractor.minThFAST: 7",
        "Viewer.KeyFrameSize: 0.05",
        "Viewer.KeyFrameLineWidth: 1.0",
        "Viewer.GraphLineWidth: 0.9",
        "Viewer.PointSize: 2.0",
        "Viewer.CameraSize: 0.08",
        "Viewer.CameraLineWidth: 3.0",
        "Viewer.ViewpointX: 0.0",
        "Viewer.ViewpointY: -0.7",
        "Viewer.ViewpointZ: -1.8",
        "Viewer.ViewpointF: 500.0",
        f"loopClosing: {int(bool(loop_closing))}",
    ]
    path = Path(path)
    with atomic_path(path) as tmp:
        tmp.write_text("\n".join(lines) + "\n")
    return path


def read_settings(path: str | os.PathLike) -> Settings:
    """Read and check an ORB-SLAM3 1.0 RGB-D settings file: a one-line ``ValueError`` naming the
    file and the first missing or mistyped key."""
    import cv2

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: ORB-SLAM3 settings file not found")
    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except cv2.error as err:
        msg = str(err).strip().splitlines()[-1]
        raise ValueError(f"{path}: not an OpenCV YAML settings file ({msg})") from None
    try:
        if not fs.isOpened():
            raise ValueError(f"{path}: not an OpenCV YAML settings file")

        def node(key: str, kind: str):
            n = fs.getNode(key)
            if n.empty():
                raise ValueError(f"{path}: ORB-SLAM3 settings key {key} is missing")
            ok = {_REAL: n.isReal(), _INT: n.isInt(), _STRING: n.isString()}[kind]
            if not ok:
                raise ValueError(f"{path}: ORB-SLAM3 settings key {key} must be {kind}")
            return n.string() if kind == _STRING else n.real()

        version = node("File.version", _STRING)
        if version != "1.0":
            raise ValueError(f'{path}: File.version is {version!r}; ORB-SLAM3 1.0 settings ("1.0") expected')
        values = {key: node(key, kind) for key, kind in REQUIRED_KEYS.items()}
        camera = values["Camera.type"]
        if camera not in CAMERA_TYPES:
            raise ValueError(f"{path}: Camera.type {camera!r} is not one of {', '.join(CAMERA_TYPES)}")
        if camera == "KannalaBrandt8" or not fs.getNode("Camera1.k1").empty():
            for key in _DISTORTION.get(camera, ()):
                node(key, _REAL)
        coefficients = ("Camera1.k1", "Camera1.k2", "Camera1.p1", "Camera1.p2", "Camera1.k3", "Camera1.k4")
        distortion = tuple(fs.getNode(k).real() for k in coefficients if not fs.getNode(k).empty())
        for key in ("Camera.newWidth", "Camera.newHeight"):
            if not fs.getNode(key).empty():
                raise ValueError(f"{path}: {key} (resizing) is not supported here; leave it out")
    finally:
        fs.release()
    factor = values["RGBD.DepthMapFactor"]
    if factor <= 0:
        raise ValueError(f"{path}: RGBD.DepthMapFactor must be positive, got {factor}")
    return Settings(
        path,
        values["Camera1.fx"],
        values["Camera1.fy"],
        values["Camera1.cx"],
        values["Camera1.cy"],
        int(values["Camera.width"]),
        int(values["Camera.height"]),
        factor,
        distortion,
    )


def depth_for_orbslam(depth: np.ndarray, depth_map_factor: float, depth_scale: float = 1000.0) -> np.ndarray:
    """Metric depth -> float32 in the settings' raw units (``depth_map_factor`` per metre).

    No reading -> 0: zero, negative or non-finite depth, and the 16-bit "no reading" value
    65535 (in the sequence's own ``depth_scale``) should a reader have let it through."""
    metres = np.asarray(depth, np.float32)
    invalid = DEPTH_INVALID_U16 / depth_scale - 0.5 / depth_scale
    with np.errstate(invalid="ignore"):
        bad = ~np.isfinite(metres) | (metres <= 0) | (metres >= invalid)
    raw = metres * np.float32(depth_map_factor)
    raw[bad] = 0.0
    return np.ascontiguousarray(raw, np.float32)


def repair_excursions(
    timestamps: np.ndarray, poses: np.ndarray, max_jump: float, max_jump_rotation: float, longest: int = 3
) -> tuple[np.ndarray, list[int]]:
    """Final poses with short excursions put back on the drive, and the frames repaired.

    ORB-SLAM3's full trajectory places each frame on its reference keyframe. A frame tracked
    while a loop correction was being applied can come out with the correction counted wrongly:
    in 2 of 10 runs on the seed-102 survey one frame lay 1.2 m off its neighbours, right after a
    1.3 m loop correction. An excursion is a run of at most ``longest`` frames that moves more
    than ``max_jump`` metres or ``max_jump_rotation`` degrees from the frame before it, while
    the frame after it is back within those limits of that frame; its poses are interpolated
    between the two by timestamp. A jump that does not come back (a new map) is left alone.
    """
    poses = np.array(poses, np.float64, copy=True)
    repaired: list[int] = []
    i = 1
    while i < len(poses):
        if not motion_exceeds(np.linalg.inv(poses[i - 1]) @ poses[i], max_jump, max_jump_rotation):
            i += 1
            continue
        back = next(
            (
                j
                for j in range(i + 1, min(i + 1 + longest, len(poses)))
                if not motion_exceeds(np.linalg.inv(poses[i - 1]) @ poses[j], max_jump, max_jump_rotation)
            ),
            None,
        )
        if back is None:
            i += 1
            continue
        ends = np.array([i - 1, back])
        poses[i:back] = interpolate_poses(timestamps[i:back], timestamps[ends], poses[ends], np.inf)
        repaired.extend(range(i, back))
        i = back + 1
    return poses, repaired


# --------------------------------------------------------------------------- result
@dataclass
class ORBSLAM3Trajectory:
    """ORB-SLAM3's final poses, camera-to-world in the frame of the poses ``step`` returned.

    ``indices``/``timestamps``/``poses``: every frame of ORB-SLAM3's full trajectory (each
    tracked frame, placed on its optimized reference keyframe; short excursions repaired by
    ``repair_excursions``); ``keyframe_indices`` /
    ``keyframe_poses``: ORB-SLAM3's own keyframes (not the fused ones). ``states``: per frame
    given to ``step``, ``(frame index, timestamp, ORB-SLAM3 state name)``.
    """

    indices: np.ndarray
    timestamps: np.ndarray
    poses: np.ndarray  # (N, 4, 4)
    keyframe_indices: np.ndarray
    keyframe_poses: np.ndarray
    states: list[tuple[int, float, str]] = field(default_factory=list)
    state_counts: dict[str, int] = field(default_factory=dict)
    failures: int = 0
    map_resets: int = 0
    jumps: int = 0
    loop_events: int = 0
    excursions_repaired: int = 0  # frames put back by ``repair_excursions``

    def pose(self, index: int) -> np.ndarray | None:
        """Final pose of frame ``index`` (None when ORB-SLAM3 kept none for it)."""
        hit = np.flatnonzero(self.indices == index)
        return self.poses[hit[0]] if len(hit) else None

    def correction(self, index: int, online_pose: np.ndarray) -> np.ndarray | None:
        """``final @ inv(online)``: moves points fused with ``online_pose`` to their final place."""
        final = self.pose(index)
        return None if final is None else final @ np.linalg.inv(online_pose)


# --------------------------------------------------------------------------- tracker
def _sequence_kwargs(seq: RGBDSequence) -> dict:
    """The tracker arguments a sequence gives: frame rate (median stamp gap), name, depth camera."""
    stamps = np.asarray(seq.timestamps, float)
    gaps = np.diff(stamps)
    gaps = gaps[gaps > 0]
    fps = 1.0 / float(np.median(gaps)) if len(gaps) else 30.0
    return {"fps": fps, "name": str(seq.path), "depth_intrinsics": seq.depth_intrinsics}


# ORB-SLAM3 keeps the calibration and image bounds of the first frame it sees in static members
# of its Frame class, for the whole process: a second tracker with another camera would track
# with the first one's (measured: the twin's survey after 7-Scenes lost tracking at once).
_PROCESS_CAMERA: tuple | None = None


def _claim_camera(camera: tuple) -> None:
    global _PROCESS_CAMERA
    _PROCESS_CAMERA = camera


class ORBSLAM3Tracker:
    """ORB-SLAM3 in RGB-D mode with the per-frame interface of ``RGBDOdometry``.

    ``intrinsics``: the colour camera's (depth registered to colour, as ORB-SLAM3 assumes);
    ``vocabulary``: a DBoW2 text vocabulary or None for ``find_vocabulary``'s lookup;
    ``settings``: an ORB-SLAM3 1.0 settings file, or None to write one from ``intrinsics``
    (with ``fps``, ``features`` and ``loop_closing``, which a given file sets itself) into
    ``work_dir``; ``keyframe_translation`` / ``keyframe_rotation``: the fusion keyframe rule
    (``poses.keyframe_*``); ``max_jump`` / ``max_jump_rotation``: a move of the map in one frame
    beyond these is absorbed to keep the online poses continuous; ``work_dir``: where the settings and
    ORB-SLAM3's trajectories are kept (None: a temporary folder removed by ``finish``).
    """

    def __init__(
        self,
        intrinsics: Intrinsics,
        vocabulary: str | os.PathLike | None = None,
        settings: str | os.PathLike | None = None,
        keyframe_translation: float = 0.1,
        keyframe_rotation: float = 10.0,
        *,
        depth_intrinsics: Intrinsics | None = None,
        fps: float = 30.0,
        features: int = 1000,
        loop_closing: bool = True,
        work_dir: str | os.PathLike | None = None,
        name: str = "RGB-D sequence",
        max_jump: float = 0.3,
        max_jump_rotation: float = 20.0,
    ) -> None:
        import_pyorbslam3()  # first: a missing package is the first thing to say
        self.intrinsics, self.name = intrinsics, str(name)
        if depth_intrinsics is not None:
            log.warning(
                "%s: depth is not registered to colour; ORB-SLAM3 reads depth at the colour pixel, "
                "so points near edges get the wrong depth",
                self.name,
            )
        self.vocabulary = check_vocabulary(find_vocabulary(vocabulary))
        self._temp = work_dir is None
        self.work_dir = Path(tempfile.mkdtemp(prefix="orbslam3_")) if work_dir is None else Path(work_dir)
        try:
            self._start(settings, fps, features, loop_closing)
        except BaseException:
            if self._temp:
                shutil.rmtree(self.work_dir, ignore_errors=True)
            raise
        self.keyframe_rule = KeyframeSelector(keyframe_translation, keyframe_rotation)
        self.max_jump, self.max_jump_rotation = max_jump, max_jump_rotation
        self.failures = 0
        self.map_resets = 0
        self.jumps = 0
        self.loop_events = 0
        self.states: list[tuple[int, float, str]] = []
        self.state_counts: Counter[str] = Counter()
        self._online: dict[int, np.ndarray] = {}  # frame index -> pose returned
        self._epoch_of: dict[int, int] = {}  # frame index -> ORB-SLAM3 map segment
        self._stamp_index: dict[float, int] = {}
        self._epoch = 0
        self._anchor = np.eye(4)  # segment's map frame -> first map's frame
        self._new_map = False
        self._last_pose: np.ndarray | None = None
        self._last_stamp = -np.inf
        self.finished: ORBSLAM3Trajectory | None = None

    def _start(self, settings, fps: float, features: int, loop_closing: bool) -> None:
        """Settings (written or checked), then ORB-SLAM3 itself."""
        self.work_dir.mkdir(parents=True, exist_ok=True)
        if settings is None:
            settings = write_settings(
                self.work_dir / SETTINGS_FILE, self.intrinsics, fps, features, loop_closing=loop_closing
            )
        self.settings = s = read_settings(settings)
        if (s.width, s.height) != (self.intrinsics.width, self.intrinsics.height):
            raise ValueError(
                f"{s.path}: Camera.width/height {s.width}x{s.height} differ from the images' "
                f"{self.intrinsics.width}x{self.intrinsics.height}"
            )
        if _PROCESS_CAMERA is not None and _PROCESS_CAMERA != s.camera:
            raise RuntimeError(
                f"{self.name}: ORB-SLAM3 keeps the first camera of a process (fx, fy, cx, cy, size, "
                f"distortion {_PROCESS_CAMERA}); a tracker for another camera {s.camera} needs a new process"
            )
        log.info("ORB-SLAM3: vocabulary %s, settings %s", self.vocabulary, s.path)
        pos = import_pyorbslam3()
        self.slam = pos.Slam(self.vocabulary, s.path, pos.Sensor.RGBD, use_viewer=False)
        _claim_camera(s.camera)

    @classmethod
    def for_sequence(cls, seq: RGBDSequence, vocabulary=None, settings=None, **kwargs) -> ORBSLAM3Tracker:
        """A tracker with the sequence's intrinsics, frame rate and name."""
        kwargs = {**_sequence_kwargs(seq), **kwargs}
        return cls(seq.intrinsics, vocabulary, settings, **kwargs)

    @property
    def initialized(self) -> bool:
        return self._last_pose is not None

    def step(self, frame: Frame) -> tuple[np.ndarray, bool] | None:
        """Track one frame: ``(camera-to-world pose, is_keyframe)``; None without a pose."""
        if self.finished is not None:
            raise RuntimeError("ORB-SLAM3 tracker already finished")
        h, w = frame.depth.shape
        if (w, h) != (self.settings.width, self.settings.height) or frame.rgb.shape[:2] != (h, w):
            raise ValueError(
                f"{self.name} frame {frame.name}: {frame.rgb.shape[1]}x{frame.rgb.shape[0]} colour, "
                f"{w}x{h} depth; the settings say {self.settings.width}x{self.settings.height}"
            )
        if frame.timestamp <= self._last_stamp:
            raise ValueError(
                f"{self.name} frame {frame.name}: timestamp {frame.timestamp} does not increase "
                "(ORB-SLAM3 would start a new map)"
            )
        self._last_stamp = frame.timestamp
        depth = depth_for_orbslam(frame.depth, self.settings.depth_map_factor, self.intrinsics.depth_scale)
        result = self.slam.track_rgbd(np.ascontiguousarray(frame.rgb), depth, frame.timestamp)
        state = result.state.name
        self.states.append((frame.index, float(frame.timestamp), state))
        self.state_counts[state] += 1
        self._stamp_index[round(float(frame.timestamp), 6)] = frame.index
        if self.slam.map_changed():
            self.loop_events += 1
            log.info("ORB-SLAM3: loop closure or map merge at frame %s", frame.name)
        if not result.pose_valid:
            if self.initialized:
                self.failures += 1
                if state in ("LOST", "NOT_INITIALIZED", "NO_IMAGES_YET"):
                    if not self._new_map:
                        log.warning("ORB-SLAM3 lost at frame %s: it starts a new map", frame.name)
                    self._new_map = True
            return None
        pose_map = np.asarray(result.pose_wc, np.float64)
        if self._last_pose is not None and self._new_map:
            # A new map with its own origin: continue from the last pose.
            self._anchor = self._last_pose @ np.linalg.inv(pose_map)
            self._epoch += 1
            self.map_resets += 1
            log.warning("ORB-SLAM3: new map from frame %s, chained to the last pose", frame.name)
        elif self._last_pose is not None and motion_exceeds(
            np.linalg.inv(self._last_pose) @ self._anchor @ pose_map, self.max_jump, self.max_jump_rotation
        ):
            # A loop closure or map merge moved the map under the camera: keep the online poses
            # continuous (the correction comes back with ``finish``).
            self._anchor = self._last_pose @ np.linalg.inv(pose_map)
            self.jumps += 1
            log.warning(
                "ORB-SLAM3: the map moved by more than %.2f m / %.0f deg at frame %s (loop closure or "
                "merge); online poses continue from the last pose",
                self.max_jump,
                self.max_jump_rotation,
                frame.name,
            )
        self._new_map = False
        pose = self._anchor @ pose_map
        self._last_pose = pose
        self._online[frame.index] = pose
        self._epoch_of[frame.index] = self._epoch
        if state != "OK" and state != "OK_KLT":  # RECENTLY_LOST: a prediction
            self.failures += 1
            return pose, False
        return pose, self.keyframe_rule(pose)

    def run(self, frames: Iterable[Frame]) -> OdometryResult:
        """Track a whole sequence, as ``RGBDOdometry.run`` (online poses; then call ``finish``)."""
        result = track_frames(self, frames)
        if result is None:
            raise ValueError(self._never_initialized())
        return result

    def _never_initialized(self) -> str:
        counts = ", ".join(f"{k} {v}" for k, v in sorted(self.state_counts.items()))
        return (
            f"{self.name}: ORB-SLAM3 never initialized tracking over {len(self.states)} frames "
            f"({counts or 'no frame'}); it needs enough ORB features with valid depth"
        )

    # ------------------------------------------------------------------ final poses
    def _read(self, path: Path) -> tuple[np.ndarray, np.ndarray]:
        """A trajectory ORB-SLAM3 wrote, mapped to frame indices (first line of each stamp)."""
        t, poses = read_trajectory(path)
        indices, keep = [], []
        for row, stamp in enumerate(t):
            index = self._stamp_index.get(round(float(stamp), 6))
            if index is None or index in indices:
                continue  # ORB-SLAM3 repeats the last pose for a frame it could not place
            indices.append(index)
            keep.append(row)
        return np.asarray(indices, np.int64), poses[keep] if keep else np.zeros((0, 4, 4))

    def _to_online_frame(self, indices: np.ndarray, poses: np.ndarray) -> list[np.ndarray]:
        """One transform per map segment from ORB-SLAM3's saved frame to the online frame: the
        first segment is fixed by its first frame; a later segment whose final poses continue the
        previous one's (a merged map) keeps its transform, one that jumps (a separate map) is
        fitted to its online poses."""
        epochs = np.array([self._epoch_of.get(int(i), -1) for i in indices])
        transforms: list[np.ndarray] = []
        last_final = None
        for e in range(self._epoch + 1):
            sel = np.flatnonzero(epochs == e)
            if e == 0:
                G = np.eye(4)
                if len(sel):
                    first = int(indices[sel[0]])
                    G = self._online[first] @ np.linalg.inv(poses[sel[0]])
            elif not len(sel):
                G = transforms[-1]
            else:
                G = transforms[-1]
                start = G @ poses[sel[0]]
                if last_final is None or motion_exceeds(
                    np.linalg.inv(last_final) @ start, self.max_jump, self.max_jump_rotation
                ):
                    online = np.stack([self._online[int(i)] for i in indices[sel]])
                    G = umeyama(frame_points(poses[sel]), frame_points(online))
            transforms.append(G)
            if len(sel):
                last_final = G @ poses[sel[-1]]
        return transforms

    def finish(self) -> ORBSLAM3Trajectory:
        """Shut ORB-SLAM3 down (it completes its loop closing and global bundle adjustment) and
        return its final poses; raises when tracking never initialized."""
        if self.finished is not None:
            return self.finished
        self.slam.shutdown()
        try:
            if not self.initialized:
                raise ValueError(self._never_initialized())
            full, kfs = self.work_dir / TRAJECTORY_FILE, self.work_dir / KEYFRAME_FILE
            with atomic_path(full) as tmp:
                self.slam.save_trajectory_tum(str(tmp))
            with atomic_path(kfs) as tmp:
                self.slam.save_keyframe_trajectory_tum(str(tmp))
            indices, poses = self._read(full)
            kf_indices, kf_poses = self._read(kfs)
            transforms = self._to_online_frame(indices, poses)

            def placed(idx: np.ndarray, P: np.ndarray) -> np.ndarray:
                out = np.empty_like(P)
                for n, (i, T) in enumerate(zip(idx, P)):
                    out[n] = transforms[max(self._epoch_of.get(int(i), 0), 0)] @ T
                return out

            stamps = {i: t for i, t, _ in self.states}
            timestamps = np.array([stamps[int(i)] for i in indices])
            full, repaired = repair_excursions(
                timestamps, placed(indices, poses), self.max_jump, self.max_jump_rotation
            )
            if repaired:
                log.warning(
                    "ORB-SLAM3: the final poses of frames %s left the drive by more than %.2f m / %.0f deg "
                    "and came back; they are interpolated between their neighbours",
                    ", ".join(str(int(indices[k])) for k in repaired),
                    self.max_jump,
                    self.max_jump_rotation,
                )
            self.finished = ORBSLAM3Trajectory(
                indices,
                timestamps,
                full,
                kf_indices,
                placed(kf_indices, kf_poses),
                list(self.states),
                dict(self.state_counts),
                self.failures,
                self.map_resets,
                self.jumps,
                self.loop_events,
                len(repaired),
            )
            return self.finished
        finally:
            if self._temp:
                shutil.rmtree(self.work_dir, ignore_errors=True)

    shutdown = finish

    def close(self) -> None:
        """Stop ORB-SLAM3 without reading its trajectories (after an error)."""
        if self.finished is None and not self.slam.is_shutdown():
            self.slam.shutdown()
        if self._temp:
            shutil.rmtree(self.work_dir, ignore_errors=True)

    def __enter__(self) -> ORBSLAM3Tracker:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# --------------------------------------------------------------------------- own process
def _serve(conn, args: tuple, kwargs: dict) -> None:
    """The child side of ``ORBSLAM3Process``: one tracker, commands over ``conn``."""
    try:
        tracker = ORBSLAM3Tracker(*args, **kwargs)
    except BaseException as err:  # noqa: BLE001 - every failure goes back to the parent
        conn.send(("error", _portable(err)))
        return
    conn.send(("ok", None))
    while True:
        command, payload = conn.recv()
        try:
            if command == "step":
                conn.send(("ok", (tracker.step(payload), tracker.failures)))
                continue
            result = tracker.finish() if command == "finish" else tracker.close()
            conn.send(("ok", (result, tracker.failures)))
        except BaseException as err:  # noqa: BLE001
            tracker.close()
            conn.send(("error", _portable(err)))
        return


def _portable(err: BaseException) -> BaseException:
    """``err`` if it pickles, else a RuntimeError with its message."""
    import pickle

    try:
        pickle.dumps(err)
        return err
    except Exception:  # noqa: BLE001
        return RuntimeError(f"{type(err).__name__}: {err}")


class ORBSLAM3Process:
    """``ORBSLAM3Tracker`` in a process of its own, with the same ``step`` / ``finish`` /
    ``close`` / ``failures``.

    Why: ORB-SLAM3 can crash the process it runs in (with its loop closer off, a segmentation
    fault in one of its threads, reproducible here on 7-Scenes; a known weakness of running it
    without loop closing), which in the mapping run would lose everything fused so far without
    a word; in a child, a crash is a one-line error naming the exit code. It also lifts
    ORB-SLAM3's one camera per process. A frame costs one pickled copy of its colour and depth.
    """

    def __init__(self, *args, timeout_s: float = 120.0, **kwargs) -> None:
        import multiprocessing as mp

        self.name = str(kwargs.get("name", "RGB-D sequence"))
        self.timeout_s = timeout_s
        context = mp.get_context("spawn")
        self._conn, child = context.Pipe()
        self._process = context.Process(target=_serve, args=(child, args, kwargs), daemon=True)
        self._process.start()
        child.close()
        self.failures = 0
        self._open = True
        self._receive()

    @classmethod
    def for_sequence(cls, seq: RGBDSequence, vocabulary=None, settings=None, **kwargs) -> ORBSLAM3Process:
        """As ``ORBSLAM3Tracker.for_sequence``."""
        kwargs = {**_sequence_kwargs(seq), **kwargs}
        return cls(seq.intrinsics, vocabulary, settings, **kwargs)

    def _receive(self):
        waited = 0.0
        while not self._conn.poll(1.0):
            waited += 1.0
            if not self._process.is_alive():
                self._open = False
                raise RuntimeError(
                    f"{self.name}: the ORB-SLAM3 process died (exit code {self._process.exitcode})"
                )
            if waited >= self.timeout_s:
                self.close()
                raise RuntimeError(f"{self.name}: ORB-SLAM3 gave no answer within {self.timeout_s:.0f} s")
        try:
            status, payload = self._conn.recv()
        except EOFError:
            self._open = False
            self._process.join(timeout=10)
            raise RuntimeError(
                f"{self.name}: the ORB-SLAM3 process died (exit code {self._process.exitcode})"
            ) from None
        if status == "error":
            self._open = False
            self._process.join(timeout=10)
            raise payload
        return payload

    def _call(self, command: str, payload=None):
        if not self._open:
            raise RuntimeError(f"{self.name}: the ORB-SLAM3 process is no longer running")
        self._conn.send((command, payload))
        result, self.failures = self._receive()
        return result

    def step(self, frame: Frame) -> tuple[np.ndarray, bool] | None:
        """Track one frame in the child (labels and given pose are not sent)."""
        light = Frame(frame.index, frame.timestamp, frame.rgb, frame.depth, frame.name)
        return self._call("step", light)

    def finish(self) -> ORBSLAM3Trajectory:
        result = self._call("finish")
        self._stop()
        return result

    def close(self) -> None:
        """Stop the child, whatever its state."""
        if self._open and self._process.is_alive():
            try:
                self._conn.send(("close", None))
                self._conn.poll(10.0) and self._conn.recv()
            except (OSError, EOFError):
                pass
        self._stop()

    def _stop(self) -> None:
        self._open = False
        self._process.join(timeout=10)
        if self._process.is_alive():
            self._process.kill()
            self._process.join()


# --------------------------------------------------------------------------- command line
def track_sequence(
    path: str | os.PathLike,
    vocabulary: str | os.PathLike | None = None,
    settings: str | os.PathLike | None = None,
    frames: int | None = None,
    loop_closing: bool = True,
    out: str | os.PathLike | None = None,
) -> dict:
    """Track a sequence (its first ``frames`` frames) and score it against its own poses."""
    import time

    from tqdm import tqdm

    from mapping.odometry import trajectory_errors
    from mapping.readers import open_sequence

    seq = open_sequence(path)
    indices = list(range(len(seq) if frames is None else min(frames, len(seq))))
    t0 = time.perf_counter()
    tracker = ORBSLAM3Tracker.for_sequence(seq, vocabulary, settings, loop_closing=loop_closing, work_dir=out)
    t1 = time.perf_counter()
    try:
        online = tracker.run(tqdm(seq.frames(indices), total=len(indices), desc="ORB-SLAM3", unit="frame"))
        t2 = time.perf_counter()
        final = tracker.finish()
    finally:
        tracker.close()
    t3 = time.perf_counter()
    summary = {
        "sequence": str(seq.path),
        "vocabulary": str(tracker.vocabulary),
        "frames": len(indices),
        "tracked": int(len(online.indices)),
        "fused_keyframes": int(len(online.keyframes)),
        "orbslam3_keyframes": int(len(final.keyframe_indices)),
        "states": final.state_counts,
        "failures": final.failures,
        "map_resets": final.map_resets,
        "jumps": final.jumps,
        "loop_events": final.loop_events,
        "load_s": round(t1 - t0, 2),
        "track_s": round(t2 - t1, 2),
        "fps": round(len(indices) / (t2 - t1), 2),
        "finish_s": round(t3 - t2, 2),
    }
    if seq.poses is not None:
        fps = 1.0 / float(np.median(np.diff(seq.timestamps))) if len(seq) > 1 else None
        runs = {"online": (online.indices, online.poses), "final": (final.indices, final.poses)}
        for name, (idx, poses) in runs.items():
            err = trajectory_errors(poses, seq.poses[idx], fps=fps)
            summary[f"{name}_ate_rmse_m"] = round(err["ate_rmse_m"], 4)
            summary[f"{name}_frames"] = err["frames"]
        summary["path_length_m"] = round(err["path_length_m"], 3)
    return summary


def main(argv: list[str] | None = None) -> None:
    import json

    from core.cli import ArgumentParser, one_line_errors

    parser = ArgumentParser(
        prog="python -m mapping.orbslam", description="Track an RGB-D sequence with ORB-SLAM3 (pyorbslam3)."
    )
    parser.add_argument("sequence", help="any sequence mapping.readers.open_sequence opens")
    parser.add_argument("--vocabulary", help="DBoW2 text vocabulary (default: find_vocabulary's lookup)")
    parser.add_argument("--settings", help="ORB-SLAM3 1.0 settings (default: written from the intrinsics)")
    parser.add_argument("--frames", type=int, help="track only the first N frames")
    parser.add_argument("--no-loop-closing", action="store_true")
    parser.add_argument("--out", help="folder for the settings and ORB-SLAM3's trajectories (default: none)")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    with one_line_errors(parser.prog, ImportError):  # ImportError: pyorbslam3 is not installed
        summary = track_sequence(
            args.sequence, args.vocabulary, args.settings, args.frames, not args.no_loop_closing, args.out
        )
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
