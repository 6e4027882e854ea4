"""Evaluate checkpoints on the test split: metrics, cost, a Table-4 comparison and pictures.

    python evaluate.py                                  # latest checkpoint of outputs/train/segformer_b0
    python evaluate.py 'checkpoints=[outputs/train/segformer_b0,outputs/train/pspnet]'  # run folders

See docs/evaluation.md.
"""

from __future__ import annotations

from omegaconf import DictConfig

from core.cli import hydra_main
from core.config import to_typed
from evaluation.pipeline import EvaluateConfig, run_evaluation


@hydra_main("evaluate.py", "evaluate")
def main(cfg: DictConfig) -> None:
    run_evaluation(to_typed(cfg, EvaluateConfig))


if __name__ == "__main__":
    main()
