"""Place recognition for the odometry's loop closure: has the robot been here before, whatever
its drifting pose says, and where was it then?

A keyframe is described twice (``PlaceRecognizer.describe``):

- a **thumbnail** (the grey image shrunk to a few hundred pixels, zero mean, unit norm) whose dot
  product with another's ranks earlier keyframes by how alike they look (``similar``). On the
  twin's paved path many places look alike at that size, so the ranking only proposes;
- **ORB features with depth**: matched to another keyframe's (Lowe's ratio test), the source's
  keypoints lifted to 3-D by its depth and the target's pixels give the relative pose by PnP
  inside RANSAC (``relative_pose``). A wrong place gives a handful of matches and no consensus; a
  true one hundreds of inliers.

Nothing depends on the estimated poses, so a loop is found however far the trajectory has
drifted; the odometry refines the PnP pose with its dense registration before trusting it.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

THUMBNAIL_SIZE = (32, 24)  # (width, height) pixels; small enough to be blind to fine texture


@dataclass
class PlaceFeatures:
    """What a keyframe keeps for place recognition (about 30 kB for 600 keypoints)."""

    thumbnail: np.ndarray  # (THUMBNAIL_SIZE product,) float32, zero mean, unit norm
    pixels: np.ndarray  # (n, 2) float32 keypoint positions
    descriptors: np.ndarray  # (n, 32) uint8 ORB descriptors
    points: np.ndarray  # (n, 3) float32 camera-frame points; z = 0 where the depth is missing


class PlaceRecognizer:
    """Describe keyframes, rank earlier ones by appearance, and measure relative poses.

    ``camera``: the 3x3 pinhole matrix of the images described; ``features``: ORB keypoints
    wanted per image; ``ratio``: Lowe's ratio test; ``reprojection_px``: RANSAC inlier bound;
    ``min_inliers``: fewer PnP inliers than this is no match.
    """

    def __init__(
        self,
        camera: np.ndarray,
        *,
        features: int = 1000,
        ratio: float = 0.8,
        reprojection_px: float = 2.0,
        min_inliers: int = 30,
    ) -> None:
        self.camera = np.asarray(camera, np.float64)
        self.orb = cv2.ORB_create(features)
        self.matcher = cv2.BFMatcher(cv2.NORM_HAMMING)
        self.ratio, self.reprojection_px, self.min_inliers = ratio, reprojection_px, min_inliers
        self._thumbnails: list[np.ndarray] = []

    def describe(self, gray: np.ndarray, depth: np.ndarray) -> PlaceFeatures:
        """``gray`` (h, w) uint8 and ``depth`` (h, w) metres (0 = none) of one keyframe."""
        thumb = cv2.resize(gray, THUMBNAIL_SIZE, interpolation=cv2.INTER_AREA).astype(np.float32).ravel()
        thumb -= thumb.mean()
        thumb /= max(float(np.linalg.norm(thumb)), 1e-6)
        keypoints, descriptors = self.orb.detectAndCompute(gray, None)
        pixels = np.array([k.pt for k in keypoints], np.float32).reshape(-1, 2)
        if descriptors is None:
            descriptors = np.zeros((0, 32), np.uint8)
        h, w = depth.shape
        u = np.clip(np.round(pixels[:, 0]).astype(np.int64), 0, w - 1)
        v = np.clip(np.round(pixels[:, 1]).astype(np.int64), 0, h - 1)
        z = depth[v, u].astype(np.float32)
        fx, fy, cx, cy = self.camera[0, 0], self.camera[1, 1], self.camera[0, 2], self.camera[1, 2]
        points = np.stack([(pixels[:, 0] - cx) * z / fx, (pixels[:, 1] - cy) * z / fy, z], axis=1)
        return PlaceFeatures(thumb, pixels, descriptors, points.astype(np.float32))

    def add(self, place: PlaceFeatures) -> int:
        """Remember a keyframe's thumbnail; returns its index for ``similar``."""
        self._thumbnails.append(place.thumbnail)
        return len(self._thumbnails) - 1

    def similar(self, place: PlaceFeatures, among: np.ndarray, count: int) -> list[int]:
        """The ``count`` remembered keyframes of index array ``among`` that look most like
        ``place``, most alike first."""
        among = np.asarray(among, np.int64)
        if count <= 0 or len(among) == 0:
            return []
        scores = np.stack([self._thumbnails[i] for i in among]) @ place.thumbnail
        best = np.argsort(-scores, kind="stable")[:count]
        return [int(among[i]) for i in best]

    def relative_pose(self, source: PlaceFeatures, target: PlaceFeatures) -> tuple[np.ndarray | None, int]:
        """``(T_target_source, inliers)``: the source camera in the target camera's frame from
        the source's 3-D keypoints and their matches in the target image; ``(None, inliers)``
        when fewer than ``min_inliers`` agree."""
        if len(source.descriptors) < 2 or len(target.descriptors) < 2:
            return None, 0
        pairs = self.matcher.knnMatch(source.descriptors, target.descriptors, k=2)
        good = [p[0] for p in pairs if len(p) == 2 and p[0].distance < self.ratio * p[1].distance]
        s = np.array([m.queryIdx for m in good], np.int64)
        t = np.array([m.trainIdx for m in good], np.int64)
        if len(s):
            keep = source.points[s, 2] > 0
            s, t = s[keep], t[keep]
        if len(s) < max(self.min_inliers, 4):
            return None, 0
        found, rvec, tvec, inliers = cv2.solvePnPRansac(
            source.points[s],
            target.pixels[t],
            self.camera,
            None,
            iterationsCount=200,
            reprojectionError=self.reprojection_px,
            confidence=0.999,
            flags=cv2.SOLVEPNP_EPNP,
        )
        count = 0 if inliers is None else len(inliers)
        if not found or count < self.min_inliers:
            return None, count
        # EPnP's minimal fits are rough on a near-planar scene (a wall, the floor): refine on all inliers
        inliers = inliers.ravel()
        rvec, tvec = cv2.solvePnPRefineLM(
            source.points[s][inliers], target.pixels[t][inliers], self.camera, None, rvec, tvec
        )
        T = np.eye(4)
        T[:3, :3] = cv2.Rodrigues(rvec)[0]
        T[:3, 3] = tvec.ravel()
        return T, count
