# PSPNet (smp), the paper's Table 4 baseline. options go to models.baselines.PSPNet.
name: pspnet
pretrained: null          # null = random init; or an smp checkpoint folder / hub id
options:
  encoder: resnet50       # any smp encoder, e.g. resnet18 / resnet34 for a lighter network
  encoder_weights: null   # "imagenet" downloads smp's ImageNet encoder weights (needs network)
