"""Train a segmentation network (SegFormer-B0 by default) on the greenhouse classes.

    python train.py                         # measured CPU defaults on the synthetic twin
    python train.py experiment=quick        # the demo's model (192x256, about 14 min on 2 cores)
    python train.py experiment=paper        # the paper's recipe (GPU)
    python train.py resume=true             # continue a killed run
    torchrun --nproc_per_node 2 train.py    # data parallel (gloo on CPU, NCCL on GPU)
    python train.py -m sweep=grid           # the paper's grid search (joblib launcher)

See docs/training.md.
"""

from __future__ import annotations

from omegaconf import DictConfig

from core.cli import NOT_DONE, fail, hydra_main
from core.config import to_typed
from datasets.synthetic.generate import render_segmentation_dataset
from engine.config import TrainConfig
from engine.trainer import TrainingDiverged, run_training


@hydra_main("train.py", "train")
def main(cfg: DictConfig) -> None:
    typed = to_typed(cfg, TrainConfig)
    try:
        run_training(typed, render_dataset=render_segmentation_dataset)
    except TrainingDiverged as err:  # the run stopped, its last good checkpoint kept
        fail("train.py", err, NOT_DONE)


if __name__ == "__main__":
    main()
