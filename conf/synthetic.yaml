# python -m datasets.synthetic: the greenhouse digital twin (docs/synthetic.md).
# All keys of datasets/synthetic/cli.py:SyntheticCLIConfig can be overridden on the command line.
defaults:
  - synthetic_schema
  - _self_
  - override hydra/callbacks: no_partial_output   # core/cli.py: a bad input leaves no output

mode: segmentation          # segmentation | sequence | truth | preview
out_dir: null               # null: data/synthetic/{segmentation,sequences,truth}, outputs/synthetic/preview.png

dataset:                    # 5 greenhouses x 5 growth stages x 3 conditions x 4 views = 300 images
  seed: 0
  greenhouses: 5
  hall_widths: [56.0, 40.0]
  growth_stages: [7, 10, 14, 21, 28]
  conditions: [overcast, sunny, wet]
  views_per_condition: 4
  split_ratios: [0.7, 0.2, 0.1]

sequence:
  name: greenhouse_56m
  frames: 300
  speed: 0.5
  yaw_deg: 90.0
  map_resolution: 0.05

truth:
  seed: 0
  hall_width: 56.0
  growth_stage: 21

hydra:
  run:
    dir: outputs/synthetic/hydra
  output_subdir: null
  job:
    chdir: false
