# SegFormer-B0 (MiT-b0 encoder, 256-d all-MLP decoder), the paper's network (section 2.2.2).
# options go to models.segformer.SegFormerB0 as SegformerConfig fields.
name: segformer_b0        # registry name (models/registry.py); also the run folder's name
pretrained: null          # null = random init (never the network); or nvidia/mit-b0 / a local folder
options:
  drop_path_rate: 0.1     # stochastic depth in the encoder (SegFormer's default)
  classifier_dropout_prob: 0.1   # dropout before the 1x1 classifier
