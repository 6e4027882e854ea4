# @package _global_
# The paper's exact recipe (section 3.1 and 2.1.3): 640 x 480 input, AdamW lr 6e-5, weight
# decay 0.01, batch 8, 10k iterations with 1500 warm-up, poly decay, 5x offline expansion.
# Meant for a GPU: python train.py experiment=paper   (torchrun for several GPUs)
dataset:
  input_size: [480, 640]
  expansion: 5
  offline: true
optimizer:
  name: adamw
  lr: 6.0e-5
  weight_decay: 0.01
schedule:
  max_iters: 10000
  warmup_iters: 1500
batch_size: 8
val_every: 500
checkpoint_every: 500
