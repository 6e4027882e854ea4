# @package _global_
# The demo's model (make demo): the cpu settings at 192 x 256 with the paper's class weights
# (eq. 4) and 1600 iterations, written to its own run folder. Why these, and what they cost and
# give: docs/experiments/2026-12-13-quick-config.md.
defaults:
  - cpu
  - override /loss: wce_dice
  - _self_
dataset:
  input_size: [192, 256]
schedule:
  max_iters: 1600
  warmup_iters: 20
  time_budget_min: 12     # the demo's length must not depend on the CPU: a slower one trains fewer iterations (docs/experiments/2026-12-24-demo-time-budget.md)
val_every: 200
checkpoint_every: 200
hydra:
  run:
    dir: outputs/train/${model.name}_quick
