"""Forward models with predictive uncertainty: the `Prediction` contract, E-MDN, GP, IGMM + GMR, a bank of IGMMs.

    from dynamics import EMDN, GP, Prediction, ForwardModel, Dataset, igmm

This layer imports nothing else of fmplan (and no simulator); `sims`, `mppi` and `train` build on it.
The models load on first use, so `import dynamics.protocol` (what `mppi` needs) stays light.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

from dynamics._version import __version__

# public name -> the module that defines it (imported on first access: `import dynamics` imports no JAX, so
# `fmplan --version` and `--help` start fast)
_LAZY = {
    "Dataset": "dynamics.data",
    "ForwardModel": "dynamics.protocol",
    "Prediction": "dynamics.protocol",
    "as_prediction": "dynamics.protocol",
    "EMDN": "dynamics.emdn",
    "GP": "dynamics.gp",
    "IGMMConfig": "dynamics.igmm",
    "IGMMState": "dynamics.igmm",
    "igmm": "dynamics.igmm",
    "igmm_bank": "dynamics.igmm_bank",
}

__all__ = ["__version__", "Dataset", "EMDN", "ForwardModel", "GP", "IGMMConfig", "IGMMState", "Prediction", "as_prediction", "igmm",
           "igmm_bank"]

if TYPE_CHECKING:  # for type checkers and IDEs; at run time __getattr__ loads these on demand
    from dynamics import igmm, igmm_bank
    from dynamics.data import Dataset
    from dynamics.emdn import EMDN
    from dynamics.gp import GP
    from dynamics.igmm import IGMMConfig, IGMMState
    from dynamics.protocol import ForwardModel, Prediction, as_prediction


def __getattr__(name: str):
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'dynamics' has no attribute {name!r}")
    mod = importlib.import_module(module)
    value = mod if name in ("igmm", "igmm_bank") else getattr(mod, name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))
