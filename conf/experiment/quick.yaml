# @package _global_
# A usable model in a few minutes on a CPU, for the demo: the cpu settings with a smaller
# input and a shorter schedule, written to its own run folder.
defaults:
  - cpu
  - _self_
dataset:
  input_size: [96, 128]
schedule:
  max_iters: 150
  warmup_iters: 10
val_every: 50
checkpoint_every: 50
hydra:
  run:
    dir: outputs/train/${model.name}_quick
