# PSPNet (smp), the paper's Table 4 baseline. options go to models.baselines.PSPNet.
name: pspnet
pretrained: null          # null = random init; or an smp checkpoint folder / hub id
options:
  encoder: resnet50       # any smp encoder, e.g. resnet18 / resnet34 for a lighter network
  encoder_weights: null   # "imagenet" downloads smp's ImageNet encoder weights (needs network)
  encoder_depth: 5        # all five stages (smp's own default 3 leaves stages 4-5 unused)
  output_stride: 8        # dilated last stages: the pyramid pools a 1/8 map, as Zhao et al.
  upsampling: 8           # logits upsampled by this factor back to the input size
