"""The synthetic greenhouse digital twin (issue 2): seeded procedural greenhouses per paper
section 2.1.1, rendered by ray casting as a RealSense D455 sees them, with full ground truth.

Public API (docs/design.md, "Parts: datasets/synthetic/"): ``build_greenhouse(cfg) ->
Greenhouse`` (``.true_raster(res)``, ``.scene_dict()``, ``.render(camera_to_world)``),
``generate_segmentation_dataset(cfg, out_dir)`` and ``generate_sequence(cfg, out_dir)``; configs
in ``datasets.synthetic.config``.
"""

from datasets.synthetic.config import (
    CONDITIONS,
    GROWTH_STAGES,
    CameraConfig,
    DepthConfig,
    GreenhouseConfig,
    SegmentationDatasetConfig,
    SequenceConfig,
)
from datasets.synthetic.greenhouse import Greenhouse, build_greenhouse, camera_pose

__all__ = [
    "CONDITIONS", "GROWTH_STAGES", "CameraConfig", "DepthConfig", "Greenhouse", "GreenhouseConfig",
    "SegmentationDatasetConfig", "SequenceConfig", "build_greenhouse", "camera_pose",
]
