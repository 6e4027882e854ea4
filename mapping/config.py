"""Typed configuration of ``infer_rgbd.py`` (conf/infer_rgbd.yaml); checked at start-up."""

from __future__ import annotations

from dataclasses import dataclass, field

from core.config import require
from core.viewer import RerunConfig

DEFAULT_SEQUENCE = "data/synthetic/sequences/survey_56m"


@dataclass
class InputConfig:
    """Where frames come from. An empty ``sequence`` means the default synthetic survey drive,
    rendered by the digital twin on first use."""

    sequence: str = ""
    trajectory: str | None = None  # TUM trajectory (e.g. ORB-SLAM3's) replacing the sequence's own poses
    max_dt: float = 0.02  # s, colour/depth/pose association tolerance
    first: int = 0
    last: int = -1  # inclusive; -1 = to the end
    step: int = 1
    rgb_topic: str | None = None  # rosbags only; found by type and name when null
    depth_topic: str | None = None
    info_topic: str | None = None
    pose_topic: str | None = None

    def __post_init__(self) -> None:
        require(self.max_dt > 0, "input.max_dt", "must be positive")
        require(self.first >= 0, "input.first", "must be >= 0")
        require(self.last == -1 or self.last >= self.first, "input.last", "must be -1 or >= input.first")
        require(self.step >= 1, "input.step", "must be >= 1")


@dataclass
class PosesConfig:
    """``given``: the sequence's trajectory; ``odometry``: the built-in RGB-D odometry;
    ``orbslam3``: ORB-SLAM3 RGB-D (pyorbslam3, optional; mapping/orbslam.py), whose final
    bundle-adjusted poses re-place the fused keyframes; ``auto``: given when the sequence has
    poses, else odometry."""

    source: str = "auto"
    keyframe_translation: float = 0.10  # m moved since the last keyframe
    keyframe_rotation: float = 10.0  # degrees turned since the last keyframe
    odometry_scale: int = 2  # track on images shrunk by this factor
    odometry_max_depth: float = 4.0  # m; farther depth is too noisy for tracking
    odometry_depth_diff: float = 0.07  # m, largest depth difference of a correspondence
    odometry_term: str = "hybrid"  # Open3D Jacobian: hybrid (photometric + geometric) or color
    odometry_max_jump: float = 0.1  # m per frame from the constant-velocity guess, else rejected
    odometry_max_jump_rotation: float = 5.0  # degrees per frame, likewise
    # loop closure of the built-in odometry (pose graph, mapping/odometry.py); measured in
    # benchmarks/RESULTS.md ("Built-in odometry: loop closure")
    odometry_loop_closure: bool = True
    odometry_loop_radius: float = 1.5  # m between estimated camera centres of a loop candidate
    odometry_loop_max_candidates: int = 3  # loop registrations tried per keyframe
    odometry_loop_place_candidates: int = 2  # beyond the radius: look-alike keyframes tried (places.py)
    odometry_loop_max_drift: float = 0.25  # m of drift a loop beyond the radius may claim per m driven
    vocabulary: str | None = None  # DBoW2 text vocabulary; null: $PYORBSLAM3_VOCAB, then the cache
    orbslam_settings: str | None = None  # an ORB-SLAM3 1.0 settings file; null: written from the intrinsics
    # ORB-SLAM3's loop closer, on as ORB-SLAM3 is built to run: off (loopClosing: 0) crashed it
    # here, and on greenhouse rows it can join different, identical beds (docs/experiments)
    loop_closing: bool = True
    # tracks the sequence again when ORB-SLAM3 closed no loop on a drive that came back
    # (tracking.unclosed_revisit): its threads race, so another run of the same frames often
    # closes the loop one missed (docs/experiments/2026-12-24-orbslam3-retrack.md)
    orbslam_retries: int = 1

    def __post_init__(self) -> None:
        require(
            self.source in ("auto", "given", "odometry", "orbslam3"),
            "poses.source",
            "must be auto, given, odometry or orbslam3",
        )
        require(self.keyframe_translation >= 0, "poses.keyframe_translation", "must be >= 0")
        require(self.keyframe_rotation >= 0, "poses.keyframe_rotation", "must be >= 0")
        require(self.odometry_scale in (1, 2, 4), "poses.odometry_scale", "must be 1, 2 or 4")
        require(self.odometry_term in ("color", "hybrid"), "poses.odometry_term", "must be color or hybrid")
        require(self.odometry_max_depth > 0, "poses.odometry_max_depth", "must be positive")
        require(self.odometry_max_jump > 0, "poses.odometry_max_jump", "must be positive")
        require(self.odometry_max_jump_rotation > 0, "poses.odometry_max_jump_rotation", "must be positive")
        require(self.odometry_loop_radius > 0, "poses.odometry_loop_radius", "must be positive")
        require(self.odometry_loop_max_candidates >= 0, "poses.odometry_loop_max_candidates", "must be >= 0")
        require(
            self.odometry_loop_place_candidates >= 0, "poses.odometry_loop_place_candidates", "must be >= 0"
        )
        require(self.odometry_loop_max_drift > 0, "poses.odometry_loop_max_drift", "must be positive")
        require(self.orbslam_retries >= 0, "poses.orbslam_retries", "must be >= 0")


@dataclass
class SemanticsConfig:
    """``auto``: the training run's checkpoint if one exists, else ground-truth labels, else
    ``none`` (geometry only)."""

    source: str = "auto"
    checkpoint: str | None = None
    bundle: str | None = None
    run_dir: str = "outputs/train/segformer_b0"
    device: str = "cpu"
    precision: str = "float32"  # bundle: float32 (model.onnx) or int8 (model.int8.onnx)

    def __post_init__(self) -> None:
        require(
            self.source in ("auto", "labels", "checkpoint", "bundle", "none"),
            "semantics.source",
            "must be auto, labels, checkpoint, bundle or none",
        )
        require(self.precision in ("float32", "int8"), "semantics.precision",
                f"must be float32 or int8 (got {self.precision!r})")
        require(self.precision == "float32" or self.source == "bundle", "semantics.precision",
                f"int8 is the robot bundle's model: set semantics.source=bundle (got {self.source!r})")


@dataclass
class FusionConfig:
    stride: int = 2  # back-project every stride-th pixel in both directions
    min_depth: float = 0.3  # m, sensor range
    max_depth: float = 8.0
    outlier_radius: float = 0.05  # m, neighbourhood of the noise filter
    rho: int = 4  # neighbour threshold of the paper's noise filter (0 = off)
    outlier_method: str = "voxel"  # voxel (grid neighbourhood) or open3d (KD-tree ball)
    voxel_size: float = 0.0  # m, 0 = keep every point

    def __post_init__(self) -> None:
        require(self.stride >= 1, "fusion.stride", "must be >= 1")
        require(0 <= self.min_depth < self.max_depth, "fusion.min_depth", "must be in [0, max_depth)")
        require(self.outlier_radius > 0, "fusion.outlier_radius", "must be positive")
        require(self.rho >= 0, "fusion.rho", "must be >= 0")
        require(
            self.outlier_method in ("voxel", "open3d"), "fusion.outlier_method", "must be voxel or open3d"
        )
        require(self.voxel_size >= 0, "fusion.voxel_size", "must be >= 0")


@dataclass
class AlignConfig:
    ground: bool = True  # RANSAC dominant plane -> z = 0 (eq. 9-10)
    yaw: bool = True  # turn beds onto the grid's y axis, path at small y
    ransac_threshold: float = 0.03  # m
    ransac_iterations: int = 500
    # points drawn at random from the cloud for the plane and the yaw: a plane and a bed raster
    # are fitted as well from a million points as from twenty (the transform then moves them all)
    sample_points: int = 1_000_000
    # each keyframe's paved path laid onto the drive's median path plane (mapping.ground.level_transform)
    level_keyframes: bool = True
    level_radius: float = 4.0  # m: the path points this near the camera (horizontally) fit its plane
    level_max_tilt_deg: float = 2.0  # a keyframe tilted more against the reference is left as it is
    level_max_offset_m: float = 0.1  # ... or off in height by more
    # a median path plane tilted more against the ground is a pose error: flat (measured on ORB-SLAM3
    # runs: 0.07-0.48 deg normal, 1.16-1.81 deg in runs that lost 0.13-0.17 mIoU; docs/experiments)
    level_max_path_tilt_deg: float = 0.75
    # each stretch of keyframes turned about the vertical so that its beds run parallel to the median
    # stretch's (mapping.pipeline.level_headings): the heading error levelling does not reach
    level_headings: bool = True
    heading_keyframes: int = 40  # keyframes per stretch (half overlapping)
    heading_deadband_deg: float = 0.2  # a stretch's bed direction within this of the median's: no turn
    heading_max_deg: float = 2.0  # a stretch whose beds are turned more is left out (not a pose error)

    def __post_init__(self) -> None:
        require(self.ransac_threshold > 0, "align.ransac_threshold", "must be positive")
        for key in ("level_radius", "level_max_tilt_deg", "level_max_offset_m", "level_max_path_tilt_deg"):
            require(getattr(self, key) > 0, f"align.{key}", "must be positive")
        require(self.ransac_iterations >= 1, "align.ransac_iterations", "must be >= 1")
        require(self.heading_keyframes >= 2, "align.heading_keyframes", "must be >= 2")
        require(self.heading_deadband_deg >= 0, "align.heading_deadband_deg", "must be >= 0")
        require(self.heading_max_deg > 0, "align.heading_max_deg", "must be positive")
        require(self.sample_points >= 1000, "align.sample_points", "must be >= 1000")


@dataclass
class RasterConfig:
    resolution: float = 0.05  # d0, m
    h0: float = 0.5  # height band [-h0, h0], m
    method: str = "scores"  # scores (running sums, b), features (paper, a), majority (c)
    # across_beds: weight each point by the inverse variance of its position across the beds
    # (depth noise along the ray, projected on the map's x axis); none: every point counts 1 (paper)
    weighting: str = "across_beds"
    depth_noise: float = 0.0033  # depth error std at 1 m (grows with depth^2): D455, 2 % at 6 m
    noise_floor: float = 0.005  # m, smallest position std a point is credited with
    # geometry: the ground's shape as evidence (mapping/terrain.py): furrows are dips below
    # their banks, poles stand out of the ground; scores and features methods only
    geometry: bool = True
    furrow_window: float = 0.6  # m across the beds, wider than the widest furrow (pole lines: 0.5)
    stand_height: float = 0.35  # m above the ground plane: higher points stand (poles), crops stay below
    pole_points: int = 10  # standing points that make a cell a pole (background)
    # with geometry: unobserved cells the rays passed over half a furrow's depth below the beds
    # beside them are furrow (its floor hidden behind the banks; mapping/terrain.hidden_furrow)
    free_space: bool = True
    # with geometry: cells with fewer points than this share of the best-seen cell within half
    # furrow_window across the beds were only grazed (a furrow's rim at the path, a leaf's tip)
    # and count as unobserved (mapping/terrain.glimpsed; 0 = off)
    glimpse_share: float = 0.02

    def __post_init__(self) -> None:
        require(self.resolution > 0, "raster.resolution", "must be positive")
        require(0 <= self.glimpse_share < 1, "raster.glimpse_share", "must be in [0, 1)")
        require(
            self.furrow_window >= 3 * self.resolution, "raster.furrow_window", "must span at least 3 cells"
        )
        require(self.stand_height > 0, "raster.stand_height", "must be positive")
        require(self.pole_points >= 1, "raster.pole_points", "must be >= 1")
        require(self.h0 > 0, "raster.h0", "must be positive")
        require(self.weighting in ("none", "across_beds"), "raster.weighting", "must be none or across_beds")
        require(self.depth_noise >= 0, "raster.depth_noise", "must be >= 0")
        require(self.noise_floor > 0, "raster.noise_floor", "must be positive")
        require(
            self.method in ("scores", "features", "majority"),
            "raster.method",
            "must be scores, features or majority",
        )


@dataclass
class OnlineConfig:
    """``enabled``: fuse through ``mapping.online.OnlineMapper`` (running per-cell sums, no cloud
    kept, memory bounded by the map's area) instead of keeping every point to the end."""

    enabled: bool = False
    # m the camera drives before the map frame (ground plane, bed yaw) is fixed from the
    # keyframes seen so far; until then they are buffered as points
    align_distance: float = 3.0
    # m at most the frame waits for planting beds (align.yaw; tried every align_distance): the
    # bed yaw gives the across-bed weights and the geometry (the survey sees beds after 17 m)
    align_max_distance: float = 25.0
    # m/s between two fused keyframes; a faster pose is a jump (tracking lost), skipped
    max_speed: float = 5.0

    def __post_init__(self) -> None:
        require(self.align_distance >= 0, "online.align_distance", "must be >= 0")
        ok = self.align_max_distance >= self.align_distance
        require(ok, "online.align_max_distance", "must be >= online.align_distance")
        require(self.max_speed > 0, "online.max_speed", "must be positive")


@dataclass
class OutputConfig:
    dir: str = "outputs/infer_rgbd"  # a folder per sequence name goes below
    clouds: bool = True  # write the PLY clouds


@dataclass
class InferRGBDConfig:
    input: InputConfig = field(default_factory=InputConfig)
    poses: PosesConfig = field(default_factory=PosesConfig)
    semantics: SemanticsConfig = field(default_factory=SemanticsConfig)
    fusion: FusionConfig = field(default_factory=FusionConfig)
    align: AlignConfig = field(default_factory=AlignConfig)
    raster: RasterConfig = field(default_factory=RasterConfig)
    online: OnlineConfig = field(default_factory=OnlineConfig)
    output: OutputConfig = field(default_factory=OutputConfig)
    viewer: str = "none"  # none | rerun: a live view of the run (core/viewer.py)
    rerun: RerunConfig = field(default_factory=RerunConfig)

    def __post_init__(self) -> None:
        if self.online.enabled:  # running sums exist for the score form only; voxels need the whole cloud
            require(self.raster.method == "scores", "online.enabled", "needs raster.method=scores")
            require(self.fusion.voxel_size == 0, "online.enabled", "needs fusion.voxel_size=0")
