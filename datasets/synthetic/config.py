"""Typed configs of the digital twin, with the paper's values (section 2.1) as defaults.

``GreenhouseConfig`` describes one greenhouse (layout, crop, condition); ``CameraConfig`` the
RealSense D455 colour camera and its mounting; ``DepthConfig`` the D455 depth model;
``SegmentationDatasetConfig`` and ``SequenceConfig`` what the generators write.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from core.config import require

#: Growth stages of the paper's data set (days after planting, section 2.1.3).
GROWTH_STAGES: tuple[int, ...] = (7, 10, 14, 21, 28)
#: Lighting / soil conditions the twin can render.
CONDITIONS: tuple[str, ...] = ("overcast", "sunny", "wet")


@dataclass
class GreenhouseConfig:
    """Layout, crop and condition of one greenhouse (metres, degrees, days)."""

    seed: int = 0
    hall_width: float = 56.0  # x, along the paved path (56 m or 40 m)
    hall_length: float = 33.0  # y, along the beds
    wall_thickness: float = 0.2
    wall_height: float = 3.0
    kerb_width: float = 0.3  # background strip between the y = 0 wall and the path
    path_width: float = 2.0
    pole_spacing: float = 8.0  # x spacing of the pole lines = planting-zone width
    pole_spacing_y: float = 4.0  # spacing of the poles along a pole line
    pole_radius: float = 0.05
    pole_height: float = 3.0
    # Width of the furrow that carries a pole line (zone boundary): a 0.15 m track plus 0.05 m
    # clearance on each side of the pole, 2 x (0.05 + 0.15 + 0.05) m, so a tracked robot working
    # either neighbouring bed passes beside the poles, as in real multi-span greenhouses.
    pole_furrow_width: float = 0.50
    bed_width: float = 1.1
    bed_width_jitter: float = 0.03  # std of a bed's width around the zone's fitted width
    furrow_width: float = 0.30
    furrow_width_tolerance: float = 0.05  # furrow widths are uniform in width +/- this
    furrow_depth: float = 0.15  # below the lower neighbouring bed; 0 = flat-planted beds
    # share of a furrow's depth that silt, water or slumped soil fill in patches a few metres
    # long (0 = clean furrows); furrow bottoms rise by up to furrow_fill x depth there
    furrow_fill: float = 0.0
    # tilt of the whole floor about the x axis, rising along +y (along the beds); walls and
    # poles stay vertical, everything on the floor (and the robot) moves with it
    floor_slope_deg: float = 0.0
    bed_height_range: float = 0.10  # bed surface height relative to the path, +/- this
    edge_irregularity: float = 0.02  # amplitude (m) of the wavy, hand-made bed edges
    subsidence_per_bed: float = 1.0  # mean number of watering-subsidence dents per bed edge
    slope_width: float = 0.06  # horizontal run of a bed's side slope
    row_spacing_y: float = 0.10  # y spacing of the ground mesh rows
    growth_stage: int = 21  # days after planting, one of GROWTH_STAGES
    plant_spacing: float = 0.40  # along a planting row
    plant_rows: int = 2  # rows of cabbage per bed
    missing_plant_rate: float = 0.05
    plant_spread: float = 1.0  # scales the growth stage's rosette radius (1.5: leaves far over the furrows)
    condition: str = "overcast"  # one of CONDITIONS

    def __post_init__(self) -> None:
        require(self.hall_width >= 4.0, "greenhouse.hall_width", "must be at least 4 m")
        require(self.hall_length >= self.wall_thickness * 2 + self.kerb_width + self.path_width + 2.0,
                "greenhouse.hall_length", "too short to hold walls, the path and 2 m of beds")
        require(self.path_width > 0.5, "greenhouse.path_width", "must exceed 0.5 m")
        require(self.pole_spacing >= 2.0, "greenhouse.pole_spacing", "must be at least 2 m")
        require(self.pole_spacing_y >= 1.0, "greenhouse.pole_spacing_y", "must be at least 1 m")
        require(0.3 <= self.bed_width <= 3.0, "greenhouse.bed_width", "must be in 0.3..3 m")
        require(0 < self.furrow_width_tolerance < self.furrow_width, "greenhouse.furrow_width_tolerance",
                "must be positive and below furrow_width")
        require(self.pole_radius > 0, "greenhouse.pole_radius", "must be positive")
        require(self.pole_furrow_width >= 2 * (self.pole_radius + self.slope_width + self.edge_irregularity),
                "greenhouse.pole_furrow_width", "poles and side slopes must fit into the pole-line furrow")
        require(self.pole_furrow_width < self.pole_spacing / 2, "greenhouse.pole_furrow_width",
                "must be below half the pole spacing")
        require(0 < self.slope_width < (self.furrow_width - self.furrow_width_tolerance) / 2,
                "greenhouse.slope_width", "must be below half the narrowest furrow")
        require(0 <= self.edge_irregularity <= 0.05, "greenhouse.edge_irregularity", "must be in 0..0.05 m")
        require(0.02 <= self.row_spacing_y <= 0.5, "greenhouse.row_spacing_y", "must be in 0.02..0.5 m")
        require(self.growth_stage in GROWTH_STAGES, "greenhouse.growth_stage",
                f"must be one of {GROWTH_STAGES} (days)")
        require(self.condition in CONDITIONS, "greenhouse.condition", f"must be one of {CONDITIONS}")
        require(self.plant_rows >= 1, "greenhouse.plant_rows", "must be at least 1")
        require(0 <= self.missing_plant_rate < 1, "greenhouse.missing_plant_rate", "must be in [0, 1)")
        require(0 <= self.furrow_depth <= 0.5, "greenhouse.furrow_depth", "must be in 0..0.5 m")
        require(0 <= self.furrow_fill < 1, "greenhouse.furrow_fill", "must be in [0, 1)")
        require(-5 <= self.floor_slope_deg <= 5, "greenhouse.floor_slope_deg", "must be in -5..5 degrees")
        require(0.5 <= self.plant_spread <= 2.0, "greenhouse.plant_spread", "must be in 0.5..2")


@dataclass
class CameraConfig:
    """D455 colour camera: 640x480, 65 degrees vertical field of view, 0.60 m high, 30 degrees down.

    ``hfov_deg = None`` keeps square pixels (``fx = fy``, about 80 degrees across, as the real
    D455 colour stream at 640x480 has); set it to 90 for the paper's nominal 90 x 65 degrees.
    """

    width: int = 640
    height: int = 480
    vfov_deg: float = 65.0
    hfov_deg: float | None = None
    height_above_ground: float = 0.60
    tilt_deg: float = 30.0  # downward pitch
    sensor_noise: float = 2.0  # std of the colour noise in 8-bit levels

    def __post_init__(self) -> None:
        require(self.width >= 8 and self.height >= 8, "camera.width", "image must be at least 8x8")
        require(10 < self.vfov_deg < 170, "camera.vfov_deg", "must be in 10..170 degrees")
        require(self.hfov_deg is None or 10 < self.hfov_deg < 170, "camera.hfov_deg",
                "must be null or in 10..170 degrees")
        require(self.height_above_ground > 0, "camera.height_above_ground", "must be positive")
        require(-89 < self.tilt_deg < 89, "camera.tilt_deg", "must be in -89..89 degrees")

    @property
    def fy(self) -> float:
        return self.height / 2 / math.tan(math.radians(self.vfov_deg) / 2)

    @property
    def fx(self) -> float:
        if self.hfov_deg is None:
            return self.fy
        return self.width / 2 / math.tan(math.radians(self.hfov_deg) / 2)


@dataclass
class DepthConfig:
    """D455 depth: no reading under 0.58 m, error std = relative_error_at_6m * z^2 / 6."""

    min_range: float = 0.58
    max_range: float = 6.0  # the D455 accuracy spec (2 %) covers 6 m; farther readings are dropped
    relative_error_at_6m: float = 0.02  # depth error std / depth at 6 m (grows linearly with z)
    correlated_fraction: float = 0.5  # share of the error variance that is smooth over the image
    edge_dropout: float = 0.5  # probability of a hole on a depth discontinuity
    edge_threshold: float = 0.05  # relative depth jump that counts as a discontinuity
    dark_dropout: float = 0.6  # hole probability on the darkest surfaces (falls to 0 at dark_level)
    dark_level: float = 0.12  # albedo luminance (0..1) below which holes appear
    water_dropout: float = 0.8  # hole probability on standing water
    noise: bool = True  # False gives the exact depth (still cut to the range)

    def __post_init__(self) -> None:
        require(0 <= self.min_range < self.max_range, "depth.min_range", "must be in 0..max_range")
        require(0 <= self.relative_error_at_6m < 0.5, "depth.relative_error_at_6m", "must be in 0..0.5")
        require(0 <= self.correlated_fraction <= 1, "depth.correlated_fraction", "must be in 0..1")
        for key in ("edge_dropout", "dark_dropout", "water_dropout"):
            require(0 <= getattr(self, key) <= 1, f"depth.{key}", "must be a probability")

    def error_std(self, z):  # noqa: ANN001, ANN201 - works on floats and arrays alike
        """Standard deviation of the depth error at depth ``z`` (metres)."""
        return self.relative_error_at_6m / 6.0 * z * z


@dataclass
class SegmentationDatasetConfig:
    """Greenhouses x growth stages x conditions x views; the split keeps each group in one set."""

    seed: int = 0
    greenhouses: int = 5
    hall_widths: list[float] = field(default_factory=lambda: [56.0, 40.0])  # cycled per greenhouse
    hall_length: float = 33.0
    growth_stages: list[int] = field(default_factory=lambda: list(GROWTH_STAGES))
    conditions: list[str] = field(default_factory=lambda: list(CONDITIONS))
    views_per_condition: int = 4
    furrow_view_fraction: float = 0.25  # share of views taken from inside a furrow
    # share of the path views looking along the path towards the kerb (as the mapping survey's
    # outbound leg does) instead of at the beds
    along_path_view_fraction: float = 0.2
    split_ratios: list[float] = field(default_factory=lambda: [0.7, 0.2, 0.1])
    greenhouse: GreenhouseConfig = field(default_factory=GreenhouseConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    depth: DepthConfig = field(default_factory=DepthConfig)

    def __post_init__(self) -> None:
        require(self.greenhouses >= 1, "dataset.greenhouses", "must be at least 1")
        require(len(self.hall_widths) >= 1, "dataset.hall_widths", "give at least one width")
        require(all(s in GROWTH_STAGES for s in self.growth_stages), "dataset.growth_stages",
                f"must be drawn from {GROWTH_STAGES}")
        require(len(self.growth_stages) >= 1, "dataset.growth_stages", "give at least one stage")
        require(all(c in CONDITIONS for c in self.conditions) and self.conditions, "dataset.conditions",
                f"must be a non-empty subset of {CONDITIONS}")
        require(self.views_per_condition >= 1, "dataset.views_per_condition", "must be at least 1")
        require(0 <= self.furrow_view_fraction <= 1, "dataset.furrow_view_fraction", "must be in 0..1")
        require(0 <= self.along_path_view_fraction <= 1, "dataset.along_path_view_fraction",
                "must be in 0..1")
        require(len(self.split_ratios) == 3 and all(r >= 0 for r in self.split_ratios)
                and sum(self.split_ratios) > 0, "dataset.split_ratios", "need three non-negative ratios")


@dataclass
class SequenceConfig:
    """A drive along the paved path from the entrance, the camera looking at the beds."""

    name: str = "greenhouse_56m"
    frames: int = 300
    fps: float = 30.0
    speed: float = 0.5  # m/s along the path
    start_x: float = 1.0  # distance from the entrance wall where the drive starts
    lateral_offset: float = 0.0  # camera y relative to the path centre line
    yaw_deg: float = 90.0  # heading of the optical axis: 0 = along +x (driving direction), 90 = at the beds
    jitter_deg: float = 0.5  # std of roll/pitch wobble of the tracked chassis
    map_resolution: float = 0.05
    write_exact_depth: bool = True  # also write depth_gt/: the noise-free depth of every pixel
    greenhouse: GreenhouseConfig = field(default_factory=GreenhouseConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    depth: DepthConfig = field(default_factory=DepthConfig)

    def __post_init__(self) -> None:
        require(self.frames >= 1, "sequence.frames", "must be at least 1")
        require(self.fps > 0, "sequence.fps", "must be positive")
        require(self.speed >= 0, "sequence.speed", "must be non-negative")
        require(self.map_resolution > 0, "sequence.map_resolution", "must be positive")
        end = self.start_x + self.speed * (self.frames - 1) / self.fps
        require(end <= self.greenhouse.hall_width - 0.5, "sequence.frames",
                f"the drive would end at x = {end:.1f} m, beyond the hall "
                f"(width {self.greenhouse.hall_width} m)")
        require(abs(self.lateral_offset) < self.greenhouse.path_width / 2, "sequence.lateral_offset",
                "the camera must stay above the paved path")
