# Hydra's side of `python train.py -m ...`. deepnoma's own loader builds and validates each
# job's config from its overrides; Hydra expands the sweep and launches the jobs.
defaults:
  - _self_
  - override hydra/launcher: joblib
  - override hydra/job_logging: none
  - override hydra/hydra_logging: none

hydra:
  output_subdir: null  # deepnoma records each job's provenance in its run folder
  run:
    dir: .
  sweep:
    dir: runs/multirun/${now:%Y%m%d-%H%M%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
