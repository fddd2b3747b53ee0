"""Fitting, experiments, files, figures and the `fmplan` command line, one room each.

    fitting/      the E-MDN ensemble's and the GP's fits (`train.fitting.emdn`, `train.fitting.gp`)
    io/           data sets and JSON, checkpoints, provenance (`train.io.data`, `.checkpoint`, `.provenance`)
    experiments/  the thesis's experiments and the demo: push (H1-H3), two-link, impedance, context switches,
                  learning while acting (`learn`), the systems planners are tuned on, the sweep targets
    viz/          videos, figures and the demo's report (`train.viz.render`, `.plots`, `.report`)
    cli/          `fmplan`: the parser, config files, one module per subcommand (they parse and print)
    sweep.py      `fmplan sweep`'s specs, processes and outputs (the engine is `mppi.search`)
    logs.py, stats.py, benchtools.py   progress lines, intervals, the benchmarks' timing helpers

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
    "load_dataset": "train.io.data",
    "save_dataset": "train.io.data",
    "write_json": "train.io.data",
    "uncertainty_map": "train.viz.report",
    "lesion_contrast": "train.viz.report",
    "wilson_interval": "train.stats",
}

__all__ = ["__version__", *_LAZY]

if TYPE_CHECKING:  # for type checkers and IDEs; at run time __getattr__ loads these on demand
    from train.experiments.tasks import planner_config, push_preset, push_task, two_link_task
    from train.fitting.emdn import FitConfig, fit, training_loss
    from train.fitting.gp import fit_dynamics
    from train.io.data import load_dataset, save_dataset, write_json
    from train.stats import wilson_interval
    from train.viz.report import lesion_contrast, uncertainty_map


def __getattr__(name: str):
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'train' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))
