"""Training, experiments, datasets, checkpoints, reports, plots and the `fmplan` command line."""
