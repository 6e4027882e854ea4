# DeepLabV3+ (smp), the paper's Table 4 baseline. options go to models.baselines.DeepLabV3Plus.
name: deeplabv3plus
pretrained: null          # null = random init; or an smp checkpoint folder / hub id
options:
  encoder: resnet50       # any smp encoder, e.g. resnet18 / resnet34 for a lighter network (output stride 16)
  encoder_weights: null   # "imagenet" downloads smp's ImageNet encoder weights (needs network)
