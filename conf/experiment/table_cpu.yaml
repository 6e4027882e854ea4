# @package _global_
# The paper tables on 2 CPU cores (python -m benchmarks.paper_tables): the cpu settings with a
# schedule short enough for 7 rows x 3 seeds, the three ResNet-50 / Swin-T baselines included:
# 200 iterations, sized from each network's measured step time (RESULTS.md, "Paper tables:
# what their training costs here").
defaults:
  - cpu
  - _self_
schedule:
  max_iters: 200
  warmup_iters: 20
val_every: 50
checkpoint_every: 50
