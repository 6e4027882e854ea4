# python -m datasets.synthetic: the greenhouse digital twin (docs/synthetic.md).
# All keys of datasets/synthetic/cli.py:SyntheticCLIConfig can be overridden on the command line;
# keys not listed here (dataset.greenhouse, .camera, .depth, sequence.fps, ...) take the defaults
# of datasets/synthetic/config.py, each commented there.
defaults:
  - synthetic_schema
  - _self_
  - override hydra/callbacks: no_partial_output   # core/cli.py: a bad input leaves no output

mode: segmentation          # segmentation | sequence | truth | preview
out_dir: null               # null: data/synthetic/{segmentation,sequences,truth}, outputs/synthetic/preview.png

dataset:                    # 5 greenhouses x 5 growth stages x 3 conditions x 4 views = 300 images
  seed: 0                   # greenhouse g has seed 1000 * seed + g; also seeds the views and split
  greenhouses: 5
  hall_widths: [56.0, 40.0] # m, taken in turn per greenhouse
  growth_stages: [7, 10, 14, 21, 28]   # days after planting
  conditions: [overcast, sunny, wet]
  views_per_condition: 4    # 640 x 480 images per greenhouse, stage and condition
  split_ratios: [0.7, 0.2, 0.1]   # train, val, test over greenhouse x stage groups

sequence:
  name: greenhouse_56m      # folder under data/synthetic/sequences/
  frames: 300
  speed: 0.5                # m/s along the path centre
  yaw_deg: 90.0             # heading of the camera: 0 = along +x, 90 = at the beds
  map_resolution: 0.05      # m, cell of the sequence's gt_map

truth:                      # mode=truth (and preview): the greenhouse of scene.json and the true raster
  seed: 0
  hall_width: 56.0
  growth_stage: 21

hydra:
  run:
    dir: outputs/synthetic/hydra
  output_subdir: null
  job:
    chdir: false
