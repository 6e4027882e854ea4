"""Online mapping: keyframes in as they come, the semantic grid map out at any moment.

``OnlineMapper`` keeps no cloud. Its first keyframes are buffered as points until the camera has
driven ``online.align_distance``; then the map frame is fixed by the batch's own ``alignment``
(RANSAC ground, bed yaw) on them (while no beds are seen it waits, trying again every
``align_distance``, up to ``online.align_max_distance``), the buffer is summed and dropped, and
every later keyframe goes straight into growable per-cell sums: class scores, one-hot class
shares and the terrain statistics of ``mapping.terrain.TerrainGrid``. ``grid()`` turns the sums into a
``SemanticGridMap`` (argmax, then ``raster.geometry``) whenever it is called, so memory is
bounded by the map's area, not by the number of frames. Fed the same keyframes with the same
map frame, ``fusion.rho=0`` and ``align.level_headings=false`` it gives the batch map cell for cell
(tests/test_online_mapper.py).

The robot's loop (docs/mapping.md, "Online mapper")::

    mapper = OnlineMapper(intrinsics, BundleSource(bundle), cfg)
    for frame, pose in tracked_frames:         # pose: camera-to-world from the tracker
        if is_keyframe(pose):                  # mapping.odometry.KeyframeSelector
            mapper.add(frame, pose)            # segmentation, back-projection, sums
        grid = mapper.grid()                   # whenever a map is wanted

Differences from the batch run: the noise filter (``fusion.rho``) sees one keyframe's points,
not the whole cloud; the map frame is fixed from the buffered metres and not refined later;
headings are not levelled (``align.level_headings`` needs the keyframes on both sides of each);
poses a tracker corrects afterwards (ORB-SLAM3's loop closure) do not move what was summed.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from numba import njit

from core.gridmap import SemanticGridMap
from core.tum import Intrinsics
from mapping.cloud import CloudChunk, SemanticCloud, radius_outlier_mask_open3d, radius_outlier_masks
from mapping.config import InferRGBDConfig
from mapping.geometry import PoseError, backproject, check_pose
from mapping.pipeline import Timer, Trajectory, alignment, apply_geometry, level_keyframe, path_class
from mapping.raster import GridSpec, ScoreGrid, across_bed_weights
from mapping.readers import Frame
from mapping.semantics import PixelSemantics, SemanticSource
from mapping.terrain import TerrainGrid

log = logging.getLogger(__name__)

#: Cells the grid grows by on the side a point falls outside it (6.4 m at 0.05 m): few copies
#: of the sums while the robot drives, little unused area.
GROW_BLOCK = 128


@dataclass
class OnlineMap:
    """What ``OnlineMapper.render`` gives: classes and class shares on ``spec``, and a record."""

    classes: np.ndarray  # (ny, nx) int8
    shares: np.ndarray  # (K, ny, nx)
    spec: GridSpec
    map_from_input: np.ndarray
    alignment: dict
    geometry: dict


@njit(cache=True, nogil=True)
def _extent(points, camera, h0, top, ray_top, rays):
    """``[x_min, y_min, x_max, y_max]`` of the band points (``|z| < h0``, the batch's grid) and
    of every place a sum may count: points with ``-h0 < z < top`` and, with ``rays``, both
    ends of each ray's stretch below ``ray_top`` (``terrain._accumulate_ray_floor``); inf when none."""
    band = np.array([np.inf, np.inf, -np.inf, -np.inf])
    cover = band.copy()
    cx, cy, cz = camera[0], camera[1], camera[2]
    for i in range(points.shape[0]):
        x, y, z = np.float64(points[i, 0]), np.float64(points[i, 1]), points[i, 2]
        if -h0 < z < h0:
            band[0], band[1] = min(band[0], x), min(band[1], y)
            band[2], band[3] = max(band[2], x), max(band[3], y)
        low = rays and z < ray_top and cz > z
        if (-h0 < z < top) or low:
            cover[0], cover[1] = min(cover[0], x), min(cover[1], y)
            cover[2], cover[3] = max(cover[2], x), max(cover[3], y)
        if low:  # where the ray comes down through ray_top
            t0 = max(0.0, (ray_top - cz) / (np.float64(z) - cz))
            ex, ey = cx + t0 * (x - cx), cy + t0 * (y - cy)
            cover[0], cover[1] = min(cover[0], ex), min(cover[1], ey)
            cover[2], cover[3] = max(cover[2], ex), max(cover[3], ey)
    return band, cover


@njit(cache=True, nogil=True)
def _votes(scores):
    """One-hot rows of each point's class (the first largest score, as ``np.argmax``)."""
    out = np.zeros(scores.shape, np.float32)
    for i in range(scores.shape[0]):
        best = 0
        for k in range(1, scores.shape[1]):
            if scores[i, k] > scores[i, best]:
                best = k
        out[i, best] = 1.0
    return out


class _MapSums:
    """Per-cell sums in a fixed map frame, on a grid that grows in blocks as points arrive."""

    def __init__(
        self, map_from_input: np.ndarray, align_info: dict, source: SemanticSource, cfg: InferRGBDConfig
    ):
        self.T, self.align_info, self.source, self.cfg = map_from_input, align_info, source, cfg
        self.path = path_class(source.class_table)
        r = cfg.raster
        self.k = len(source.class_table)
        # the batch's rules (pipeline.weigh_points, pipeline.run): weights need the bed yaw;
        # geometry needs beds whenever the yaw was asked for
        found = align_info.get("yaw_rad") is not None
        self.weighted = r.weighting != "none" and found
        self.beds_aligned = not cfg.align.yaw or found
        self.terrain_on = r.geometry and source.score_kind != "none" and self.beds_aligned
        self.rays = self.terrain_on and r.free_space
        self.lo = np.zeros(2, np.int64)  # integer cell index of the grid's first cell (x, y)
        self.scores = self.shares = self.terrain = None
        self.band_lo = self.band_hi = None  # (x, y) bounds of the band points: the batch's grid
        probe = TerrainGrid(GridSpec((0.0, 0.0), r.resolution, (0, 0)), r.h0, r.stand_height)
        self.top, self.ray_top = max(r.h0, probe.stand_top), probe.ray_top

    def _spec(self, lo: np.ndarray, shape: tuple[int, int]) -> GridSpec:
        res = self.cfg.raster.resolution
        return GridSpec((float(lo[0] * res), float(lo[1] * res)), res, shape)

    def _cover(self, xy_min: np.ndarray, xy_max: np.ndarray) -> None:
        """Grow the grid (by ``GROW_BLOCK`` cells on each side that needs it) to hold the box."""
        res = self.cfg.raster.resolution
        need_lo = np.floor(xy_min / res).astype(np.int64) - 1
        need_hi = np.floor(xy_max / res).astype(np.int64) + 2  # exclusive, one cell of margin
        if self.scores is None:
            lo, hi = need_lo - GROW_BLOCK // 2, need_hi + GROW_BLOCK // 2
        else:
            ny, nx = self.scores.spec.shape
            cur_hi = self.lo + [nx, ny]
            if (need_lo >= self.lo).all() and (need_hi <= cur_hi).all():
                return
            lo = np.where(need_lo < self.lo, need_lo - GROW_BLOCK, self.lo)
            hi = np.where(need_hi > cur_hi, need_hi + GROW_BLOCK, cur_hi)
        spec = self._spec(lo, (int(hi[1] - lo[1]), int(hi[0] - lo[0])))
        r = self.cfg.raster
        scores, shares = ScoreGrid(spec, self.k, r.h0), ScoreGrid(spec, self.k, r.h0)
        terrain = TerrainGrid(spec, r.h0, r.stand_height) if self.terrain_on else None
        if self.scores is not None:
            ox, oy = (int(v) for v in self.lo - lo)
            ny, nx = self.scores.spec.shape
            pairs = [(scores.acc, self.scores.acc), (shares.acc, self.shares.acc)]
            if terrain is not None:
                pairs += [(terrain.acc, self.terrain.acc), (terrain.floor, self.terrain.floor)]
            for new, old in pairs:
                new.reshape(*spec.shape, -1)[oy : oy + ny, ox : ox + nx] = old.reshape(ny, nx, -1)
        self.lo, self.scores, self.shares, self.terrain = lo, scores, shares, terrain

    def add(self, chunk: CloudChunk, pose: np.ndarray) -> None:
        """Sum one input-frame keyframe chunk taken at camera-to-input ``pose``."""
        c = SemanticCloud([chunk]).transformed(self.T).chunks[0]  # the batch's own transform
        camera = (self.T @ pose)[:3, 3]
        moved = level_keyframe(c, camera, self.align_info.get("path_plane"), self.path, self.cfg)
        if moved is not None:  # the batch's levelling (pipeline.map_cloud)
            camera = moved
            self.align_info["keyframes_levelled"] = self.align_info.get("keyframes_levelled", 0) + 1
        pts, r = c.points, self.cfg.raster
        band, cover = _extent(pts, camera, r.h0, self.top, self.ray_top, self.rays)
        if not np.isfinite(cover).all():  # no point any sum counts
            return
        self._cover(cover[:2], cover[2:])
        if np.isfinite(band).all():
            first = self.band_lo is None
            self.band_lo = band[:2] if first else np.minimum(self.band_lo, band[:2])
            self.band_hi = band[2:] if first else np.maximum(self.band_hi, band[2:])
        w = across_bed_weights(pts, c.depths, camera, r.depth_noise, r.noise_floor) if self.weighted else None
        self.scores.add(pts, c.scores, w)
        self.shares.add(pts, _votes(c.scores), w)
        if self.terrain is not None:
            self.terrain.add(pts, camera if self.rays else None)

    @property
    def nbytes(self) -> int:
        if self.scores is None:
            return 0
        t = 0 if self.terrain is None else self.terrain.acc.nbytes + self.terrain.floor.nbytes
        return self.scores.acc.nbytes + self.shares.acc.nbytes + t

    def render(self, timer: Timer) -> OnlineMap:
        """Classes and shares on the batch's grid (the band points' bounds, one cell of margin)."""
        r = self.cfg.raster
        bounds = np.zeros((0, 2)) if self.band_lo is None else np.array([self.band_lo, self.band_hi])
        spec = GridSpec.covering(bounds, r.resolution)
        ox, oy = (int(v) for v in np.subtract(spec.first_cell, self.lo))
        ny, nx = spec.shape

        def crop(flat: np.ndarray) -> np.ndarray:
            full = flat.reshape(*self.scores.spec.shape, -1)
            return np.ascontiguousarray(full[oy : oy + ny, ox : ox + nx]).reshape(ny * nx, -1)

        with timer("raster"):
            scores, shares = ScoreGrid(spec, self.k, r.h0), ScoreGrid(spec, self.k, r.h0)
            scores.acc, shares.acc = crop(self.scores.acc), crop(self.shares.acc)
            classes, share = scores.classes(), shares.mean_scores()
        geometry = {"applied": False, "reason": "raster.geometry=false"}
        if r.geometry:
            terrain = None
            if self.terrain is not None:
                terrain = TerrainGrid(spec, r.h0, r.stand_height)
                terrain.acc, terrain.floor = crop(self.terrain.acc), crop(self.terrain.floor).reshape(-1)
            classes, share, geometry = apply_geometry(
                None,
                spec,
                classes,
                mean_scores=scores.mean_scores(),
                shares=share,
                source=self.source,
                cfg=self.cfg,
                timer=timer,
                beds_aligned=self.beds_aligned,
                cameras={},
                terrain=terrain,
            )
        return OnlineMap(classes, share, spec, self.T, self.align_info, geometry)


class OnlineMapper:
    """Fuse keyframes one by one into running per-cell sums; ``grid()`` at any time.

    ``cfg``: the ``infer_rgbd.py`` options it reads (``fusion``, ``align``, ``raster``,
    ``online``); ``raster.method`` must be ``scores`` and ``fusion.voxel_size`` 0.
    A bad keyframe (out of time order, a pose jump, a pose that is no rigid transform, an image
    whose size differs from the intrinsics) is skipped with a warning, counted in ``skipped``,
    and the map so far is kept.
    """

    def __init__(
        self,
        intrinsics: Intrinsics,
        source: SemanticSource,
        cfg: InferRGBDConfig | None = None,
        *,
        depth_intrinsics: Intrinsics | None = None,
        timer: Timer | None = None,
    ) -> None:
        self.cfg = cfg if cfg is not None else InferRGBDConfig()
        if self.cfg.raster.method != "scores" or self.cfg.fusion.voxel_size != 0:
            raise ValueError("OnlineMapper needs raster.method=scores and fusion.voxel_size=0")
        self.intrinsics, self.depth_intrinsics, self.source = intrinsics, depth_intrinsics, source
        self.timer = timer if timer is not None else Timer()
        self.skipped = {"out_of_order": 0, "pose_jump": 0, "bad_pose": 0, "bad_size": 0, "no_points": 0}
        self.keyframes = 0
        self.points_fused = 0
        self.driven = 0.0  # m along the fused keyframes' camera centres
        self.fixed_after: float | None = None  # m driven when the map frame was fixed
        self._next_try = self.cfg.online.align_distance  # m driven at the next try to fix it
        self._last: tuple[float, np.ndarray] | None = None  # timestamp and centre of the last fused keyframe
        self._buffer: SemanticCloud | None = SemanticCloud()  # until the map frame is fixed
        self._buffer_poses: list[np.ndarray] = []
        self._sums: _MapSums | None = None

    def _refusal(
        self, frame: Frame, pose: np.ndarray, semantics: PixelSemantics | None
    ) -> tuple[str, str] | None:
        """``(counter, reason)`` when the keyframe must be skipped, else None."""
        K, D = self.intrinsics, self.depth_intrinsics or self.intrinsics
        for what, image, k in (("colour", frame.rgb, K), ("depth", frame.depth, D)):
            if image.shape[:2] != (k.height, k.width):
                h, w = image.shape[:2]
                return "bad_size", f"{what} image {w}x{h}, intrinsics {k.width}x{k.height}"
        if semantics is not None and tuple(semantics.image_size) != frame.rgb.shape[:2]:
            return "bad_size", f"semantics of a {semantics.image_size} image, colour {frame.rgb.shape[:2]}"
        try:
            check_pose(pose, "pose")
        except PoseError as err:
            return "bad_pose", str(err)
        if self._last is not None:
            stamp, centre = self._last
            if not frame.timestamp > stamp:
                return "out_of_order", f"timestamp {frame.timestamp:.6f} not after the last fused {stamp:.6f}"
            speed = float(np.linalg.norm(pose[:3, 3] - centre)) / (frame.timestamp - stamp)
            if speed > self.cfg.online.max_speed:
                return (
                    "pose_jump",
                    f"pose jump: {speed:.1f} m/s > online.max_speed {self.cfg.online.max_speed}",
                )
        return None

    def add(self, frame: Frame, pose: np.ndarray, semantics: PixelSemantics | None = None) -> int:
        """Fuse one keyframe (camera-to-world ``pose``; ``semantics`` predicted by the source
        when None); returns the number of points fused, 0 when it was skipped."""
        pose = np.asarray(pose, np.float64)
        refusal = self._refusal(frame, pose, semantics)
        if refusal is not None:
            log.warning("frame %s: %s, skipped (the map so far is kept)", frame.name, refusal[1])
            self.skipped[refusal[0]] += 1
            return 0
        with self.timer("semantics"):
            sem = semantics if semantics is not None else self.source.predict(frame)
        f = self.cfg.fusion
        with self.timer("fusion"):
            bp = backproject(
                frame.depth, self.intrinsics, pose, f.stride, f.min_depth, f.max_depth, self.depth_intrinsics
            )
            one = SemanticCloud()
            one.add_frame(bp, frame.rgb, sem, frame.index)
            chunk = one.chunks[0] if one.chunks else None
            if chunk is not None and f.rho > 0:  # the noise filter within this keyframe's points
                if f.outlier_method == "voxel":
                    keep = radius_outlier_masks([chunk.points], f.outlier_radius, f.rho)[0]
                else:
                    keep = radius_outlier_mask_open3d(chunk.points, f.outlier_radius, f.rho)
                chunk = chunk.subset(keep) if keep.any() else None
        if chunk is None:
            log.warning("frame %s: no point in the depth range, skipped", frame.name)
            self.skipped["no_points"] += 1
            return 0
        if self._last is not None:
            self.driven += float(np.linalg.norm(pose[:3, 3] - self._last[1]))
        self._last = (frame.timestamp, pose[:3, 3].copy())
        self.keyframes += 1
        self.points_fused += len(chunk)
        if self._sums is not None:
            with self.timer("fusion"):
                self._sums.add(chunk, pose)
        else:
            self._buffer.chunks.append(chunk)
            self._buffer_poses.append(pose)
            if self.driven >= self._next_try - 1e-6:  # a sum of steps may round below its target
                self._try_to_fix()
        return len(chunk)

    def _try_to_fix(self) -> None:
        """Fix the map frame on the buffer, unless no beds were seen yet (``align.yaw``) and
        ``online.align_max_distance`` is not reached: then try again ``align_distance`` later."""
        o = self.cfg.online
        T, info = self._alignment()
        if self.cfg.align.yaw and info.get("yaw_rad") is None and self.driven < o.align_max_distance:
            self._next_try = self.driven + max(o.align_distance, 0.1)  # RANSAC and yaw cost ~1 s each
            log.info("no planting beds in the first %.1f m: the map frame waits", self.driven)
            return
        self._sums = self._summed(T, info)
        self._buffer, self._buffer_poses = None, []
        self.fixed_after = self.driven
        log.info("online map frame fixed after %.2f m, %d keyframes", self.driven, self.keyframes)

    def _alignment(self) -> tuple[np.ndarray, dict]:
        """``map_from_input`` from the buffered keyframes (the batch's ``alignment``)."""
        traj = Trajectory(indices=[c.keyframe for c in self._buffer.chunks], poses=self._buffer_poses)
        return alignment(self._buffer, traj, self.source, cfg=self.cfg, timer=self.timer)

    def _summed(self, T: np.ndarray, info: dict) -> _MapSums:
        """The buffered keyframes summed in the map frame ``T``."""
        sums = _MapSums(T, info, self.source, self.cfg)
        with self.timer("fusion"):
            for chunk, pose in zip(self._buffer.chunks, self._buffer_poses):
                sums.add(chunk, pose)
        return sums

    @property
    def nbytes(self) -> int:
        """Bytes held: the per-cell sums, or the buffered points before the frame is fixed."""
        if self._sums is not None:
            return self._sums.nbytes
        return sum(a.nbytes for c in self._buffer.chunks for a in (c.points, c.colours, c.scores, c.depths))

    def render(self) -> OnlineMap:
        """Classes and shares of the keyframes so far (before the map frame is fixed: in a
        frame aligned on the buffer for this call)."""
        if self._sums is None and not self._buffer.chunks:
            raise ValueError("no keyframe fused yet: nothing to map")
        sums = self._sums if self._sums is not None else self._summed(*self._alignment())
        return sums.render(self.timer)

    def grid(self, metadata: dict | None = None) -> SemanticGridMap:
        """The current semantic grid map (``metadata`` is added to the map's own)."""
        m = self.render()
        r = self.cfg.raster
        meta = {
            **self.source.describe(),
            "raster_method": r.method,
            "raster_geometry": bool(m.geometry["applied"]),
            "h0": r.h0,
            "map_from_input": m.map_from_input.tolist(),
            "online": True,
            **(metadata or {}),
        }
        return m.spec.to_map(m.classes, self.source.class_table, meta)
