# core/cli.py NoPartialOutput: a run that ends in a bad input (exit status 2) leaves the disk as
# it found it: what Hydra wrote for it (run or sweep folder it created, job log, multirun.yaml,
# .hydra/) is undone; a folder that was there before is never removed. Every command's config
# lists it: `- override hydra/callbacks: no_partial_output`.
no_partial_output:
  _target_: core.cli.NoPartialOutput
