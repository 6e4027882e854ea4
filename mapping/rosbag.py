"""ROS 1 (.bag) and ROS 2 (folder with metadata.yaml) bags read with ``rosbags``, without ROS.

A bag gives colour images (``sensor_msgs/Image`` or ``CompressedImage``), depth images aligned
to colour (``16UC1``/``mono16`` in millimetres or ``32FC1`` in metres), the colour
``CameraInfo`` and optionally poses (``geometry_msgs/PoseStamped`` or ``nav_msgs/Odometry``,
camera-to-world) or a TUM trajectory file. Topics are found by type and name ("depth" in the
name) unless given. Frames pair colour and depth by header stamp within ``max_dt`` seconds.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from core.tum import Intrinsics, associate, read_trajectory
from mapping.readers import Frame, RGBDSequence, interpolate_poses

log = logging.getLogger(__name__)

IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
POSE_TYPES = ("geometry_msgs/msg/PoseStamped", "nav_msgs/msg/Odometry")
_DTYPES = {
    "8UC1": np.uint8,
    "mono8": np.uint8,
    "8UC3": np.uint8,
    "rgb8": np.uint8,
    "bgr8": np.uint8,
    "rgba8": np.uint8,
    "bgra8": np.uint8,
    "16UC1": np.uint16,
    "mono16": np.uint16,
    "32FC1": np.float32,
}


def _reader(path: Path):
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    return AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE))


def _stamp(msg) -> float:
    return float(msg.header.stamp.sec) + 1e-9 * float(msg.header.stamp.nanosec)


def decode_image(msg) -> np.ndarray:
    """A ROS image message as a NumPy array (colour as RGB; depth as stored)."""
    if msg.__msgtype__.endswith("CompressedImage"):
        image = cv2.imdecode(np.frombuffer(bytes(msg.data), np.uint8), cv2.IMREAD_UNCHANGED)
        if image is None:
            raise ValueError(f"undecodable CompressedImage ({msg.format})")
        return cv2.cvtColor(image, cv2.COLOR_BGR2RGB) if image.ndim == 3 else image
    if msg.encoding not in _DTYPES:
        raise ValueError(f"unsupported image encoding {msg.encoding!r}")
    dtype = np.dtype(_DTYPES[msg.encoding]).newbyteorder(">" if msg.is_bigendian else "<")
    rowbytes = np.frombuffer(bytes(msg.data), np.uint8).reshape(msg.height, msg.step)
    channels = {"rgb8": 3, "bgr8": 3, "8UC3": 3, "rgba8": 4, "bgra8": 4}.get(msg.encoding, 1)
    width_bytes = msg.width * channels * dtype.itemsize
    image = rowbytes[:, :width_bytes].copy().view(dtype).reshape(msg.height, msg.width, channels)
    image = image.astype(dtype.newbyteorder("="))
    if msg.encoding in ("bgr8", "bgra8"):
        image = image[..., [2, 1, 0]]
    elif msg.encoding == "rgba8":
        image = image[..., :3]
    return image[..., 0] if channels == 1 else image


def depth_to_metres(image: np.ndarray, millimetres_per_unit: float = 1.0) -> np.ndarray:
    """Depth image as float32 metres: integer images are millimetres, float images metres."""
    if image.dtype == np.uint16:
        depth = image.astype(np.float32) * (millimetres_per_unit / 1000.0)
        depth[image == 65535] = 0.0
        return depth
    depth = image.astype(np.float32)
    depth[~np.isfinite(depth)] = 0.0
    return depth


def _pose_of(msg) -> tuple[float, np.ndarray]:
    pose = msg.pose.pose if msg.__msgtype__.endswith("Odometry") else msg.pose
    T = np.eye(4)
    q = pose.orientation
    T[:3, :3] = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()
    T[:3, 3] = [pose.position.x, pose.position.y, pose.position.z]
    return _stamp(msg), T


@dataclass
class RosbagSequence(RGBDSequence):
    """Frames of a bag, decoded in order on demand."""

    rgb_topic: str = ""
    depth_topic: str = ""
    pairs: list[tuple[float, float]] = field(default_factory=list)  # (colour stamp, depth stamp)

    def frames(self, indices: list[int] | None = None) -> Iterator[Frame]:
        wanted = set(range(len(self))) if indices is None else set(indices)
        by_rgb = {p[0]: k for k, p in enumerate(self.pairs) if k in wanted}
        by_depth = {p[1]: k for k, p in enumerate(self.pairs) if k in wanted}
        colour: dict[int, np.ndarray] = {}
        depth: dict[int, np.ndarray] = {}
        with _reader(self.path) as reader:
            conns = [c for c in reader.connections if c.topic in (self.rgb_topic, self.depth_topic)]
            for conn, _, raw in reader.messages(connections=conns):
                msg = reader.deserialize(raw, conn.msgtype)
                stamp = _stamp(msg)
                if conn.topic == self.rgb_topic and stamp in by_rgb:
                    k = by_rgb[stamp]
                    colour[k] = decode_image(msg)
                elif conn.topic == self.depth_topic and stamp in by_depth:
                    k = by_depth[stamp]
                    depth[k] = depth_to_metres(decode_image(msg))
                else:
                    continue
                if k in colour and k in depth:
                    yield self._frame(k, colour.pop(k), depth.pop(k))

    def _frame(self, k: int, rgb: np.ndarray, depth: np.ndarray) -> Frame:
        if rgb.ndim == 2:
            rgb = np.repeat(rgb[..., None], 3, axis=2)
        if rgb.shape[:2] != depth.shape:
            raise ValueError(
                f"{self.path}: colour {rgb.shape[1]}x{rgb.shape[0]} and depth "
                f"{depth.shape[1]}x{depth.shape[0]} of frame {k} differ: depth must be aligned to colour"
            )
        pose = None if self.poses is None else self.poses[k]
        return Frame(k, self.pairs[k][0], rgb.astype(np.uint8), depth, f"{k:06d}", None, pose)


def _pick_topics(conns, rgb_topic: str | None, depth_topic: str | None, info_topic: str | None):
    images = [c.topic for c in conns if c.msgtype in IMAGE_TYPES]
    depth_topic = depth_topic or next((t for t in images if "depth" in t.lower()), None)
    rgb_topic = rgb_topic or next((t for t in images if "depth" not in t.lower()), None)
    infos = [c.topic for c in conns if c.msgtype == "sensor_msgs/msg/CameraInfo"]
    prefix = rgb_topic.rsplit("/", 1)[0] if rgb_topic else ""
    info_topic = (
        info_topic
        or next((t for t in infos if t.startswith(prefix) and "depth" not in t), None)
        or (infos[0] if infos else None)
    )
    if not (rgb_topic and depth_topic and info_topic):
        raise ValueError(
            f"bag needs a colour image, a depth image and a CameraInfo topic; found images {images}, "
            f"camera_info {infos}; name them with rgb_topic / depth_topic / info_topic"
        )
    return rgb_topic, depth_topic, info_topic


def open_rosbag(
    path: str | os.PathLike,
    trajectory: str | os.PathLike | None = None,
    max_dt: float = 0.02,
    rgb_topic: str | None = None,
    depth_topic: str | None = None,
    info_topic: str | None = None,
    pose_topic: str | None = None,
) -> RosbagSequence:
    """Index a bag: topics, intrinsics from CameraInfo, colour/depth pairs, and poses."""
    path = Path(path)
    stamps: dict[str, list[float]] = {}
    info = None
    bag_poses: list[tuple[float, np.ndarray]] = []
    with _reader(path) as reader:
        rgb_topic, depth_topic, info_topic = _pick_topics(
            reader.connections, rgb_topic, depth_topic, info_topic
        )
        poses_conn = [
            c for c in reader.connections if c.msgtype in POSE_TYPES and (pose_topic in (None, c.topic))
        ]
        want = [c for c in reader.connections if c.topic in (rgb_topic, depth_topic, info_topic)] + poses_conn
        for conn, _, raw in reader.messages(connections=want):
            msg = reader.deserialize(raw, conn.msgtype)
            if conn.topic == info_topic:
                info = info or msg
            elif conn.msgtype in POSE_TYPES:
                bag_poses.append(_pose_of(msg))
            else:
                stamps.setdefault(conn.topic, []).append(_stamp(msg))
    if info is None:
        raise ValueError(f"{path}: no message on camera_info topic {info_topic}")
    K = np.asarray(getattr(info, "k", None) if hasattr(info, "k") else info.K, float).reshape(3, 3)
    intrinsics = Intrinsics(K[0, 0], K[1, 1], K[0, 2], K[1, 2], int(info.width), int(info.height), 1000.0)
    rgb_t = np.asarray(stamps.get(rgb_topic, []))
    depth_t = np.asarray(stamps.get(depth_topic, []))
    matches = associate(rgb_t, depth_t, max_dt)
    if not matches:
        raise ValueError(f"{path}: no colour/depth pairs within {max_dt} s on {rgb_topic} and {depth_topic}")
    pairs = [(float(rgb_t[i]), float(depth_t[j])) for i, j in matches]
    times = np.array([p[0] for p in pairs])
    poses = None
    if trajectory:
        t, T = read_trajectory(trajectory)
        poses = interpolate_poses(times, t, T, max_dt)
    elif bag_poses:
        t = np.array([p[0] for p in bag_poses])
        poses = interpolate_poses(times, t, np.stack([p[1] for p in bag_poses]), max_dt)
    return RosbagSequence(
        path,
        intrinsics,
        times,
        poses,
        kind="rosbag",
        rgb_topic=rgb_topic,
        depth_topic=depth_topic,
        pairs=pairs,
    )
