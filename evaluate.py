"""Evaluate checkpoints on the test split: metrics, cost, a Table-4 comparison and pictures.

    python evaluate.py                                  # latest checkpoint of outputs/train/segformer_b0
    python evaluate.py 'checkpoints=[outputs/train/segformer_b0,outputs/train/pspnet]'  # run folders

See docs/evaluation.md.
"""

from __future__ import annotations

import sys

import hydra
from omegaconf import DictConfig

from core.config import CONF_DIR, ConfigError, to_typed
from evaluation.pipeline import EvaluateConfig, run_evaluation


@hydra.main(config_path=CONF_DIR, config_name="evaluate", version_base="1.3")
def main(cfg: DictConfig) -> None:
    try:
        run_evaluation(to_typed(cfg, EvaluateConfig))
    except (ConfigError, FileNotFoundError) as err:
        sys.exit(f"evaluate.py: {err}")


if __name__ == "__main__":
    main()
