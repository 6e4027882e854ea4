# @package _global_
# The paper tables on 2 CPU cores (python -m benchmarks.paper_tables): the cpu settings with a
# schedule short enough for 7 rows x 3 seeds, the three ResNet-50 / Swin-T baselines included.
# What it costs against the longer cpu schedule: docs/results.md and docs/training.md ("Paper tables").
defaults:
  - cpu
  - _self_
schedule:
  max_iters: 400
  warmup_iters: 20
val_every: 100
checkpoint_every: 100
