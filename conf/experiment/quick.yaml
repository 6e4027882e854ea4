# @package _global_
# A usable model in a few minutes on a CPU, for the demo: small input, short schedule.
dataset:
  input_size: [128, 160]
optimizer:
  lr: 1.0e-3
schedule:
  max_iters: 300
  warmup_iters: 20
val_every: 100
checkpoint_every: 100
run_dir: outputs/train/${model.name}_quick
hydra:
  run:
    dir: outputs/train/${model.name}_quick
