# The paper's optimizer (section 3.1).
name: adamw
lr: 6.0e-5
weight_decay: 0.01
betas: [0.9, 0.999]
momentum: 0.9             # unused by AdamW
