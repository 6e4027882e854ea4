# evaluate.py: test-split metrics, params / GFLOPs / FPS and one comparison table (Table 4).
defaults:
  - _self_
  - override hydra/callbacks: no_partial_output   # core/cli.py: a bad input leaves no output
checkpoints: []                   # checkpoint folders; [] = latest (best, else last) of run_dir
names: []                         # one table label per checkpoint; [] = model names
run_dir: outputs/train/segformer_b0
output_dir: outputs/evaluate
device: auto                      # auto = GPU if present, else CPU; named in every output
examples: 4                       # test images drawn in the overlay grids
progress: true
data:
  root: null                      # null = the dataset the first checkpoint was trained on
  layout: null                    # auto | folder | mmseg; null = the checkpoint's
  split: test
  max_images: null                # only the first N images (quick looks)
  batch_size: 4
profile:
  input_size: [480, 640]          # [H, W]: the paper's 640 x 480
  flops: true                     # torch.utils.flop_counter (multiply-add = 2 FLOPs)
  fps: true                       # batch 1, after warmup, median of repeats
  warmup: 3
  repeats: 10

hydra:
  run:
    dir: outputs/evaluate/.hydra
  output_subdir: null
  job:
    chdir: false
