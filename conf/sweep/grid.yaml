# @package _global_
# The paper's hyper-parameter grid (section 3.1, Table 3) plus the loss weight alpha, run
# locally with the joblib launcher:   python train.py sweep=grid [model=pspnet]
# then:                               python -m engine.sweep outputs/sweeps/grid
# 2 optimizers x 4 lr x 3 weight decays x 3 alphas = 72 runs; narrow it on the command line,
# e.g. 'hydra.sweeper.params.loss.alpha=0.7'.
defaults:
  - override /hydra/launcher: local

hydra:
  mode: MULTIRUN
  sweep:
    dir: outputs/sweeps/grid
    subdir: ${hydra.job.num}
  sweeper:
    params:
      optimizer: adamw,sgd
      optimizer.lr: 5e-4,1e-4,5e-5,1e-5
      optimizer.weight_decay: 0.1,0.05,0.01
      loss.alpha: 0.5,0.7,0.9
progress: false
