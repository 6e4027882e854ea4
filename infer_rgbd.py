"""RGB-D semantic mapping: an RGB-D sequence -> semantic point cloud -> semantic grid map.

    python infer_rgbd.py                                   # default synthetic survey, end to end
    python infer_rgbd.py poses.source=odometry             # built-in RGB-D odometry instead of poses
    python infer_rgbd.py rgbd=sevenscenes                  # real 7-Scenes frames with their poses
    python infer_rgbd.py input.sequence=PATH input.trajectory=orbslam3.txt
    python infer_rgbd.py semantics.source=bundle semantics.bundle=outputs/export/bundle

Outputs go to outputs/infer_rgbd/<sequence>_<given|odometry>/. See docs/mapping.md.
"""

from __future__ import annotations

from omegaconf import DictConfig

from core.cli import hydra_main
from core.config import to_typed
from datasets.synthetic.survey import ensure_default_sequence
from mapping.config import InferRGBDConfig
from mapping.pipeline import run


@hydra_main("infer_rgbd.py", "infer_rgbd")  # PoseError, ConfigError: ValueErrors, one line
def main(cfg: DictConfig) -> None:
    result = run(to_typed(cfg, InferRGBDConfig), default_sequence=ensure_default_sequence)
    print(f"infer_rgbd.py: wrote {result.out_dir}")


if __name__ == "__main__":
    main()
