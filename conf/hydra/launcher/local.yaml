# joblib on this machine, one run at a time (each run already uses all cores);
# raise hydra.launcher.n_jobs on a machine with cores to spare.
defaults:
  - joblib
n_jobs: 1
