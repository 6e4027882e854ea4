# @package _global_
# The paper's loss ablation (Tables 1-2): plain CE, plain Dice, weighted CE + Dice.
#   python train.py sweep=loss && python -m engine.sweep outputs/sweeps/loss
defaults:
  - override /hydra/launcher: local

hydra:
  mode: MULTIRUN
  sweep:
    dir: outputs/sweeps/loss
    subdir: ${hydra.job.num}
  sweeper:
    params:
      loss: ce,dice,wce_dice
progress: false
