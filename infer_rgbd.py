"""RGB-D semantic mapping: an RGB-D sequence -> semantic point cloud -> semantic grid map.

    python infer_rgbd.py                                   # default synthetic survey, end to end
    python infer_rgbd.py poses.source=odometry             # built-in RGB-D odometry instead of poses
    python infer_rgbd.py rgbd=sevenscenes                  # real 7-Scenes frames with their poses
    python infer_rgbd.py input.sequence=PATH input.trajectory=orbslam3.txt
    python infer_rgbd.py semantics.source=bundle semantics.bundle=outputs/export/bundle

Outputs go to outputs/infer_rgbd/<sequence>_<given|odometry>/. See docs/mapping.md.
"""

from __future__ import annotations

import sys

import hydra
from omegaconf import DictConfig

from core.config import CONF_DIR, ConfigError, to_typed
from mapping.config import InferRGBDConfig
from mapping.geometry import PoseError
from mapping.pipeline import run


@hydra.main(version_base="1.3", config_path=CONF_DIR, config_name="infer_rgbd")
def main(cfg: DictConfig) -> None:
    try:
        result = run(to_typed(cfg, InferRGBDConfig))
    except (ConfigError, PoseError, FileNotFoundError, ValueError) as err:
        sys.exit(f"infer_rgbd.py: {err}")
    print(f"infer_rgbd.py: wrote {result.out_dir}")


if __name__ == "__main__":
    main()
