# python train.py [group=option ...] [key=value ...]   (docs/training.md)
# Groups: model, dataset, loss, optimizer, schedule, experiment (cpu | quick | paper), sweep.
# The default experiment, cpu, holds the measured CPU settings; experiment=paper the paper's.
defaults:
  - model: segformer_b0
  - dataset: synthetic
  - loss: wce_dice
  - optimizer: adamw
  - schedule: poly
  - _self_
  - experiment: cpu
  - sweep: null
  - override hydra/job_logging: stdout
  - override hydra/callbacks: no_partial_output   # core/cli.py: a bad input leaves no output

batch_size: 8             # global batch, split evenly over torchrun processes
val_every: 500            # iterations between validations (best/ and last/ written then)
checkpoint_every: 500     # iterations between last/ checkpoints (resume granularity)
log_every: 10             # iterations between logged losses and learning rate
overlays: 4               # validation images drawn into TensorBoard
seed: 0                   # model init, sampling and augmentation
device: auto              # auto = this rank's GPU if CUDA is present, else CPU
amp: true                 # mixed precision on CUDA (ignored on CPU)
resume: false             # true: continue from <run_dir>/checkpoints/last
run_dir: ${hydra:runtime.output_dir}   # the run folder (hydra.run.dir): checkpoints/, tensorboard/, summary.json
progress: true            # progress bar on the terminal

hydra:
  run:
    dir: outputs/train/${model.name}     # fixed (no timestamp): every torchrun rank agrees
  sweep:
    dir: outputs/sweeps/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  output_subdir: null     # the trainer (rank 0) writes the config into summary.json/greenhouse.json
  job:
    chdir: false
