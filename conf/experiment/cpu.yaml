# @package _global_
# The default: settings measured to train SegFormer-B0 from random weights on this 2-core CPU
# (docs/training.md, "CPU defaults"): smaller input, batch 4, higher lr, short schedule,
# rotation limited to +/-10 degrees, square-root class weights (loss=sqrt_wce_dice; a loss
# named on the command line replaces it). experiment=paper restores every paper value.
defaults:
  - override /loss: sqrt_wce_dice
dataset:
  input_size: [128, 192]
  augment:
    rotate: 10.0
optimizer:
  lr: 1.0e-3
schedule:
  max_iters: 2400         # fills about 16 of the 20 minutes here: docs/experiments/2026-12-23-cpu-schedule.md
  warmup_iters: 20
batch_size: 4
val_every: 200
checkpoint_every: 200
