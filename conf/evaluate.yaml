# evaluate.py: test-split metrics, params / GFLOPs / FPS and one comparison table (Table 4).
defaults:
  - _self_
  - override hydra/callbacks: no_partial_output   # core/cli.py: a bad input leaves no output
checkpoints: []                   # checkpoint folders; [] = latest (best, else last) of run_dir
names: []                         # one table label per checkpoint; [] = model names
run_dir: outputs/train/segformer_b0   # training run used when checkpoints is []
output_dir: outputs/evaluate      # comparison.*, <name>/ (docs/evaluation.md)
device: auto                      # auto = GPU if present, else CPU; named in every output
examples: 4                       # test images drawn in the overlay grids
progress: true                    # progress bar on the terminal
data:
  root: null                      # null = the dataset the first checkpoint was trained on
  layout: null                    # auto | folder | mmseg; null = the checkpoint's
  split: test                     # split scored
  max_images: null                # only the first N images (quick looks)
  batch_size: 4                   # images per forward pass while scoring
profile:
  input_size: [480, 640]          # [H, W]: the paper's 640 x 480
  flops: true                     # torch.utils.flop_counter (multiply-add = 2 FLOPs)
  fps: true                       # batch 1, after warmup, median of repeats
  warmup: 3                       # untimed passes before timing
  repeats: 10                     # timed passes; FPS = 1 / their median

hydra:
  run:
    dir: outputs/evaluate/.hydra
  output_subdir: null
  job:
    chdir: false
