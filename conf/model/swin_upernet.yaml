# Swin-Tiny backbone + UperNet head (transformers), the paper's Table 4 Transformer baseline.
# options go to models.baselines.SwinUperNet; the defaults are Swin-T with mmseg's UperNet head.
name: swin_upernet
pretrained: null          # null = random init; or e.g. openmmlab/upernet-swin-tiny / a local folder
options:
  embed_dim: 96           # channels of the first stage
  depths: [2, 2, 6, 2]    # blocks per stage
  num_heads: [3, 6, 12, 24]   # attention heads per stage
  window_size: 7          # attention window, in patches
  drop_path_rate: 0.3     # stochastic depth
  hidden_size: 512        # UperNet channels (features returned at 1/4)
  auxiliary_head: false   # our losses use the main logits only
