"""Training, tasks of fmplan's own systems, experiments, datasets, checkpoints, reports, plots and the `fmplan` CLI.

    from train import fit, FitConfig, push_task, planner_config, uncertainty_map, lesion_contrast

The names load on first use (`import train` stays light; `fmplan train` and `load_dataset` import no MuJoCo).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

from dynamics._version import __version__

# public name -> the module that defines it (imported on first access)
_LAZY = {
    "fit": "train.fitting.emdn",
    "FitConfig": "train.fitting.emdn",
    "training_loss": "train.fitting.emdn",
    "fit_dynamics": "train.fitting.gp",
    "push_task": "train.experiments.tasks",
    "planner_config": "train.experiments.tasks",
    "push_preset": "train.experiments.tasks",
    "two_link_task": "train.experiments.tasks",
    "ReachTask": "train.experiments.tasks",
    "load_dataset": "train.io.data",
    "save_dataset": "train.io.data",
    "write_json": "train.io.data",
    "uncertainty_map": "train.viz.report",
    "lesion_contrast": "train.viz.report",
    "wilson_interval": "train.stats",
}

__all__ = ["__version__", *_LAZY]

if TYPE_CHECKING:  # for type checkers and IDEs; at run time __getattr__ loads these on demand
    from train.io.data import load_dataset, save_dataset, write_json
    from train.fitting.emdn import FitConfig, fit, training_loss
    from train.fitting.gp import fit_dynamics
    from train.viz.report import lesion_contrast, uncertainty_map
    from train.stats import wilson_interval
    from train.experiments.tasks import ReachTask, planner_config, push_preset, push_task, two_link_task


def __getattr__(name: str):
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'train' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))
