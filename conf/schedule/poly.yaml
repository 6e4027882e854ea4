# Linear warm-up, then poly decay (section 3.1; mmseg's SegFormer schedule).
max_iters: 10000          # training iterations (optimizer steps)
warmup_iters: 1500        # linear warm-up to optimizer.lr
warmup_ratio: 1.0e-6      # warm-up starts at lr * warmup_ratio
power: 1.0                # then decay as (1 - t)^power to min_lr at max_iters, t the share of the decay done
min_lr: 0.0               # the decay's floor
time_budget_min: null     # wall-clock minutes of the training loop; set, the run is cut to the iterations that fit (never above max_iters)
