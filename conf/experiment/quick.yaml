# @package _global_
# The demo's model (make demo): the cpu settings at 192 x 256 with the paper's class weights
# (eq. 4) and 1600 iterations, about 14 minutes on the 2-core CPU, written to its own run folder.
# Measured for mapping (docs/training.md, "The quick config"): the paper's weights and the
# larger input widen the furrows of the built map (furrow IoU vs truth 0.13 -> 0.70).
defaults:
  - cpu
  - override /loss: wce_dice
  - _self_
dataset:
  input_size: [192, 256]
schedule:
  max_iters: 1600
  warmup_iters: 20
val_every: 200
checkpoint_every: 200
hydra:
  run:
    dir: outputs/train/${model.name}_quick
