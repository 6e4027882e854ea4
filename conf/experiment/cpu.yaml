# @package _global_
# The default: measured CPU settings (docs/training.md explains each departure from the paper).
dataset:
  input_size: [192, 256]
optimizer:
  lr: 1.0e-3
schedule:
  max_iters: 1000
  warmup_iters: 50
val_every: 250
checkpoint_every: 250
