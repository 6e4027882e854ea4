# @package _global_
# The same grid on a SLURM cluster through the submitit launcher, one GPU per job:
#   python train.py sweep=grid_slurm experiment=paper hydra.launcher.partition=<yours>
defaults:
  - grid
  - override /hydra/launcher: submitit_slurm

hydra:
  sweep:
    dir: outputs/sweeps/grid_slurm
  launcher:
    timeout_min: 240
    nodes: 1
    tasks_per_node: 1
    gpus_per_node: 1
    cpus_per_task: 8
    mem_gb: 32
    partition: null
