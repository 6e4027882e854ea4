# The paper's optimizer (section 3.1).
name: adamw               # adamw | sgd
lr: 6.0e-5                # peak learning rate (after warm-up)
weight_decay: 0.01        # decoupled weight decay
betas: [0.9, 0.999]       # Adam moment decay rates
momentum: 0.9             # unused by AdamW
