# SGD with momentum, the grid search's other optimizer.
name: sgd
lr: 1.0e-2
weight_decay: 0.01
betas: [0.9, 0.999]       # unused by SGD
momentum: 0.9
