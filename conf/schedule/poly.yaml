# Linear warm-up, then poly decay (section 3.1; mmseg's SegFormer schedule).
max_iters: 10000
warmup_iters: 1500
warmup_ratio: 1.0e-6      # warm-up starts at lr * warmup_ratio
power: 1.0
min_lr: 0.0
